//! Sharded runs on a real Slurm: a single-node slurmctld + slurmd + munged started by
//! scripts/slurm_local.sh (Debian's slurm-wlm packages; root), with real LIBERO shards.
//!
//! - `fomo-eval slurm` with 3 shards, one array task cancelled with scancel: the merge job reports
//!   that shard missing with the command to resubmit it; resubmitting it and merging again gives
//!   results.json byte-identical to an unsharded run of the same plan, and the same episodes;
//! - a shard signalled as Slurm does before the time limit exits 130 with its journal intact, and
//!   its requeue resumes it without losing or repeating an episode;
//! - bad input: --shard 3/3, 0/0, x; merging shards of different runs; a folder without runs.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::*;

/// The daemons, stopped when dropped (also when an assertion fails).
struct Slurm {
    state: PathBuf,
    conf: PathBuf,
}

impl Slurm {
    fn start(state: &Path) -> Slurm {
        let script = repo().join("scripts/slurm_local.sh");
        let install = Command::new("bash").arg(&script).arg("install").status().unwrap();
        assert!(install.success(), "installing slurm-wlm + munge failed");
        let out = Command::new("bash").arg(&script).arg("start").arg(state).output().unwrap();
        let slurm = Slurm { state: state.to_path_buf(), conf: state.join("slurm.conf") };
        assert!(out.status.success(), "slurm did not start: {}", text(&out));
        slurm
    }

