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
    run_dir_scenes(dir, seed, cells, false)
}

/// As [`run_dir`]; with `scenes`, each record carries the digest of its starting scene (the same
/// for the same episode in every run, as a real run records it).
fn run_dir_scenes(dir: &Path, seed: u64, cells: &[(usize, u32, u32)], scenes: bool) {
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
            let mut rec = rec;
            if scenes {
                rec["start_state_sha256"] = format!("scene {task}/{trial}").into();
            }
            lines.push_str(&rec.to_string());
            lines.push('\n');
        }
    }
    std::fs::write(dir.join("episodes.jsonl"), lines).unwrap();
}

/// Two runs of the same plan under `dir` (a: 8/10 and 0/10 on tasks 0 and 1; b: 10/10 and 5/10).
fn two_runs(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let (a, b) = (dir.join("a"), dir.join("b"));
    run_dir(&a, 7, &[(0, 8, 2), (1, 0, 10)]);
    run_dir(&b, 7, &[(0, 10, 0), (1, 5, 5)]);
    (a, b)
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
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 of 4 cells paired"), "journals without scene digests: {}", text(&o));

    // The same counts on identical scenes: paired, McNemar's test, the discordant pairs shown and in the JSON.
    let (pa, pb) = (tmp.path().join("paired-a"), tmp.path().join("paired-b"));
    run_dir_scenes(&pa, 7, &[(0, 45, 5), (1, 20, 30)], true);
    run_dir_scenes(&pb, 7, &[(0, 30, 20), (1, 21, 29)], true);
    let o = run(&["compare", &arg(&pa), &arg(&pb), "--json", &arg(&tmp.path().join("paired.json"))], MIN);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("4 of 4 cells paired"), "{out}");
    assert!(out.lines().any(|l| l.starts_with("libero_spatial/0: task_0") && l.contains(" 15/0 ") && l.ends_with("REGRESSED")), "{out}");
    let cmp = json(&tmp.path().join("paired.json"));
    let t0 = cmp.as_array().unwrap().iter().find(|c| c["scope"] == "libero_spatial/0: task_0").unwrap();
    assert_eq!(t0["test"], serde_json::json!({"name": "mcnemar_exact", "pairs": 50, "baseline_only": 15, "candidate_only": 0}));
    assert!(t0["p_adjusted"].as_f64().unwrap() >= t0["p_value"].as_f64().unwrap());

    let o = run(&["compare", &arg(&base), &arg(&other)], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("seed: baseline 7, candidate 0") && err.contains("instance sets differ"), "{err}");

    let o = run(&["compare", &arg(&base), &arg(&tmp.path().join("missing"))], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));

    // One run directory twice, under two spellings: a mistake, named (it used to pass silently).
    let again = format!("{}/../base", arg(&base));
    for args in [vec!["compare", &arg(&base), &again], vec!["report", &arg(&base), &again]] {
        let o = run(&args, MIN);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(String::from_utf8_lossy(&o.stderr).contains("given twice"), "{args:?}: {}", text(&o));
    }
}

