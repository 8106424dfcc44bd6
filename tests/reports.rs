//! `fomo-eval report` and `fomo-eval compare` through the real binary, on run directories whose
//! manifest comes from a real run (tests/fixtures/run_manifest.json) and whose journals are
//! constructed with known counts.

mod common;

use std::path::Path;
use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

/// `cells`: (task, successes, failures) on libero_spatial.
fn run_dir(dir: &Path, seed: u64, cells: &[(usize, u32, u32)]) {
    std::fs::create_dir_all(dir).unwrap();
    let mut m = json(&repo().join("tests/fixtures/run_manifest.json"));
    m["config"]["seed"] = seed.into();
    std::fs::write(dir.join("run.json"), m.to_string()).unwrap();
    let mut lines = String::new();
    for &(task, s, f) in cells {
        for trial in 0..s + f {
            let success = trial < s;
            let rec = serde_json::json!({
                "suite": "libero_spatial", "task_index": task, "task_name": format!("task_{task}"),
                "instruction": "pick it up", "trial": trial, "init_state_index": trial, "seed": seed,
                "outcome": if success { "success" } else { "failure" }, "success": success,
                "steps": if success { 120 } else { 220 }, "max_steps": 220, "wall_s": 30.0,
                "frames_sha256": "00", "final_state_sha256": "00", "attempts": 1, "worker": "w0",
            });
            lines.push_str(&rec.to_string());
            lines.push('\n');
        }
    }
    std::fs::write(dir.join("episodes.jsonl"), lines).unwrap();
}

#[test]
fn compare_exits_1_on_a_regression_0_otherwise_2_when_incomparable() {
    let tmp = tempfile::tempdir().unwrap();
    let (base, worse, same, other) = (tmp.path().join("base"), tmp.path().join("worse"), tmp.path().join("same"), tmp.path().join("other"));
    run_dir(&base, 7, &[(0, 45, 5), (1, 20, 30)]);
    run_dir(&worse, 7, &[(0, 30, 20), (1, 21, 29)]);
    run_dir(&same, 7, &[(0, 44, 6), (1, 20, 30)]);
    run_dir(&other, 0, &[(0, 44, 6)]);
    let arg = |p: &Path| p.to_str().unwrap().to_string();

    let o = run(&["compare", &arg(&base), &arg(&worse), "--json", &arg(&tmp.path().join("cmp.json"))], MIN);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.lines().any(|l| l.starts_with("libero_spatial/0: task_0") && l.ends_with("REGRESSED")), "{out}");
    assert!(out.lines().any(|l| l.starts_with("libero_spatial/1: task_1") && l.ends_with("UNCHANGED")), "{out}");
    let cmp = json(&tmp.path().join("cmp.json"));
    assert_eq!(cmp[0]["scope"], "overall");

    let o = run(&["compare", &arg(&base), &arg(&same)], MIN);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));

    let o = run(&["compare", &arg(&base), &arg(&other)], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("seed: baseline 7, candidate 0") && err.contains("instance sets differ"), "{err}");

    let o = run(&["compare", &arg(&base), &arg(&tmp.path().join("missing"))], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

#[test]
fn report_writes_every_format_for_a_comparison() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    run_dir(&a, 7, &[(0, 8, 2), (1, 0, 10)]);
    run_dir(&b, 7, &[(0, 10, 0), (1, 5, 5)]);
    let out = tmp.path().join("report");
    let o = run(&["report", a.to_str().unwrap(), b.to_str().unwrap(), "--labels", "base,cand", "--out", out.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| 0: task_0 | 80.0 [49.0, 94.3] (8/10) | 100.0 [72.2, 100.0] (10/10) |"), "{md}");
    let tex = std::fs::read_to_string(out.join("table.tex")).unwrap();
    assert!(tex.contains("base & 40.0 & 40.0 \\\\") && tex.contains("cand & 75.0 & 75.0 \\\\"), "{tex}");
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 3, "{csv}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.ends_with("</html>\n"));
    let o = run(&["report", a.to_str().unwrap(), "--format", "pdf"], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}
