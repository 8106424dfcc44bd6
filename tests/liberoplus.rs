//! LIBERO-Plus end to end: the real binary, real workers, the real `liberoplus` package.

mod common;

use std::collections::BTreeSet;
use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

fn classification() -> String {
    repo().join("../shared/data/liberoplus_task_classification.json").to_string_lossy().into_owned()
}

/// Words that only the file-name suffix of an instance puts into a prompt.
fn leaks(prompt: &str) -> bool {
    let w: Vec<&str> = prompt.split_whitespace().collect();
    w.windows(2)
        .any(|p| ["view", "initstate", "noise", "light", "table", "tb", "add", "language"].contains(&p[0]) && p[1].parse::<i64>().is_ok())
}

/// The catalogue as `list tasks` composes it from the installed files (the names are read in Rust):
/// every instance, clean prompts, upstream's leaking ones kept, files found, light scenes missing.
#[test]
fn the_catalogue_of_all_10030_instances() {
    // ~6 MB of JSON: into a file, since a pipe nobody reads while waiting would fill up.
    let listing_file = tempfile::NamedTempFile::new().unwrap();
    let child = fomo(&["list", "tasks", "libero-plus", "--json"])
        .stdout(listing_file.reopen().unwrap())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let o = wait_output(child, 4 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let listing: serde_json::Value = serde_json::from_slice(&std::fs::read(listing_file.path()).unwrap()).unwrap();
    let mut counts = Vec::new();
    let (mut leaking_upstream, mut unavailable) = (0, std::collections::BTreeMap::<String, usize>::new());
    for m in listing["members"].as_array().unwrap() {
        let tasks = m["tasks"].as_array().unwrap();
        counts.push((m["suite"].as_str().unwrap().to_string(), tasks.len()));
        for t in tasks {
            let (name, prompt) = (t["name"].as_str().unwrap(), t["instruction"].as_str().unwrap());
            let upstream = t["upstream_instruction"].as_str().unwrap();
            assert!(!leaks(prompt), "{name}: {prompt}");
            // Upstream's prompt is the whole file name: the leak the clean prompt fixes.
            leaking_upstream += usize::from(t["family"] != "language" && upstream != prompt);
            if t["family"] == "language" {
                assert_eq!(prompt, upstream, "{name}: a Language instance's rewrite is the prompt");
            }
            let missing: Vec<&str> = t["missing_assets"].as_array().map_or(vec![], |a| a.iter().map(|m| m.as_str().unwrap()).collect());
            // Scene BDDL and init files are always installed; only scene and object assets can lack.
            assert!(missing.iter().all(|m| !m.ends_with(".bddl") && !m.ends_with(".pruned_init")), "{name}: {missing:?}");
            assert_eq!(t["available"], missing.is_empty(), "{name}");
            assert!(t["n_init_states"].as_u64().unwrap() >= 1, "{name}");
            if !missing.is_empty() {
                *unavailable.entry(t["family"].as_str().unwrap().to_string()).or_default() += 1;
            }
        }
    }
    let want = [("libero_spatial", 2402), ("libero_object", 2518), ("libero_goal", 2591), ("libero_10", 2519)];
    assert_eq!(counts, want.map(|(s, n)| (s.to_string(), n)));
    assert!(leaking_upstream > 8000, "{leaking_upstream}");
    // With the registry's assets (docs/liberoplus.md): no Light instance runs, 62 of 1,076 Background
    // and 696 of 1,525 Layout ones do, and every Camera, Robot, Language and Noise instance.
    let want = [("background", 1014), ("layout", 829), ("light", 1142)];
    assert_eq!(unavailable, want.map(|(f, n)| (f.to_string(), n)).into(), "{unavailable:?}");
}

#[test]
fn zero_shot_sample_of_seven_covers_every_family() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let cls = classification();
    let o = run(
        &[
            "run",
            "libero-plus",
            "--zero-shot",
            "--sample",
            "7",
            "--max-steps",
            "2",
            "--workers",
            "2",
            "--policy",
            "random:1",
            "--classification",
            &cls,
            "--out",
            out.to_str().unwrap(),
        ],
        8 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let eps = episodes(&out);
    let manifest = json(&out.join("run.json"));
    let unavailable = manifest["unavailable"].as_array().cloned().unwrap_or_default();
    assert_eq!(eps.len() + unavailable.len(), 7, "{}", text(&o));
    assert!(!unavailable.is_empty(), "Light has no registry assets, so it is unavailable here");
    // Said before the run, and each progress line names its instance's family and parameters.
    let shown = text(&o);
    let announced = format!("{} selected instance(s) cannot run here", unavailable.len());
    assert!(shown.contains(&announced) && shown.contains(" Light"), "{shown}");
    assert!(shown.contains(" (Camera: ...") && shown.contains("_view_"), "{shown}");

    // every family is in the sample: evaluated or reported unavailable, never dropped
    let families: BTreeSet<String> = eps.iter().chain(unavailable.iter()).map(|e| e["family"].as_str().unwrap().to_string()).collect();
    assert_eq!(families.len(), 7, "{families:?}");
    for u in &unavailable {
        assert!(!u["missing_assets"].as_array().unwrap().is_empty(), "{u}");
    }
    for e in &eps {
        let prompt = e["instruction"].as_str().unwrap();
        assert!(!leaks(prompt), "prompt leak: {prompt:?} for {}", e["task_name"]);
        assert!((1..=5).contains(&e["difficulty"].as_u64().unwrap()), "{e}");
        assert_eq!(e["perturbation"]["family"], e["family"], "{e}");
        assert_eq!(e["init_state_index"], 0, "one trial per instance, init state as upstream assigns it");
        assert_eq!(e["outcome"], "failure", "{e}");
    }
    let notes = manifest["protocol_notes"].to_string();
    assert!(notes.contains("zero-shot") && notes.contains("clean instructions"), "{notes}");
    assert_eq!(manifest["config"]["zero_shot"], true);

    let results = json(&out.join("results.json"));
    let table = &results["families"];
    let rows = table["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 7, "{table}");
    let evaluated: u64 = rows.iter().map(|r| r["n"].as_u64().unwrap()).sum();
    let missing: u64 = rows.iter().map(|r| r["unavailable"].as_u64().unwrap()).sum();
    assert_eq!(evaluated as usize, eps.len());
    assert_eq!(missing as usize, unavailable.len());
    assert_eq!(table["total_micro"]["n"].as_u64().unwrap() as usize, eps.len());
    assert_eq!(table["unavailable"].as_u64().unwrap() as usize, unavailable.len());
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("Total (micro") && stdout.contains("Total (macro") && stdout.contains("unavailable"), "{stdout}");
}

#[test]
fn upstream_prompts_reproduce_the_leaderboard_leak_and_say_so() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let o = run(
        &[
            "run",
            "libero-plus",
            "--families",
            "camera",
            "--sample",
            "1",
            "--max-steps",
            "1",
            "--upstream-prompts",
            "--out",
            out.to_str().unwrap(),
        ],
        5 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let eps = episodes(&out);
    assert_eq!(eps.len(), 1);
    assert_eq!(eps[0]["family"], "camera");
    let prompt = eps[0]["instruction"].as_str().unwrap();
    assert!(leaks(prompt), "--upstream-prompts sends the file name's words: {prompt:?}");
    let manifest = json(&out.join("run.json"));
    assert!(manifest["protocol_notes"].to_string().contains("upstream file-name instructions"));
    assert!(manifest["deviations"].to_string().contains("upstream prompts"), "{}", manifest["deviations"]);
}

#[test]
fn zero_shot_refuses_a_policy_trained_on_liberoplus_and_other_suites() {
    assert_zero_shot_refused("libero-plus", &["libero_spatial", "libero_plus_mixdata"], "declares LIBERO-Plus training data");
    let tmp = tempfile::tempdir().unwrap();
    let o = run(&["run", "libero-goal", "--zero-shot", "--out", tmp.path().join("goal").to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--zero-shot applies to perturbation suites"), "{}", text(&o));
}

/// Sensor noise corrupts the policy's copy of the agentview image only, seeded (fomo_core::perturb::
/// sensor): two noise instances of one scene (names that differ in the noise suffix alone) under the
/// same actions have the same renders and states (the frames hash is the worker's hash of what it
/// rendered) and the same wrist image, while the policy's agentview images differ; run again, an
/// instance gives its policy the same corrupted images.
#[test]
fn sensor_noise_corrupts_the_policys_agentview_copy_only_and_is_seeded() {
    let list = run(&["list", "tasks", "libero-plus", "--json"], 2 * MIN);
    assert!(list.status.success(), "{}", text(&list));
    let listing: serde_json::Value = serde_json::from_slice(&list.stdout).unwrap();
    let spatial = listing["members"].as_array().unwrap().iter().find(|m| m["suite"] == "libero_spatial").unwrap();
    let noisy: Vec<&serde_json::Value> = spatial["tasks"].as_array().unwrap().iter().filter(|t| t["family"] == "noise").collect();
    let scene = |t: &serde_json::Value| t["name"].as_str().unwrap().split("_noise_").next().unwrap().to_string();
    let kind = |t: &serde_json::Value| t["perturbation"]["noise"]["kind"].as_str().unwrap().to_string();
    let a = noisy.iter().find(|t| kind(t) == "motion_blur").expect("a motion-blur instance");
    let b = noisy.iter().find(|t| kind(t) == "gaussian_blur" && scene(t) == scene(a)).expect("a gaussian-blur instance of its scene");
    let (ia, ib) = (a["index"].to_string(), b["index"].to_string());

    let tmp = tempfile::tempdir().unwrap();
    let go = |name: &str, tasks: &str| {
        let out = tmp.path().join(name);
        let args = ["run", "libero-plus", "--members", "libero_spatial", "--tasks", tasks, "--trials", "1", "--max-steps", "2"];
        let o = run(
            &[&args[..], &["--policy", "zero", "--record", "mcap", "--workers", "1", "--out", out.to_str().unwrap()]].concat(),
            4 * MIN,
        );
        assert!(o.status.success(), "{}", text(&o));
        out
    };
    let both = go("both", &format!("{ia},{ib}"));
    let eps = episodes(&both);
    assert_eq!(eps.len(), 2);
    assert_eq!(eps[0]["frames_sha256"], eps[1]["frames_sha256"], "the renders are untouched: {eps:?}");
    assert_eq!(eps[0]["final_state_sha256"], eps[1]["final_state_sha256"]);
    let first_images = |out: &std::path::Path, index: &str| {
        let file = out.join(format!("recordings/libero_spatial/task{index}_trial00.mcap"));
        let summary = mcap_summary(&file);
        let at = |topic: &str| {
            summary["image_sha256"].as_array().unwrap().iter().find(|r| r[0] == topic && r[1] == 0).unwrap_or_else(|| panic!("{summary}"))
                [2]
            .clone()
        };
        (at("/camera/agentview"), at("/camera/robot0_eye_in_hand"))
    };
    let (agent_a, wrist_a) = first_images(&both, &ia);
    let (agent_b, wrist_b) = first_images(&both, &ib);
    assert_eq!(wrist_a, wrist_b, "upstream corrupts the agentview image only");
    assert_ne!(agent_a, agent_b, "each instance's corruption reaches the policy");
    let again = go("again", &ia);
    assert_eq!(first_images(&again, &ia).0, agent_a, "the same corruption on a rerun");
    assert!(json(&both.join("run.json"))["config"]["sensor_noise"] == "frame_stream");

    // A run started before the seeding was recorded seeded its noise the earlier way: its noise
    // episodes still to run are refused on --resume, never mixed into it.
    let mut manifest = json(&again.join("run.json"));
    manifest["config"].as_object_mut().unwrap().remove("sensor_noise");
    manifest.as_object_mut().unwrap().remove("config_sha256"); // nor did such a run.json hold a digest
    std::fs::write(again.join("run.json"), serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
    std::fs::write(again.join("episodes.jsonl"), "").unwrap();
    let o = run(&["run", "--resume", again.to_str().unwrap()], 2 * MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("seeded sensor noise another way (`before_protocol_8`"), "{}", text(&o));
}
