//! The privileged scripted expert end to end: a real libero_object episode that succeeds through
//! the whole pipeline (worker, expert_step, journal, tables, recorder, solvability table, report
//! with the oracle column), the same episode again under `run --policy expert` with identical
//! results, and the refusals.

mod common;

use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

#[test]
fn the_expert_solves_a_libero_object_episode_through_the_whole_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let val = tmp.path().join("validate");
    let o = run(&["validate", "libero-object", "--tasks", "1", "--trials", "1", "--record", "mcap", "--out", val.to_str().unwrap()], 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("expert ceiling: 1/1 solved"), "{}", text(&o));

    let eps = episodes(&val);
    assert_eq!(eps.len(), 1);
    let e = &eps[0];
    assert_eq!(e["outcome"], "success", "{e}");
    let steps = e["steps"].as_u64().unwrap();
    assert!(steps > 20 && steps < e["max_steps"].as_u64().unwrap(), "a real pick-and-place ends early on success: {e}");
    assert!(e["expert_phase"].as_str().unwrap().starts_with("in:"), "{e}");

    let results = json(&val.join("results.json"));
    assert_eq!(results["overall"]["successes"], 1);
    let solv = json(&val.join("solvability.json"));
    assert_eq!(solv["overall"]["solved"], 1);
    assert_eq!(solv["overall"]["ceiling"], 1.0);
    assert_eq!(solv["unsolved"].as_array().unwrap().len(), 0);
    assert!(std::fs::read_to_string(val.join("solvability.md")).unwrap().contains("pick_up_the_cream_cheese"));

    // The orchestrator recorded the expert's actions like any policy's: one per executed step.
    let mcap = val.join("recordings/libero_object/task01_trial00.mcap");
    let check = std::process::Command::new(python()).arg(repo().join("tests/support/check_mcap.py")).arg(&mcap).output().unwrap();
    assert!(check.status.success(), "{}", text(&check));
    let summary: serde_json::Value = serde_json::from_slice(&check.stdout).unwrap();
    assert_eq!(summary["actions"].as_u64().unwrap(), steps, "{summary}");
    assert!(!summary["images"].as_array().unwrap().is_empty(), "recording asks the expert's worker to render");

    // The same instance under `run --policy expert`, without recording (no renders): same episode.
    let again = tmp.path().join("run");
    let o = run(&["run", "libero-object", "--tasks", "1", "--trials", "1", "--policy", "expert", "--out", again.to_str().unwrap()], 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let e2 = &episodes(&again)[0];
    assert_eq!(e2["steps"], e["steps"], "the expert is deterministic: {e2}");
    assert_eq!(e2["final_state_sha256"], e["final_state_sha256"]);

    // A report with the oracle: the expert's ceiling becomes a column.
    let rep = tmp.path().join("report");
    let o = run(&["report", again.to_str().unwrap(), "--oracle", val.to_str().unwrap(), "--format", "md", "--out", rep.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(md.contains("oracle (expert)") && md.contains("Instances the expert could not solve (0 of 1 episodes)"), "{md}");

    // An oracle that is not a validate run, and validate with another policy, are refused.
    let o = run(&["report", val.to_str().unwrap(), "--oracle", again.to_str().unwrap(), "--format", "md", "--out", rep.to_str().unwrap()], MIN);
    assert!(o.status.success(), "a `run --policy expert` is an expert run too: {}", text(&o));
    let o = run(&["validate", "libero-object", "--policy", "random:0", "--out", tmp.path().join("x").to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("validate always runs the expert"), "{}", text(&o));
}
