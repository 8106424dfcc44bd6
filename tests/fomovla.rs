//! The native FoMoVLA policy end to end: a demo checkpoint written by the real binary, loaded by
//! real libtorch, driving real LIBERO workers; and checkpoints that are broken in the ways users
//! break them, refused before any episode starts.

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

fn init_demo(dir: &Path) {
    let o = run(&["policy", "init-demo", dir.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
}

/// Two episodes batched across two workers (and recorded, so the optional heads run as well) give
/// exactly the frames and actions of the same two episodes run one at a time without recording:
/// the flow-matching noise depends only on (seed, episode, step), padding never leaks into a
/// sample and the heads never touch the action path.
#[test]
fn demo_checkpoint_drives_libero_and_batching_changes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let ckpt = tmp.path().join("demo");
    init_demo(&ckpt);
    let info = run(&["policy", "info", ckpt.to_str().unwrap()], MIN);
    assert!(info.status.success(), "{}", text(&info));
    let shown = String::from_utf8_lossy(&info.stdout);
    assert!(shown.contains("foresight tokens K=16"), "{shown}");
    assert!(
        shown.contains(
            "foresight_decoder (drawn in recordings), track_projector (drawn in recordings), visibility_head (drawn in recordings)"
        ),
        "{shown}"
    );
    assert!(!shown.contains("differs"), "checkpoint and config disagree:\n{shown}");

    let policy = format!("fomovla:{}", ckpt.display());
    let (a, b) = (tmp.path().join("batched"), tmp.path().join("serial"));
    let common = ["run", "libero-spatial", "--tasks", "0", "--trials", "2", "--max-steps", "16", "--policy", &policy];
    // Recording runs the optional heads too; the actions must not change for it.
    let oa = run(&[&common[..], &["--workers", "2", "--record", "mcap", "--out", a.to_str().unwrap()]].concat(), 8 * MIN);
    assert!(oa.status.success(), "{}", text(&oa));
    let ob = run(&[&common[..], &["--workers", "1", "--out", b.to_str().unwrap()]].concat(), 8 * MIN);
    assert!(ob.status.success(), "{}", text(&ob));

    let (ea, eb) = (episodes(&a), episodes(&b));
    assert_eq!(ea.len(), 2, "{}", text(&oa));
    for e in &ea {
        assert_eq!(e["steps"], 16, "{e}");
        assert_eq!(e["outcome"], "failure", "random weights do not solve LIBERO: {e}");
    }
    assert_eq!(by_key(&ea), by_key(&eb), "batched and serial runs differ");
    let m = json(&a.join("run.json"));
    assert_eq!(m["policy"]["cameras"], serde_json::json!(["agentview"]));
    assert_eq!(m["policy"]["image_size"], serde_json::json!([224, 224]));
    assert_eq!(m["policy"]["chunk_len"], 8);
    assert_eq!(m["policy_details"]["architecture"], "fomovla", "{}", m["policy_details"]);
    assert_eq!(m["policy_details"]["dtype"], "Float");
    // Random weights are said where the numbers are shown, and the smoke run's deviations too.
    assert_eq!(m["policy_details"]["random_weights"], true);
    let shown = text(&ob);
    assert!(shown.contains("WARNING: the policy's checkpoint has RANDOM weights"), "{shown}");
    assert!(shown.contains("deviations from the official protocol: "), "{shown}");
    assert_eq!(m["resize"], "bilinear", "the policy's own resize convention is used and recorded");

    // Resuming: the device is runtime, so it may change; the first command again with `--resume`
    // added is accepted; a protocol argument that differs is refused by name, with both values.
    let a_dir = a.to_str().unwrap();
    let o = run(&["run", "--resume", a_dir, "--device", "cpu"], 2 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let o = run(&[&common[..], &["--record", "mcap", "--resume", a_dir]].concat(), 2 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let o = run(&["run", "--resume", a_dir, "--trials", "3", "--max-steps", "16"], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--trials: stored 2, given 3"), "{}", text(&o));
    assert!(!String::from_utf8_lossy(&o.stderr).contains("--max-steps"), "an equal value is no difference: {}", text(&o));
    assert_eq!(episodes(&a).len(), 2, "nothing ran again");
    let sessions = json(&a.join("run.json"))["sessions"].clone();
    assert_eq!(sessions.as_array().unwrap().len(), 3, "{sessions}");
    assert_eq!((&sessions[1]["device"], &sessions[1]["workers_asked"]), (&serde_json::json!("cpu"), &serde_json::json!(2)), "{sessions}");
    assert_eq!(sessions[2]["device"], "cpu", "a resume without --device keeps the last one: {sessions}");
}

fn run_fails_with(policy: &str, tmp: &Path, needles: &[&str]) {
    let out = tmp.join(format!("run-{}", needles[0].len()));
    let o = run(
        &["run", "libero-spatial", "--tasks", "0", "--trials", "1", "--max-steps", "4", "--policy", policy, "--out", out.to_str().unwrap()],
        2 * MIN,
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}:\n{err}");
    }
    assert!(episodes(&out).is_empty(), "no episode may start with a broken checkpoint");
}

#[test]
fn broken_checkpoints_are_refused_with_every_problem_named() {
    let tmp = tempfile::tempdir().unwrap();
    run_fails_with(&format!("fomovla:{}", tmp.path().join("nowhere").display()), tmp.path(), &["does not exist", "init-demo"]);

    // An unknown config key.
    let ckpt = tmp.path().join("typo");
    init_demo(&ckpt);
    let cfg =
        std::fs::read_to_string(ckpt.join("config.json")).unwrap().replacen("\"num_foresight_tokens\"", "\"num_foresigth_tokens\"", 1);
    std::fs::write(ckpt.join("config.json"), cfg).unwrap();
    run_fails_with(&format!("fomovla:{}", ckpt.display()), tmp.path(), &["num_foresigth_tokens"]);

    // A renamed tensor (same length, so the safetensors header stays valid): missing + unexpected.
    let ckpt = tmp.path().join("renamed");
    init_demo(&ckpt);
    let file = ckpt.join("model.safetensors");
    let mut bytes = std::fs::read(&file).unwrap();
    let (from, to) = (b"action_model.action_decoder.layer2.bias", b"action_model.action_decoder.layer2.biaz");
    let at = bytes.windows(from.len()).position(|w| w == from).unwrap();
    bytes[at..at + to.len()].copy_from_slice(to);
    std::fs::write(&file, bytes).unwrap();
    run_fails_with(
        &format!("fomovla:{}", ckpt.display()),
        tmp.path(),
        &[
            "missing tensor action_model.action_decoder.layer2.bias",
            "unexpected tensor action_model.action_decoder.layer2.biaz",
            "2 problems",
        ],
    );
}

/// `--device cuda` without a usable GPU: refused before any episode with one line that says why and
/// what fixes it. On the CPU-only libtorch (`make setup` here) it names that libtorch and the set-up
/// command of the CUDA one; on the CUDA libtorch (`make setup FOMO_TORCH=cuda`, which
/// scripts/try_cuda_install.sh forces on this GPU-less machine) it says there is no CUDA device.
#[test]
fn cuda_without_a_gpu_is_refused_with_the_reason() {
    if Path::new("/proc/driver/nvidia/version").exists() {
        eprintln!("an NVIDIA driver is present: --device cuda may work here, so this test has nothing to check");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let ckpt = tmp.path().join("demo");
    init_demo(&ckpt);
    let out = tmp.path().join("run");
    let policy = format!("fomovla:{}", ckpt.display());
    let args = ["run", "libero-spatial", "--tasks", "0", "--trials", "1", "--max-steps", "4", "--device", "cuda"];
    let o = run(&[&args[..], &["--policy", &policy, "--out", out.to_str().unwrap()]].concat(), 2 * MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    let libtorch = std::env::var("LIBTORCH").map(PathBuf::from).unwrap_or_else(|_| repo().join(".deps/libtorch"));
    if libtorch.join("lib/libtorch_cuda.so").exists() {
        assert!(err.contains("--device cuda: no CUDA device: this CUDA libtorch (") && err.contains("sees 0 (no NVIDIA driver"), "{err}");
    } else {
        assert!(
            err.contains("--device cuda: fomo-eval is linked with a CPU-only libtorch (") && err.contains(".deps/libtorch/lib"),
            "{err}"
        );
        assert!(err.contains("make setup FOMO_TORCH=cuda"), "{err}");
    }
    assert_eq!(err.lines().filter(|l| l.contains("--device cuda")).count(), 1, "one line: {err}");
    assert!(episodes(&out).is_empty());
}

/// scripts/convert_starvla_checkpoint.py on a safetensors checkpoint (standard library only):
/// a DDP-style `module.` prefix added and removed again gives the fixture's tensors byte for byte,
/// a config.json that matches the fixture's, and a checkpoint that loads strictly and acts.
#[test]
fn starvla_checkpoints_convert_byte_for_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let fixture = repo().join("tests/fixtures/fomovla");
    let want = json(&fixture.join("config.json"));
    let (v, t, am) = (&want["vision"], &want["text"], &want["action_model"]);
    // The base VLM directory (Qwen3-VL's config layout) and StarVLA's training config, as JSON.
    let base = tmp.path().join("base");
    std::fs::create_dir_all(&base).unwrap();
    let mut text_config = t.clone();
    text_config["rope_parameters"] = serde_json::json!({"rope_theta": t["rope_theta"], "mrope_section": t["mrope_section"]});
    std::fs::write(
        base.join("config.json"),
        serde_json::json!({"vision_config": v, "text_config": text_config, "tie_word_embeddings": false}).to_string(),
    )
    .unwrap();
    std::fs::write(
        base.join("preprocessor_config.json"),
        r#"{"min_pixels": 65536, "max_pixels": 16777216, "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5]}"#,
    )
    .unwrap();
    std::fs::copy(fixture.join("tokenizer.json"), base.join("tokenizer.json")).unwrap();
    let dit = &am["dit"];
    let starvla = serde_json::json!({
        "framework": {"action_model": {
            "action_model_type": "DiT-B", "action_dim": am["action_dim"], "future_action_window_size": am["action_horizon"].as_u64().unwrap() - 1,
            "hidden_size": am["hidden_size"], "num_target_vision_tokens": am["num_target_vision_tokens"], "max_seq_len": am["max_seq_len"],
            "diffusion_model_cfg": {"num_layers": dit["num_layers"], "num_attention_heads": dit["num_attention_heads"], "attention_head_dim": dit["attention_head_dim"],
                                    "output_dim": dit["output_dim"], "max_num_positional_embeddings": dit["max_num_positional_embeddings"]},
        }},
        "datasets": {"vla_data": {"image_size": [224, 224]}},
    });
    let starvla_file = tmp.path().join("starvla.json");
    std::fs::write(&starvla_file, starvla.to_string()).unwrap();
    let convert = |checkpoint: &Path, out: &Path, extra: &[&str]| {
        let o = std::process::Command::new(python())
            .arg(repo().join("scripts/convert_starvla_checkpoint.py"))
            .args([
                "--checkpoint",
                checkpoint.to_str().unwrap(),
                "--starvla-config",
                starvla_file.to_str().unwrap(),
                "--base-vlm",
                base.to_str().unwrap(),
            ])
            .args([
                "--statistics",
                fixture.join("dataset_statistics.json").to_str().unwrap(),
                "--dataset",
                "libero_spatial_no_noops",
                "--out",
                out.to_str().unwrap(),
            ])
            .args(["--fomovla", "--foresight-tokens", "4"])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
    };
    let (ddp, back) = (tmp.path().join("ddp"), tmp.path().join("converted"));
    convert(&fixture.join("model.safetensors"), &ddp, &["--prefix-map", "=module."]);
    convert(&ddp.join("model.safetensors"), &back, &["--prefix-map", "module.=", "--heads", "3,24,2"]);

    let got = json(&back.join("config.json"));
    for key in ["architecture", "vision", "text", "layout", "action_model", "actions", "cameras", "heads"] {
        assert_eq!(got[key], want[key], "config.json {key}");
    }
    let (a, b) = (std::fs::read(fixture.join("model.safetensors")).unwrap(), std::fs::read(back.join("model.safetensors")).unwrap());
    let (a, b) = (safetensors::SafeTensors::deserialize(&a).unwrap(), safetensors::SafeTensors::deserialize(&b).unwrap());
    let names = |s: &safetensors::SafeTensors| {
        let mut n: Vec<String> = s.names().into_iter().cloned().collect();
        n.sort();
        n
    };
    assert_eq!(names(&a), names(&b));
    for n in names(&a) {
        let (x, y) = (a.tensor(&n).unwrap(), b.tensor(&n).unwrap());
        assert!(x.dtype() == y.dtype() && x.shape() == y.shape() && x.data() == y.data(), "{n} differs");
    }
    let info = run(&["policy", "info", back.to_str().unwrap()], MIN);
    assert!(info.status.success() && !String::from_utf8_lossy(&info.stdout).contains("differs"), "{}", text(&info));
    let bench = run(&["policy", "bench", back.to_str().unwrap(), "--batch", "1", "--calls", "1", "--warmup", "0"], MIN);
    assert!(bench.status.success(), "the converted checkpoint loads strictly and acts: {}", text(&bench));
}

/// The committed checkpoint (the main job's policy; docs/fomovla.md, "The committed checkpoint")
/// through `run` on libero-object task 0 from official init states it was never trained on (10 of
/// 10 in the documented evaluation): the closed loop over every convention that training and
/// evaluation share (rotation, resize, gripper sign, normalization). Its file is the one whose
/// digest the docs state, and `run` records no training-scene overlap for it.
#[test]
fn the_committed_checkpoint_succeeds_in_closed_loop() {
    let ckpt = repo().join("checkpoints/fomovla-cpu-libero-object");
    let sum = std::process::Command::new("sha256sum").arg(ckpt.join("model.safetensors")).output().unwrap();
    let digest = String::from_utf8_lossy(&sum.stdout).split_whitespace().next().unwrap_or_default().to_string();
    let doc = std::fs::read_to_string(repo().join("docs/fomovla.md")).unwrap();
    assert!(digest.len() == 64 && doc.contains(&digest), "docs/fomovla.md does not state the checkpoint's sha256 {digest}");

    let info = run(&["policy", "info", ckpt.to_str().unwrap()], MIN);
    let shown = String::from_utf8_lossy(&info.stdout);
    assert!(
        info.status.success()
            && shown.contains("training data: 10 files (libero_object/")
            && shown.contains("10 tasks of libero_object drawn scenes"),
        "{}",
        text(&info)
    );

    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let policy = format!("fomovla:{}", ckpt.display());
    let o = run(
        &["run", "libero-object", "--tasks", "0", "--trials", "2", "--workers", "2", "--policy", &policy, "--out", out.to_str().unwrap()],
        8 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let eps = episodes(&out);
    assert_eq!(eps.len(), 2, "{}", text(&o));
    let solved = eps.iter().filter(|e| e["success"] == true).count();
    assert!(solved >= 1, "the trained checkpoint solved none of 2 episodes of a task it solves 10 of 10 times: {eps:?}");
    let deviations = json(&out.join("run.json"))["deviations"].to_string();
    assert!(!deviations.contains("trained on"), "drawn-scene training data is no overlap: {deviations}");
    assert_eq!(json(&out.join("run.json"))["policy_details"]["random_weights"], false, "trained, not a demo checkpoint");
    assert!(!text(&o).contains("RANDOM weights"), "{}", text(&o));
}