    fn cmd(&self, program: &str, args: &[&str]) -> String {
        let out = Command::new(program).args(args).env("SLURM_CONF", &self.conf).output().unwrap();
        assert!(out.status.success(), "{program} {args:?}: {}", text(&out));
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// `scontrol show job` fields (JobState, ExitCode, ...) of one job or array task.
    fn job(&self, id: &str) -> std::collections::BTreeMap<String, String> {
        let out = Command::new("scontrol").args(["show", "job", id]).env("SLURM_CONF", &self.conf).output().unwrap();
        String::from_utf8_lossy(&out.stdout)
            .split_whitespace()
            .filter_map(|w| w.split_once('=').map(|(k, v)| (k.to_string(), v.to_string())))
            .collect()
    }

    fn wait_state(&self, id: &str, states: &[&str], limit: Duration) -> String {
        let start = Instant::now();
        loop {
            let s = self.job(id).get("JobState").cloned().unwrap_or_default();
            if states.contains(&s.as_str()) {
                return s;
            }
            assert!(start.elapsed() < limit, "job {id} is {s:?} after {limit:?}, expected one of {states:?}");
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// Waits until the queue is empty (every job ended).
    fn drain(&self, limit: Duration) {
        let start = Instant::now();
        while !self.cmd("squeue", &["-h"]).trim().is_empty() {
            assert!(start.elapsed() < limit, "jobs still queued after {limit:?}:\n{}", self.cmd("squeue", &[]));
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new("bash").arg(repo().join("scripts/slurm_local.sh")).arg("stop").arg(&self.state).status();
    }
}

/// A short real LIBERO plan: 3 tasks x 1 trial, 6 steps.
const PLAN: &[&str] = &["libero-goal", "--tasks", "0,1,2", "--trials", "1", "--max-steps", "6", "--policy", "random:3"];

fn fomo_slurm(slurm: &Slurm, args: &[&str]) -> std::process::Output {
    let out = fomo(args).env("SLURM_CONF", &slurm.conf).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    out
}

fn array_job(out: &Path) -> String {
    json(&out.join("slurm/submission.json"))["array_job"].as_str().unwrap().to_string()
}

#[test]
fn shards_on_a_real_slurm_merge_to_the_unsharded_result_and_survive_the_time_limit_signal() {
    let tmp = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    let lap = |what: &str| eprintln!("[slurm test] {what}: {:.0} s", t0.elapsed().as_secs_f64());
    let slurm = Slurm::start(&tmp.path().join("slurm-state"));
    lap("slurm up");

    // The unsharded reference, run directly.
    let full = tmp.path().join("full");
    let o = run(&[&["run"], PLAN, &["--workers", "2", "--out", full.to_str().unwrap()]].concat(), Duration::from_secs(300));
    assert!(o.status.success(), "{}", text(&o));

    lap("unsharded run");
    // 3 shards, at most 2 at once, the third cancelled while it waits.
    let out = tmp.path().join("sharded");
    let o = out.to_str().unwrap();
    let submitted =
        fomo_slurm(&slurm, &[&["slurm"], PLAN, &["--shards", "3", "--cpus-per-task", "1", "--max-parallel", "2", "--out", o]].concat());
    assert!(String::from_utf8_lossy(&submitted.stdout).contains("fomo-eval status"), "{}", text(&submitted));
    let job = array_job(&out);
    slurm.cmd("scancel", &[&format!("{job}_2")]);
    slurm.drain(Duration::from_secs(300));
    lap("shards and merge job ended");
    let merge_log = std::fs::read_dir(out.join("slurm/logs"))
        .unwrap()
        .flatten()
        .find(|e| e.file_name().to_string_lossy().starts_with("merge-job-"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap())
        .expect("the merge job ran after the array");
    assert!(merge_log.contains("missing shards (no run directory): 2"), "{merge_log}");
    let resubmit = format!("sbatch --array=2 {}", out.join("slurm/array.sbatch").display());
    assert!(merge_log.contains(&resubmit), "{merge_log}");
    assert!(!out.join("merged").exists(), "an incomplete merge was written without --allow-missing");
    let merge_job = json(&out.join("slurm/submission.json"))["merge_job"].as_str().unwrap().to_string();
    assert_eq!(slurm.job(&merge_job)["ExitCode"], "1:0");
    let status = fomo(&["status", o]).env("SLURM_CONF", &slurm.conf).output().unwrap();
    assert_eq!(status.status.code(), Some(1), "{}", text(&status));
    assert!(String::from_utf8_lossy(&status.stdout).contains("2/3      not started"), "{}", text(&status));

    // What there is, merged on purpose: marked incomplete in run.json and in the tables.
    let partial = out.join("partial");
    let m = run(
        &["merge", out.join("shards").to_str().unwrap(), "--expect-shards", "3", "--allow-missing", "--out", partial.to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert!(m.status.success(), "{}", text(&m));
    assert!(String::from_utf8_lossy(&m.stdout).contains("incomplete: 2 of 3 planned episodes finished"), "{}", text(&m));
    let pm = json(&partial.join("run.json"));
    assert_eq!((pm["status"].as_str(), pm["merged"]["complete"].as_bool()), (Some("incomplete"), Some(false)));
    assert_eq!(pm["merged"]["missing_episodes"], serde_json::json!(["libero_goal/2/0"]));
    let r = run(
        &["report", partial.to_str().unwrap(), "--format", "md", "--out", tmp.path().join("partial-report").to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert!(r.status.success(), "{}", text(&r));
    let md = std::fs::read_to_string(tmp.path().join("partial-report/report.md")).unwrap();
    assert!(md.contains("2/3 | incomplete"), "{md}");
    assert!(md.contains("(incomplete: 2/3 episodes)"), "{md}");

    // Resubmitting just that shard, as the merge job said, then merging by hand.
    slurm.cmd("sbatch", &["--parsable", "--array=2", out.join("slurm/array.sbatch").to_str().unwrap()]);
    slurm.drain(Duration::from_secs(300));
    lap("resubmitted shard ended");
    let merged = out.join("merged");
    let m = run(
        &["merge", out.join("shards").to_str().unwrap(), "--expect-shards", "3", "--out", merged.to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert!(m.status.success(), "{}", text(&m));
    assert_eq!(
        std::fs::read(merged.join("results.json")).unwrap(),
        std::fs::read(full.join("results.json")).unwrap(),
        "merged results.json differs from the unsharded run's"
    );
    assert_eq!(by_key(&episodes(&merged)), by_key(&episodes(&full)));
    let manifest = json(&merged.join("run.json"));
    assert_eq!(manifest["status"], "completed");
    assert!(manifest["config"].get("shard").is_none());
    assert_eq!(manifest["merged"]["shard_count"], 3);
    let st = fomo(&["status", o]).output().unwrap();
    assert_eq!(st.status.code(), Some(0), "{}", text(&st));
    // A shard run twice into two directories (a rerun after a crash) is still counted once.
    let again = out.join("shards/0-again");
    std::fs::create_dir(&again).unwrap();
    for f in ["run.json", "episodes.jsonl", "plan.tsv"] {
        std::fs::copy(out.join("shards/0").join(f), again.join(f)).unwrap();
    }
    let twice = out.join("merged-twice");
    let m = run(&["merge", out.join("shards").to_str().unwrap(), "--out", twice.to_str().unwrap()], Duration::from_secs(60));
    assert!(m.status.success(), "{}", text(&m));
    assert_eq!(std::fs::read(twice.join("results.json")).unwrap(), std::fs::read(full.join("results.json")).unwrap());
    assert_eq!(episodes(&twice).len(), 3);
    // A merge into that --out while another holds it (util-linux's flock takes the same flock(2)
    // lock): refused at once, naming the holder, the earlier merge untouched.
    let mut holder =
        std::process::Command::new("flock").args([out.join(".merged-twice.merging").to_str().unwrap(), "sleep", "60"]).spawn().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let busy = run(&["merge", out.join("shards").to_str().unwrap(), "--out", twice.to_str().unwrap()], Duration::from_secs(60));
    let _ = holder.kill().and_then(|_| holder.wait());
    assert_eq!(busy.status.code(), Some(2), "{}", text(&busy));
    assert!(text(&busy).contains("is being merged into by another fomo-eval"), "{}", text(&busy));
    assert_eq!(episodes(&twice).len(), 3, "the earlier merge is untouched");
    // report and compare take the merged run as any run.
    let cmp = run(&["compare", full.to_str().unwrap(), merged.to_str().unwrap()], Duration::from_secs(60));
    assert!(cmp.status.success(), "{}", text(&cmp));

    lap("merged and compared");
    // The time-limit signal: one shard of 4 episodes, TERM to its batch script after its first
    // episode (what --signal=B:TERM@120 does), then a requeue.
    let sig = tmp.path().join("signalled");
    let s = sig.to_str().unwrap();
    let plan = ["libero-goal", "--tasks", "0,1", "--trials", "2", "--max-steps", "10", "--policy", "random:3"];
    fomo_slurm(&slurm, &[&["slurm"], &plan[..], &["--shards", "1", "--cpus-per-task", "2", "--out", s]].concat());
    let task = format!("{}_0", array_job(&sig));
    let shard = sig.join("shards/0");
    wait_until(Duration::from_secs(240), "the shard's first episode", || !episodes(&shard).is_empty());
    lap("first episode of the signalled shard");
    slurm.cmd("scancel", &["--batch", "--signal=TERM", &task]);
    slurm.wait_state(&task, &["FAILED", "COMPLETED"], Duration::from_secs(120));
    let job = slurm.job(&task);
    assert_eq!(job["ExitCode"], "130:0", "{job:?}");
    lap("signalled shard ended");
    let before = episodes(&shard);
    assert!(!before.is_empty() && before.len() < 4, "{} episodes before the requeue", before.len());
    assert_eq!(json(&shard.join("run.json"))["status"], "interrupted");
    // Requeue once Slurm is done with the job (a job still completing is not requeued).
    slurm.drain(Duration::from_secs(120));
    slurm.cmd("scontrol", &["requeue", &task]);
    // A requeued job waits 120 s before it is eligible again (Slurm's rule); not for a test.
    slurm.cmd("scontrol", &["update", &format!("jobid={task}"), "StartTime=now"]);
    slurm.wait_state(&task, &["PENDING", "RUNNING", "COMPLETED"], Duration::from_secs(30));
    slurm.drain(Duration::from_secs(300));
    lap("requeued shard ended");
    assert_eq!(slurm.job(&task)["JobState"], "COMPLETED");
    let after = episodes(&shard);
    let ids: std::collections::BTreeSet<String> = by_key(&after).into_keys().collect();
    assert_eq!((after.len(), ids.len()), (4, 4), "lost or repeated episodes");
    // The episodes finished before the signal are kept as they were.
    for (a, b) in before.iter().zip(&after) {
        assert_eq!(a, b);
    }
    let sessions: Vec<String> =
        json(&shard.join("run.json"))["sessions"].as_array().unwrap().iter().map(|x| x["status"].as_str().unwrap().into()).collect();
    assert_eq!(sessions, ["interrupted", "completed"]);
}

#[test]
fn bad_shard_and_merge_input_get_one_clear_line_and_exit_2() {
    for (bad, why) in [("3/3", "out of range"), ("0/0", "at least 1"), ("x", "expected I/N")] {
        let o = fomo(&["run", "libero-goal", "--shard", bad]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{bad}: {}", text(&o));
        assert!(err.contains(why) && err.trim().lines().count() == 1, "{bad}: {err}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("nothing");
    std::fs::create_dir(&empty).unwrap();
    let o = fomo(&["merge", empty.to_str().unwrap(), "--out", tmp.path().join("m").to_str().unwrap()]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("holds no fomo-eval run"), "{}", text(&o));

    // Two shards of different runs (their plans hold no episode: 1 task, 3 shards; no simulation).
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for (dir, shard, seed) in [(&a, "1/3", "7"), (&b, "2/3", "9")] {
        let o = run(
            &["run", "libero-goal", "--tasks", "0", "--trials", "1", "--seed", seed, "--shard", shard, "--out", dir.to_str().unwrap()],
            Duration::from_secs(120),
        );
        assert!(o.status.success(), "{}", text(&o));
        assert_eq!(json(&dir.join("run.json"))["plan"]["episodes"], 0);
    }
    let o = fomo(&["merge", a.to_str().unwrap(), b.to_str().unwrap(), "--out", tmp.path().join("m").to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(err.contains("not shards of one run") && err.contains("configuration `seed`"), "{err}");
    assert!(!tmp.path().join("m").exists());
    // --expect-shards: 0 is no shard count (it used to print the range 0..18446744073709551615), and
    // a count other than the shards' own is refused before a merged run is written.
    let o = fomo(&["merge", empty.to_str().unwrap(), "--expect-shards", "0", "--out", tmp.path().join("m").to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(!String::from_utf8_lossy(&o.stderr).contains("18446744073709551615"), "{}", text(&o));
    let m5 = tmp.path().join("m5");
    let o =
        fomo(&["merge", a.to_str().unwrap(), "--expect-shards", "5", "--allow-missing", "--out", m5.to_str().unwrap()]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--expect-shards 5, but the shards were made for 3"), "{}", text(&o));
    assert!(!m5.exists(), "a refused merge wrote {}", m5.display());
    // --dry-run prints both scripts and the sbatch commands, and writes and submits nothing.
    let dry = tmp.path().join("dry");
    let o = fomo(&[
        "slurm",
        "libero-goal",
        "--tasks",
        "0",
        "--shards",
        "4",
        "--time",
        "01:00:00",
        "--sbatch-arg=--exclusive",
        "--out",
        dry.to_str().unwrap(),
        "--dry-run",
    ])
    .output()
    .unwrap();
    let printed = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{}", text(&o));
    for want in
        ["#SBATCH --signal=B:TERM@120", "#SBATCH --time=01:00:00", "#SBATCH --exclusive", "--shard \"$shard/4\"", "merge ", "--array=0-3 "]
    {
        assert!(printed.contains(want), "{want} not in:\n{printed}");
    }
    assert!(!dry.exists(), "--dry-run wrote {}", dry.display());
    // Without sbatch on PATH: refused with exit 2, nothing left behind, so the same command can be
    // run again (and is refused for the same reason, not as "already holds a submission").
    let nosb = tmp.path().join("no-sbatch");
    for _ in 0..2 {
        let o = fomo(&["slurm", "libero-goal", "--tasks", "0", "--shards", "2", "--out", nosb.to_str().unwrap()])
            .env("PATH", "/nonexistent")
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(String::from_utf8_lossy(&o.stderr).contains("sbatch is not on PATH"), "{}", text(&o));
        assert!(!nosb.join("slurm").exists() && !nosb.join("shards").exists(), "{}", text(&o));
    }
    // A newline in a value that becomes an #SBATCH line would be a shell line of the script.
    let o = fomo(&["slurm", "libero-goal", "--shards", "2", "--sbatch-arg", "x\necho INJECTED", "--out", nosb.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("control character"), "{}", text(&o));
    // A bad run option is refused before anything is submitted.
    let o = fomo(&["slurm", "no-such-suite", "--shards", "2", "--out", dry.to_str().unwrap()]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(!dry.exists());
    // `slurm` sets --resume and --shard itself.
    let o = fomo(&["slurm", "libero-goal", "--shards", "2", "--resume", a.to_str().unwrap()]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}
