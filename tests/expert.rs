//! The privileged scripted expert end to end: a real libero_object episode that succeeds through
//! the whole pipeline (worker, expert_step, journal, tables, recorder, solvability table, report
//! with the oracle column), the same episode again under `run --policy expert` with identical
//! results, and the refusals; demonstrations recorded, replayed, trained on and the trained
//! checkpoint evaluated.

mod common;

use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

#[test]
fn the_expert_solves_a_libero_object_episode_through_the_whole_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let val = tmp.path().join("validate");
    let o =
        run(&["validate", "libero-object", "--tasks", "1", "--trials", "1", "--record", "mcap", "--out", val.to_str().unwrap()], 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("expert ceiling: 1/1 solved"), "{}", text(&o));

    let eps = episodes(&val);
    assert_eq!(eps.len(), 1);
    let e = &eps[0];
    assert_eq!(e["outcome"], "success", "{e}");
    let steps = e["steps"].as_u64().unwrap();
    assert!(steps > 20 && steps < e["max_steps"].as_u64().unwrap(), "a real pick-and-place ends early on success: {e}");
    assert!(e["expert_phase"].as_str().unwrap().starts_with("in:"), "{e}");
    // The goal facts of a success: its one predicate held at the end and not at the start, the
    // cream cheese grasped and lifted; a success has no failure class.
    let goal = &e["goal"];
    assert_eq!(goal["predicates"][0]["predicate"], "(in cream_cheese_1 basket_1_contain_region)", "{goal}");
    assert_eq!((&goal["predicates"][0]["held_at_start"], &goal["predicates"][0]["held_at_end"]), (&false.into(), &true.into()), "{goal}");
    assert_eq!((&goal["grasped_goal_object"], &goal["lifted_goal_object"]), (&true.into(), &true.into()), "{goal}");
    assert!(e.get("failure").is_none(), "{e}");

    let results = json(&val.join("results.json"));
    assert_eq!(results["overall"]["successes"], 1);
    let solv = json(&val.join("solvability.json"));
    assert_eq!(solv["overall"]["solved"], 1);
    assert_eq!(solv["overall"]["ceiling"], 1.0);
    assert_eq!(solv["unsolved"].as_array().unwrap().len(), 0);
    assert!(std::fs::read_to_string(val.join("solvability.md")).unwrap().contains("pick_up_the_cream_cheese"));

    // The orchestrator recorded the expert's actions like any policy's: one per executed step.
    let mcap = val.join("recordings/libero_object/task01_trial00.mcap");
    let summary = mcap_summary(&mcap);
    assert_eq!(summary["actions"].as_u64().unwrap(), steps, "{summary}");
    assert!(!summary["images"].as_array().unwrap().is_empty(), "recording asks the expert's worker to render");

    // The same instance under `run --policy expert`, without recording (no renders): same episode.
    let again = tmp.path().join("run");
    let o =
        run(&["run", "libero-object", "--tasks", "1", "--trials", "1", "--policy", "expert", "--out", again.to_str().unwrap()], 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let e2 = &episodes(&again)[0];
    assert_eq!(e2["steps"], e["steps"], "the expert is deterministic: {e2}");
    assert_eq!(e2["final_state_sha256"], e["final_state_sha256"]);

    // A report with the oracle: the expert's ceiling becomes a column.
    let rep = tmp.path().join("report");
    let o =
        run(&["report", again.to_str().unwrap(), "--oracle", val.to_str().unwrap(), "--format", "md", "--out", rep.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(md.contains("oracle (expert)") && md.contains("Instances the expert could not solve (0 of 1 episodes)"), "{md}");

    // An oracle that is not a validate run, and validate with another policy, are refused.
    let o =
        run(&["report", val.to_str().unwrap(), "--oracle", again.to_str().unwrap(), "--format", "md", "--out", rep.to_str().unwrap()], MIN);
    assert!(o.status.success(), "a `run --policy expert` is an expert run too: {}", text(&o));
    let o = run(&["validate", "libero-object", "--policy", "random:0", "--out", tmp.path().join("x").to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("validate always runs the expert"), "{}", text(&o));
}

#[test]
fn demos_are_libero_hdf5_files_whose_actions_replay_to_success() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demos");
    let o = run(
        &[
            "demos",
            "libero-object",
            "--tasks",
            "1",
            "--episodes",
            "1",
            "--image-size",
            "64x64",
            "--scenes",
            "drawn",
            "--out",
            out.to_str().unwrap(),
        ],
        5 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let index = json(&out.join("demos.json"));
    assert_eq!(index[0]["saved"], 1, "{index}");
    // A held-out scene: the env's own draw with the drawn-scene seed, not an official init state.
    assert_eq!((index[0]["scenes"].as_str(), index[0]["seed"].as_u64()), (Some("drawn"), Some(1000)), "{index}");
    assert!(index[0]["nearest_official"][0].as_f64().unwrap() > 1e-3, "{index}");
    let drawn = &episodes(&out.join("run"))[0]["drawn_scene"];
    assert_eq!(drawn["nearest_official"], index[0]["nearest_official"][0], "the journal records the same distance: {drawn}");
    let file = out.join("libero_object/pick_up_the_cream_cheese_and_place_it_in_the_basket_demo.hdf5");
    assert_eq!(index[0]["file"], file.to_str().unwrap());
    assert!(!out.join(".parts").exists(), "part files are removed once merged");
    let again = run(&["demos", "libero-object", "--tasks", "1", "--episodes", "1", "--out", out.to_str().unwrap()], MIN);
    assert!(again.status.success() && text(&again).contains("already holds a completed recording"), "{}", text(&again));
    assert_eq!(json(&out.join("demos.json"))[0]["saved"], 1, "a second call leaves the finished dataset alone");
    assert!(out.join("run/solvability.md").exists());
    let steps = episodes(&out.join("run"))[0]["steps"].as_u64().unwrap();

    let check = std::process::Command::new(python())
        .env("PYTHONPATH", repo().join("bridge_py"))
        .arg(repo().join("tests/support/check_demos.py"))
        .args([file.to_str().unwrap(), "libero_object", "1"])
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", text(&check));
    let s: serde_json::Value = serde_json::from_slice(check.stdout.split(|b| *b == b'\n').rfind(|l| l.starts_with(b"{")).unwrap()).unwrap();
    assert_eq!(s["errors"], serde_json::json!([]), "{s}");
    assert!(s["total_matches"].as_bool().unwrap(), "{s}");
    let demo = &s["demos"][0];
    assert_eq!(demo["num_samples"].as_u64().unwrap(), steps, "one sample per executed expert action: {s}");
    assert_eq!(demo["obs"]["agentview_rgb"], serde_json::json!([steps, 64, 64, 3]));
    assert_eq!(demo["obs"]["eye_in_hand_rgb"], serde_json::json!([steps, 64, 64, 3]));
    assert_eq!(demo["actions"], serde_json::json!([steps, 7]));
    assert_eq!(demo["dones_sum"], 1);
    assert!(s["agentview_std"].as_f64().unwrap() > 5.0, "a real render, not a blank frame: {s}");
    assert_eq!(s["language"], "pick up the cream cheese and place it in the basket");
    assert_eq!(s["image_convention"], "opengl");
    // LIBERO's own validity check: the stored actions, replayed from the stored init state, solve the task.
    assert_eq!(s["replay_success"], true, "{s}");
    assert_eq!(s["replay_done_at"].as_u64().unwrap(), steps, "{s}");

    // The demonstrations train a FoMoVLA (`policy train`, the real file through libhdf5), and the
    // trained checkpoint runs as any checkpoint does.
    let trained = tmp.path().join("trained");
    let preset = repo().join("harness/fomovla/presets/demo.json");
    let train_args = |steps: &str| {
        vec![
            "policy".to_string(),
            "train".into(),
            "--data".into(),
            out.to_str().unwrap().into(),
            "--init".into(),
            preset.to_str().unwrap().into(),
            "--out".into(),
            trained.to_str().unwrap().into(),
            "--steps".into(),
            steps.into(),
            "--batch".into(),
            "4".into(),
            "--warmup".into(),
            "2".into(),
            "--lr".into(),
            "3e-3".into(),
            "--save-every".into(),
            "10".into(),
        ]
    };
    let args = train_args("20");
    let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>(), 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("training on 1 demonstrations") && text(&o).contains("step 20: loss"), "{}", text(&o));
    let log: Vec<serde_json::Value> =
        std::fs::read_to_string(trained.join("train/log.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(log.len(), 20);
    assert!(log.iter().all(|l| l["loss_action"].as_f64().unwrap().is_finite()), "{log:?}");
    let cfg = json(&trained.join("config.json"));
    assert_eq!(cfg["training_data"], serde_json::json!(["libero_object/pick_up_the_cream_cheese_and_place_it_in_the_basket_demo"]));
    let stats = json(&trained.join("dataset_statistics.json"));
    let action = &stats.as_object().unwrap().values().next().unwrap()["action"];
    assert!(action["min"][6] == 0.0 && action["max"][6] == 1.0, "the expert opens and closes, in the model's 0/1 form: {stats}");
    let again = run(&args.iter().map(String::as_str).collect::<Vec<_>>(), MIN);
    assert_eq!(again.status.code(), Some(2), "a second run into a trained directory is refused: {}", text(&again));
    let mut longer = train_args("30");
    longer.push("--resume".into());
    let refused = run(&longer.iter().map(String::as_str).collect::<Vec<_>>(), MIN);
    assert_eq!(refused.status.code(), Some(2), "{}", text(&refused));
    assert!(text(&refused).contains("would not continue the same run"), "{}", text(&refused));
    // The checkpoint knows the scenes it was trained on (from demos.json): the drawn one.
    let scenes = &cfg["training_scenes"][0];
    assert_eq!(
        (scenes["scenes"].as_str(), scenes["seed"].as_u64(), &scenes["trials"]),
        (Some("drawn"), Some(1000), &serde_json::json!([0])),
        "{cfg}"
    );
    // Had it been trained on official init state 0, evaluating that state is a recorded deviation.
    let mut official = cfg.clone();
    official["training_scenes"][0]["scenes"] = "official".into();
    std::fs::write(trained.join("config.json"), serde_json::to_string_pretty(&official).unwrap()).unwrap();
    let policy = format!("fomovla:{}", trained.display());
    let evaluated = tmp.path().join("eval");
    let o = run(
        &[
            "run",
            "libero-object",
            "--tasks",
            "1",
            "--trials",
            "1",
            "--max-steps",
            "16",
            "--policy",
            &policy,
            "--out",
            evaluated.to_str().unwrap(),
        ],
        5 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let e = &episodes(&evaluated)[0];
    assert!(e["outcome"] != "error" && e["steps"].as_u64().unwrap() > 0, "the trained checkpoint acts in the simulator: {e}");
    let deviations = json(&evaluated.join("run.json"))["deviations"].clone();
    assert!(
        deviations
            .as_array()
            .unwrap()
            .iter()
            .any(|d| d.as_str().unwrap().starts_with("1 of 1 episodes start from official init states the policy was trained on")),
        "{deviations}"
    );
}

/// Failure classes on episodes whose story is known: a zero policy never reaches anything; the
/// expert cut short while carrying the object was still progressing when its budget ran out.
#[test]
fn failures_are_classified_from_the_simulators_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let story = |name: &str, policy: &str, steps: &str| {
        let out = tmp.path().join(name);
        let args = [
            "run",
            "libero-object",
            "--tasks",
            "1",
            "--trials",
            "1",
            "--max-steps",
            steps,
            "--policy",
            policy,
            "--out",
            out.to_str().unwrap(),
        ];
        let o = run(&args, 5 * MIN);
        assert!(o.status.success(), "{}", text(&o));
        let e = episodes(&out).remove(0);
        (out, e, text(&o))
    };
    let (zero, e, table) = story("zero", "zero", "30");
    assert_eq!((&e["outcome"], &e["failure"]), (&"failure".into(), &"never_reached".into()), "{e}");
    assert_eq!(e["goal"]["touched_goal_object"], false, "{e}");
    assert!(table.contains("failures: 1 never_reached"), "{table}");
    let (_, e, _) = story("cut", "expert", "90");
    assert_eq!((&e["outcome"], &e["failure"]), (&"failure".into(), &"timed_out_while_progressing".into()), "{e}");
    assert_eq!(e["goal"]["lifted_goal_object"], true, "carrying it when the budget ran out: {e}");
    // Tabulated in results.json and in the report.
    assert_eq!(json(&zero.join("results.json"))["suites"][0]["tasks"][0]["failures"], serde_json::json!({"never_reached": 1}));
    let rep = tmp.path().join("report");
    let o = run(&["report", zero.to_str().unwrap(), "--format", "md", "--out", rep.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(
        md.contains("## Why episodes failed")
            && md.contains("| 1: pick_up_the_cream_cheese_and_place_it_in_the_basket | 1 never_reached |"),
        "{md}"
    );
}
