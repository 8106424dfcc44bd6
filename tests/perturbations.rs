//! The native perturbation engine (suite fomo-plus) end to end: real binary, workers and LIBERO.

mod common;

use std::collections::BTreeSet;
use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

#[test]
fn fomo_plus_sample_runs_every_family_reproducibly_and_records_it() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let args = ["run", "fomo-plus", "--sample", "7", "--max-steps", "2", "--policy", "zero"];
    let oa = run(&[&args[..], &["--workers", "2", "--out", a.to_str().unwrap()]].concat(), 6 * MIN);
    assert!(oa.status.success(), "{}", text(&oa));
    let ob = run(&[&args[..], &["--workers", "1", "--shuffle", "3", "--out", b.to_str().unwrap()]].concat(), 6 * MIN);
    assert!(ob.status.success(), "{}", text(&ob));
    let (ea, eb) = (episodes(&a), episodes(&b));
    assert_eq!(ea.len(), 7);
    let families: BTreeSet<&str> = ea.iter().map(|e| e["family"].as_str().unwrap()).collect();
    assert_eq!(families.len(), 7, "{families:?}");
    assert_eq!(by_key(&ea), by_key(&eb), "same seed, same perturbations, same frames and states for any schedule");

    for e in &ea {
        let p = &e["perturbation"];
        assert_eq!(p["source"], "fomo-plus");
        assert_eq!(p["severity"], e["difficulty"]);
        let family = e["family"].as_str().unwrap();
        match family {
            // applied by the worker: what it did is in the journal
            "camera" | "robot" | "light" | "background" | "layout" => assert!(p["applied"][family].is_object(), "{family}: {p}"),
            "language" => {
                let prompt = e["instruction"].as_str().unwrap();
                assert_eq!(prompt, p["language"]["instruction"], "the policy got the rewrite");
                assert!(!e["task_name"].as_str().unwrap().is_empty());
            }
            "noise" => assert!(p["noise"]["kind"].is_string(), "{p}"),
            other => panic!("unknown family {other}"),
        }
    }
    let results = json(&a.join("results.json"));
    assert_eq!(results["families"]["rows"].as_array().unwrap().len(), 7);
    assert!(json(&a.join("run.json"))["protocol_notes"].to_string().contains("fomo-plus"));

    // Sensor noise changes what the policy sees, never the simulation: the noise instance's final
    // state (and raw renders) equal those of its unperturbed LIBERO task under the same actions.
    let noisy = ea.iter().find(|e| e["family"] == "noise").unwrap();
    let name = noisy["task_name"].as_str().unwrap();
    let base_name = name.split("__").next().unwrap();
    let suite = noisy["suite"].as_str().unwrap();
    let suite_name = suite.replace('_', "-");
    let list = run(&["list", "tasks", &suite_name], 2 * MIN);
    assert!(list.status.success(), "{}", text(&list));
    let index = base_task_index(&String::from_utf8_lossy(&list.stdout), noisy["instruction"].as_str().unwrap()).expect("the base task");
    let plain = tmp.path().join("plain");
    let o = run(
        &[
            "run",
            &suite_name,
            "--tasks",
            &index.to_string(),
            "--trials",
            "1",
            "--max-steps",
            "2",
            "--policy",
            "zero",
            "--out",
            plain.to_str().unwrap(),
        ],
        4 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let base = &episodes(&plain)[0];
    assert_eq!(base["task_name"], base_name);
    assert_eq!(base["final_state_sha256"], noisy["final_state_sha256"]);
    assert_eq!(base["frames_sha256"], noisy["frames_sha256"], "raw renders are untouched; the corruption is applied to the policy's copy");
}

/// The index of the task whose instruction this is, from `fomo-eval list tasks` output.
fn base_task_index(listing: &str, instruction: &str) -> Option<usize> {
    listing.lines().find_map(|l| {
        let l = l.trim_start();
        let (idx, rest) = l.split_once("  ")?;
        rest.starts_with(instruction).then(|| idx.trim().parse().ok()).flatten()
    })
}
