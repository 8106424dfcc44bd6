//! Helpers for the end-to-end tests: run the real `fomo-eval` binary, find its worker processes,
//! read the run directory.

#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

pub const BIN: &str = env!("CARGO_BIN_EXE_fomo-eval");

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

pub fn python() -> PathBuf {
    repo().join(".venv/bin/python")
}

/// An MCAP recording read by the reference Python reader (tests/support/check_mcap.py): its
/// schemas, topics, images (with a digest of each one's pixels), events and actions.
pub fn mcap_summary(file: &Path) -> Value {
    let o = Command::new(python()).arg(repo().join("tests/support/check_mcap.py")).arg(file).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap()
}

pub fn fomo(args: &[&str]) -> Command {
    let mut cmd = Command::new(BIN);
    cmd.args(args).stdin(Stdio::null());
    cmd
}

/// Starts the binary with stdout and stderr captured, for tests that act on it while it runs.
pub fn spawn_piped(args: &[&str]) -> Child {
    fomo(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

/// Runs to completion (or fails the test after `limit`).
pub fn run(args: &[&str], limit: Duration) -> Output {
    wait_output(spawn_piped(args), limit)
}

pub fn wait_output(mut child: Child, limit: Duration) -> Output {
    // Both pipes are read while the child runs: one that writes more than a pipe holds (64 KiB)
    // would otherwise block on its write and never exit.
    let drain = |pipe: Option<Box<dyn Read + Send>>| {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut buf);
            }
            let _ = tx.send(buf);
        });
        rx
    };
    let stdout = drain(child.stdout.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let stderr = drain(child.stderr.take().map(|p| Box::new(p) as Box<dyn Read + Send>));
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return Output { status, stdout: stdout.recv().unwrap(), stderr: stderr.recv().unwrap() };
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            // Whatever it wrote until now (a process it started may still hold the pipe open).
            let err = stderr.recv_timeout(Duration::from_secs(5)).unwrap_or_default();
            panic!("fomo-eval did not finish within {limit:?}\nstderr:\n{}", String::from_utf8_lossy(&err));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

pub fn text(o: &Output) -> String {
    format!("--- stdout\n{}\n--- stderr\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

pub fn episodes(dir: &Path) -> Vec<Value> {
    let path = dir.join("episodes.jsonl");
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

pub fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// The fields of an episode record that must not depend on the schedule.
pub fn deterministic_view(rec: &Value) -> Value {
    let mut v = serde_json::Map::new();
    for k in [
        "suite",
        "task_index",
        "task_name",
        "instruction",
        "trial",
        "init_state_index",
        "seed",
        "outcome",
        "success",
        "steps",
        "max_steps",
        "frames_sha256",
        "final_state_sha256",
        "start_state_sha256",
    ] {
        v.insert(k.into(), rec[k].clone());
    }
    Value::Object(v)
}

pub fn by_key(records: &[Value]) -> std::collections::BTreeMap<String, Value> {
    records
        .iter()
        .map(|r| (format!("{}/{}/{}", r["suite"].as_str().unwrap(), r["task_index"], r["trial"]), deterministic_view(r)))
        .collect()
}

/// PIDs of live worker processes started by the orchestrator `parent`.
pub fn worker_pids(parent: u32) -> Vec<u32> {
    let needle = format!("--parent-pid\0{parent}\0");
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        let zombie = stat.rsplit(')').next().is_some_and(|s| s.trim_start().starts_with('Z'));
        if !zombie && String::from_utf8_lossy(&cmdline).contains(&needle) {
            out.push(pid);
        }
    }
    out
}

pub fn wait_until(limit: Duration, what: &str, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(start.elapsed() < limit, "timed out after {limit:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

pub fn signal(pid: u32, sig: &str) {
    let status = Command::new("kill").args([&format!("-{sig}"), &pid.to_string()]).status().unwrap();
    assert!(status.success(), "kill -{sig} {pid}");
}

/// A test policy server from tests/servers/, killed when dropped.
pub struct Server {
    child: Child,
    pub port: u16,
    pub log: PathBuf,
}

impl Server {
    pub fn start(script: &str, args: &[&str], dir: &Path) -> Server {
        Server::start_with(&python(), script, args, dir)
    }

    /// A server in another interpreter (a peer's package in a virtualenv of its own).
    pub fn start_with(python: &Path, script: &str, args: &[&str], dir: &Path) -> Server {
        use std::io::BufRead;
        let log = dir.join(format!("{script}.requests.jsonl"));
        let mut child = Command::new(python)
            .arg(repo().join("tests/servers").join(script))
            .args(["--log", log.to_str().unwrap()])
            .args(args)
            .current_dir(repo().join("tests/servers"))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(std::fs::File::create(dir.join(format!("{script}.stderr"))).unwrap()))
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(p) = line.strip_prefix("PORT ") {
                    let _ = tx.send(p.trim().parse::<u16>().unwrap());
                }
            }
        });
        let port = rx.recv_timeout(Duration::from_secs(60)).unwrap_or_else(|_| panic!("{script} did not announce its port"));
        Server { child, port, log }
    }

    /// Waits for the server process to exit by itself.
    pub fn child_wait(&mut self) -> std::io::Result<std::process::ExitStatus> {
        self.child.wait()
    }

    pub fn requests(&self) -> Vec<Value> {
        std::fs::read_to_string(&self.log).unwrap_or_default().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A loopback port nothing listens on.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// `run SUITE --zero-shot` with a demo checkpoint whose config.json declares `training_data`: refused
/// with exit 2 and a line containing `says`, before any episode.
pub fn assert_zero_shot_refused(suite: &str, training_data: &[&str], says: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let ckpt = tmp.path().join("ckpt");
    let o = run(&["policy", "init-demo", ckpt.to_str().unwrap()], Duration::from_secs(60));
    assert!(o.status.success(), "{}", text(&o));
    let cfg_path = ckpt.join("config.json");
    let mut cfg = json(&cfg_path);
    cfg["training_data"] = serde_json::json!(training_data);
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&cfg).unwrap()).unwrap();
    let out = tmp.path().join("run");
    let policy = format!("fomovla:{}", ckpt.display());
    let o =
        run(&["run", suite, "--zero-shot", "--sample", "1", "--policy", &policy, "--out", out.to_str().unwrap()], Duration::from_secs(180));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains(says), "{}", text(&o));
    assert!(!out.join("episodes.jsonl").exists(), "nothing runs");
}

/// `page` (a path, with an optional `#fragment`) opened in real headless Chromium by
/// tests/support/check_html.py: its JSON report (console errors, exceptions, requests, counts, a
/// screenshot beside the page), with `script`'s value as `script` (a JSON text it returned).
pub fn chromium_check(page: &str, script: Option<&str>) -> Value {
    let shot = format!("{}.png", page.split('#').next().unwrap());
    let mut cmd = Command::new(python());
    cmd.arg(repo().join("tests/support/check_html.py")).args([page, &shot]);
    if let Some(s) = script {
        cmd.arg(s);
    }
    let o = cmd.output().expect("run check_html.py");
    assert!(o.status.success(), "{}", text(&o));
    serde_json::from_slice(&o.stdout).expect("one JSON report")
}