#[test]
fn report_writes_every_format_for_a_comparison() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = two_runs(tmp.path());
    let out = tmp.path().join("report");
    let o = run(&["report", a.to_str().unwrap(), b.to_str().unwrap(), "--labels", "base,cand", "--out", out.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("| 0: task_0 | 80.0 [49.0, 94.3] (8/10) | 100.0 [72.2, 100.0] (10/10) |"), "{md}");
    let tex = std::fs::read_to_string(out.join("table.tex")).unwrap();
    assert!(tex.contains("base & 40.0 {\\scriptsize [21.9, 61.3]} & 40.0 \\\\"), "{tex}");
    assert!(tex.contains("cand & 75.0 {\\scriptsize [53.1, 88.8]} & 75.0 \\\\"), "{tex}");
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 3, "{csv}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.ends_with("</html>\n"));
    let o = run(&["report", a.to_str().unwrap(), "--format", "pdf"], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

/// The HTML report in real headless Chromium (Debian's, driven over the DevTools protocol by
/// tests/support/check_html.py): it renders, logs no console error, throws nothing and fetches
/// nothing; and the checker itself does catch a page that errs and fetches.
#[test]
fn html_report_renders_in_headless_chromium() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = two_runs(tmp.path());
    let out = tmp.path().join("report");
    let o = run(&["report", a.to_str().unwrap(), b.to_str().unwrap(), "--format", "html", "--out", out.to_str().unwrap()], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let check = |page: &Path| chromium_check(page.to_str().unwrap(), None);
    let r = check(&out.join("report.html"));
    assert_eq!(r["console_errors"], serde_json::json!([]), "{r}");
    assert_eq!(r["exceptions"], serde_json::json!([]), "{r}");
    assert_eq!(r["requests"], serde_json::json!([]), "self-contained: {r}");
    assert_eq!(r["title"], "fomo-eval report");
    assert!(r["svg"].as_u64().unwrap() >= 3 && r["table"].as_u64().unwrap() >= 1, "{r}");
    assert!(r["screenshot_bytes"].as_u64().unwrap() > 10_000, "a blank page is a few kB: {r}");

    let bad = tmp.path().join("bad.html");
    std::fs::write(&bad, "<!DOCTYPE html><html><body><script>console.error('boom'); nope();</script><img src=\"https://example.invalid/x.png\"></body></html>").unwrap();
    let r = check(&bad);
    assert!(r["console_errors"].to_string().contains("boom") && !r["exceptions"].as_array().unwrap().is_empty(), "{r}");
    assert_eq!(r["requests"], serde_json::json!(["https://example.invalid/x.png"]), "{r}");
}

/// `fomo-eval view` of two runs in real headless Chromium: one row per episode with both runs'
/// outcomes, and the page's own filters (outcome, task, failure class, disagreement, a filter
/// given in the address) leave the rows they should; nothing is fetched, nothing throws.
#[test]
fn view_filters_the_episodes_of_two_runs_in_headless_chromium() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = two_runs(tmp.path());
    // Three of a's failures on task 1 with a failure class, as the journal records it.
    let journal = std::fs::read_to_string(a.join("episodes.jsonl")).unwrap();
    let lines: Vec<String> = journal
        .lines()
        .map(|l| {
            let mut r: serde_json::Value = serde_json::from_str(l).unwrap();
            if r["task_index"] == 1 && r["trial"].as_u64().unwrap() < 3 {
                r["failure"] = "never_grasped".into();
            }
            r.to_string()
        })
        .collect();
    std::fs::write(a.join("episodes.jsonl"), lines.join("\n") + "\n").unwrap();
    let out = tmp.path().join("view");
    let args = ["view", a.to_str().unwrap(), b.to_str().unwrap(), "--labels", "base,cand", "--out", out.to_str().unwrap()];
    let o = run(&args, MIN);
    assert!(o.status.success(), "{}", text(&o));
    let page = out.join("index.html");
    assert!(text(&o).contains(&format!("wrote {}", page.display())), "{}", text(&o));
    let script = "(async () => {\
        const rows = () => document.querySelectorAll('#episodes tbody tr').length;\
        const set = (id, v) => { const e = document.getElementById(id); if (e.type === 'checkbox') e.checked = v; else e.value = v; e.dispatchEvent(new Event('change')); };\
        const out = {all: rows(), heads: [...document.querySelectorAll('#episodes thead th')].map(t => t.textContent), shown: document.getElementById('shown').textContent};\
        set('f-outcome', 'failure'); out.failure = rows(); out.hash = location.hash; set('f-outcome', '');\
        set('f-task', 'libero_spatial/1'); out.task1 = rows(); set('f-task', '');\
        set('f-failure', 'never_grasped'); out.never_grasped = rows(); set('f-failure', '');\
        set('f-disagree', true); out.disagree = rows(); out.disagree_shown = document.getElementById('shown').textContent; set('f-disagree', false);\
        out.family_hidden = document.getElementById('l-family').hidden;\
        return JSON.stringify(out); })()";
    let r = chromium_check(page.to_str().unwrap(), Some(script));
    assert_eq!(
        (&r["console_errors"], &r["exceptions"], &r["requests"]),
        (&serde_json::json!([]), &serde_json::json!([]), &serde_json::json!([])),
        "{r}"
    );
    assert_eq!(r["title"], "fomo-eval view");
    let got: serde_json::Value = serde_json::from_str(r["script"].as_str().expect("the script's JSON")).unwrap();
    assert_eq!(got["heads"], serde_json::json!(["suite / task", "trial", "instruction", "base", "cand"]), "{got}");
    assert_eq!(got["all"], 20, "{got}");
    assert_eq!(got["shown"], "20 of 20 episodes shown. base: 8/20 succeeded; cand: 15/20 succeeded.", "{got}");
    // Failed in some run: a's 2 on task 0 and 10 on task 1 (b's 5 failures there among them).
    assert_eq!((got["failure"].as_u64(), got["hash"].as_str()), (Some(12), Some("#outcome=failure")), "{got}");
    assert_eq!((got["task1"].as_u64(), got["never_grasped"].as_u64()), (Some(10), Some(3)), "{got}");
    // Disagreements: task 0 trials 8-9 and task 1 trials 0-4.
    assert_eq!(got["disagree"], 7, "{got}");
    assert_eq!(got["disagree_shown"], "7 of 20 episodes shown. base: 0/7 succeeded; cand: 7/7 succeeded.", "{got}");
    assert_eq!(got["family_hidden"], true, "libero_spatial has no perturbation families");
    // A filter in the address applies when the page opens.
    let r = chromium_check(
        &format!("{}#task=libero_spatial%2F0&outcome=failure", page.display()),
        Some("String(document.querySelectorAll('#episodes tbody tr').length)"),
    );
    assert_eq!(r["script"], "2", "{r}");
    // Bad input: a folder that is not a run, named; nothing written.
    let o = run(&["view", tmp.path().to_str().unwrap(), "--out", tmp.path().join("nothing").to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(!tmp.path().join("nothing").exists());
}

/// `view --serve`: the page and the runs' files over HTTP on 127.0.0.1, byte ranges as a video
/// element asks for them, nothing outside the runs and the page.
#[test]
fn view_serves_the_page_and_the_runs_over_http() {
    use std::io::{BufRead, Read, Write};
    let tmp = tempfile::tempdir().unwrap();
    // Served: work/ (the deepest folder holding the run and the page); secret.txt beside it is not.
    let a = tmp.path().join("work/runs/a");
    run_dir(&a, 7, &[(0, 1, 1)]);
    std::fs::write(tmp.path().join("secret.txt"), "not served").unwrap();
    let out = tmp.path().join("work/view");
    // Killed when the test ends, failed assertions included: a server left behind never exits.
    struct Server(std::process::Child);
    impl Drop for Server {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let mut server = Server(spawn_piped(&["view", a.to_str().unwrap(), "--out", out.to_str().unwrap(), "--serve", "--port", "0"]));
    let mut lines = std::io::BufReader::new(server.0.stdout.take().unwrap()).lines();
    let wrote = lines.next().unwrap().unwrap();
    assert!(wrote.starts_with("wrote "), "{wrote}");
    let serving = lines.next().unwrap().unwrap();
    let url = serving.split(" on ").nth(1).and_then(|s| s.split(' ').next()).unwrap().to_string();
    assert!(url.starts_with("http://127.0.0.1:") && url.ends_with("/view/index.html"), "{serving}");
    let host = url.trim_start_matches("http://").split('/').next().unwrap().to_string();
    let get = |path: &str, extra: &str| -> String {
        let mut s = std::net::TcpStream::connect(&host).unwrap();
        write!(s, "GET {path} HTTP/1.1\r\nHost: {host}\r\n{extra}\r\n").unwrap();
        let mut answer = String::new();
        s.read_to_string(&mut answer).unwrap();
        answer
    };
    let page = get("/view/index.html", "");
    assert!(page.starts_with("HTTP/1.1 200 OK") && page.contains("<title>fomo-eval view</title>"), "{page}");
    let part = get("/runs/a/run.json", "Range: bytes=0-9\r\n");
    let first10 = std::str::from_utf8(&std::fs::read(a.join("run.json")).unwrap()[..10]).unwrap().to_string();
    assert!(
        part.starts_with("HTTP/1.1 206") && part.contains("Content-Length: 10\r\n") && part.ends_with(&format!("\r\n\r\n{first10}")),
        "{part}"
    );
    for outside in ["/../secret.txt", "/view/../../secret.txt", "/%2e%2e/secret.txt", "/runs/a/missing"] {
        assert!(get(outside, "").starts_with("HTTP/1.1 404"), "{outside}");
    }
}

/// A nightly job of zero-policy libero-spatial episodes of 4 steps, writing under `dir`: the job
/// file and its runs folder.
fn nightly_job(dir: &Path, keys: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let (job, runs) = (dir.join("job.toml"), dir.join("nightly"));
    let text = format!("suite = \"libero-spatial\"\npolicy = \"zero\"\nmax_steps = 4\nruns_dir = \"{}\"\n{keys}", runs.display());
    std::fs::write(&job, text).unwrap();
    (job, runs)
}

/// A real nightly job (tiny: one episode of 4 steps) through the binary: the first night becomes
/// the accepted baseline, the second is compared with it and, being identical, accepted too.
#[test]
fn nightly_job_runs_registers_and_gates() {
    let tmp = tempfile::tempdir().unwrap();
    // One episode cannot show any drop: accepted only because the job says so.
    let (job, runs) = nightly_job(tmp.path(), "tasks = [0]\ntrials = 1\naccept_underpowered = true\n");
    let first = run(&["nightly", job.to_str().unwrap()], 5 * MIN);
    assert!(first.status.success(), "{}", text(&first));
    assert!(String::from_utf8_lossy(&first.stdout).contains("first baseline"), "{}", text(&first));
    assert!(String::from_utf8_lossy(&first.stdout).contains("UNDERPOWERED: with 1 evaluated episodes"), "{}", text(&first));
    let second = run(&["nightly", job.to_str().unwrap()], 5 * MIN);
    assert!(second.status.success(), "{}", text(&second));
    assert!(String::from_utf8_lossy(&second.stdout).contains("new accepted baseline"), "{}", text(&second));
    let hist = run(&["history", "--db", runs.join("history.sqlite").to_str().unwrap()], MIN);
    assert!(hist.status.success(), "{}", text(&hist));
    let shown = String::from_utf8_lossy(&hist.stdout);
    assert_eq!(shown.matches("yes").count(), 2, "{shown}");
    // The same trend for scripts: stdout is JSON alone, one point per run and member suite.
    let json = run(&["history", "--db", runs.join("history.sqlite").to_str().unwrap(), "--json"], MIN);
    assert!(json.status.success(), "{}", text(&json));
    let points: serde_json::Value = serde_json::from_slice(&json.stdout).expect("history --json prints JSON");
    let points = points.as_array().unwrap();
    assert_eq!(points.len(), 2, "{points:?}");
    assert!(points.iter().all(|p| p["suite"] == "libero_spatial" && p["accepted"] == true && p["evaluated"] == 1), "{points:?}");
    let suites: serde_json::Value =
        serde_json::from_slice(&run(&["list", "suites", "--json"], MIN).stdout).expect("list --json prints JSON");
    assert!(suites.as_array().unwrap().iter().any(|s| s["name"] == "libero-spatial" && s["members"][0]["max_steps"] == 220), "{suites}");
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "suite = \"libero-spatial\"\npolicy = \"zero\"\ntrails = 1\n").unwrap();
    let o = run(&["nightly", bad.to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

/// `until_decided`: the second night pairs its episodes with the first's, looks after each round
/// of trials, stops once the check has decided, records how, and leaves the full run the baseline.
#[test]
fn nightly_stops_when_the_check_has_decided() {
    let tmp = tempfile::tempdir().unwrap();
    // Zero against zero: every pair concordant. min_effect 0.5 and beta 0.2 decide after 8 pairs
    // (fomo_core::sequential), the second of 3 rounds of 2 trials of 2 tasks.
    let keys = "tasks = [0, 1]\ntrials = 6\nuntil_decided = true\nmin_effect = 0.5\nbeta = 0.2\nlooks = 3\naccept_underpowered = true\n";
    let (job, runs) = nightly_job(tmp.path(), keys);
    let first = run(&["nightly", job.to_str().unwrap()], 5 * MIN);
    assert!(first.status.success() && text(&first).contains("first baseline"), "{}", text(&first));
    let second = run(&["nightly", job.to_str().unwrap()], 5 * MIN);
    let shown = text(&second);
    assert!(second.status.success(), "{shown}");
    assert!(shown.contains("check 1 of 3: 4 pairs on identical scenes") && shown.contains("not decided: the next round runs"), "{shown}");
    assert!(shown.contains("check 2 of 3: 8 pairs") && shown.contains("decided: no regression; 4 episode(s) not run"), "{shown}");
    assert!(shown.contains("the baseline stays"), "{shown}");
    let mut dirs: Vec<_> = std::fs::read_dir(&runs).unwrap().flatten().map(|e| e.path()).filter(|p| p.join("run.json").exists()).collect();
    dirs.sort();
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dirs[1].join("run.json")).unwrap()).unwrap();
    assert_eq!(manifest["status"], "decided");
    let check = &manifest["sequential"];
    assert_eq!(
        (check["decision"].as_str(), check["looks"].as_u64(), check["episodes_saved"].as_u64()),
        (Some("no_regression"), Some(2), Some(4))
    );
    assert_eq!(check["baseline"].as_str().map(std::path::Path::new), Some(std::path::absolute(&dirs[0]).unwrap().as_path()));
    let journal = std::fs::read_to_string(dirs[1].join("episodes.jsonl")).unwrap();
    assert_eq!(journal.lines().count(), 8, "the first two rounds, each episode once");
    assert!(dirs[1].join("comparison.json").exists() && dirs[1].join("report/report.md").exists());
    let hist = run(&["history", "--db", runs.join("history.sqlite").to_str().unwrap(), "--json"], MIN);
    let points: serde_json::Value = serde_json::from_slice(&hist.stdout).expect("history --json prints JSON");
    let accepted: Vec<bool> = points.as_array().unwrap().iter().map(|p| p["accepted"] == true).collect();
    assert_eq!(accepted, [true, false], "a run stopped early does not become the baseline");
    // The episodes it did not run are still its plan: --resume runs them, once each.
    let resumed = run(&["run", "--resume", dirs[1].to_str().unwrap()], 5 * MIN);
    assert!(resumed.status.success(), "{}", text(&resumed));
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dirs[1].join("run.json")).unwrap()).unwrap();
    assert_eq!((manifest["status"].as_str(), manifest["sequential"]["decision"].as_str()), (Some("completed"), Some("no_regression")));
    let journal = std::fs::read_to_string(dirs[1].join("episodes.jsonl")).unwrap();
    let keys: std::collections::BTreeSet<String> = journal
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .map(|r| format!("{}/{}", r["task_index"], r["trial"]))
        .collect();
    assert_eq!((journal.lines().count(), keys.len()), (12, 12));
}

/// Registrations killed at random points leave a consistent history: SQLite's integrity check
/// passes and every registered run has all its cells (a registration is one transaction).
#[test]
fn the_history_survives_a_killed_registration() {
    let tmp = tempfile::tempdir().unwrap();
    let db = tmp.path().join("history.sqlite");
    // Bad input names the file and leaves nothing behind: a text file as the database, a directory
    // that holds no run (the database is not even created).
    let text_file = tmp.path().join("notes.txt");
    std::fs::write(&text_file, "not a database\n").unwrap();
    let o = run(&["history", "--db", text_file.to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("notes.txt is not a fomo-eval run history"), "{}", text(&o));
    let o = run(&["history", "--db", db.to_str().unwrap(), "--register", tmp.path().to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(!db.exists(), "registering a non-run created {}", db.display());
    let dirs: Vec<String> = (0..30)
        .map(|i| {
            let d = tmp.path().join(format!("run{i}"));
            run_dir(&d, 7, &[(0, i % 5, 5 - i % 5), (1, 1, 1)]);
            d.to_str().unwrap().to_string()
        })
        .collect();
    for delay_ms in [0u64, 3, 8, 15, 30, 60] {
        let mut args = vec!["history", "--db", db.to_str().unwrap(), "--register"];
        args.extend(dirs.iter().map(String::as_str));
        let child = fomo(&args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        signal(child.id(), "KILL");
        let _ = wait_output(child, MIN);
        let conn = rusqlite::Connection::open(&db).unwrap();
        let ok: String = conn.query_row("PRAGMA integrity_check", [], |r| r.get(0)).unwrap();
        assert_eq!(ok, "ok");
        let tables: i64 = conn.query_row("SELECT COUNT(*) FROM sqlite_master WHERE name = 'runs'", [], |r| r.get(0)).unwrap();
        if tables == 0 {
            continue; // killed before the schema was written: an empty history
        }
        let bad: i64 = conn
            .query_row("SELECT COUNT(*) FROM runs r WHERE (SELECT COUNT(*) FROM cells c WHERE c.run_id = r.id) != 3", [], |r| r.get(0))
            .unwrap();
        assert_eq!(bad, 0, "a run without all its cells after a kill at {delay_ms} ms");
    }
    // And the history still takes registrations afterwards.
    let o = run(&["history", "--db", db.to_str().unwrap(), "--register", &dirs[0]], MIN);
    assert!(o.status.success(), "{}", text(&o));
}
