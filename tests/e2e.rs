//! End-to-end tests: the real `fomo-eval` binary, real Python workers over real ZeroMQ sockets,
//! the real LIBERO simulator rendering offscreen. Budgets are small so the suite fits in CI.

mod common;

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

fn out_dir(tmp: &tempfile::TempDir, name: &str) -> String {
    tmp.path().join(name).to_string_lossy().into_owned()
}

#[test]
fn two_tasks_two_workers_write_a_complete_run_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let o = run(
        &[
            "run",
            "libero-goal",
            "--tasks",
            "0,1",
            "--trials",
            "1",
            "--max-steps",
            "8",
            "--workers",
            "2",
            "--policy",
            "random:1",
            "--message-format",
            "json",
            "--render-devices",
            "0",
            "--out",
            &out,
        ],
        5 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let dir = std::path::Path::new(&out);

    let eps = episodes(dir);
    assert_eq!(eps.len(), 2, "{}", text(&o));
    for e in &eps {
        assert_eq!(e["suite"], "libero_goal");
        assert_eq!(e["outcome"], "failure", "{e}");
        assert_eq!(e["steps"], 8, "the budget counts policy steps only: {e}");
        assert_eq!(e["init_state_index"], 0);
        assert_eq!(e["seed"], 7);
        assert_eq!(e["frames_sha256"].as_str().unwrap().len(), 64);
        let wall = e["wall_s"].as_f64().unwrap();
        assert!(wall > 0.0);
        // What the episode cost: the worker's CPU from its reset (physics and 16 renders at
        // least), and the time waiting for the policy, which is part of the wall time.
        let (cpu, policy) = (e["worker_cpu_s"].as_f64().unwrap(), e["policy_s"].as_f64().unwrap());
        assert!(cpu > 0.0 && policy > 0.0 && policy < wall, "{e}");
    }
    let cost = json(&dir.join("cost.json"));
    assert_eq!(cost["overall"]["episodes"], 2, "{cost}");
    assert!(cost["suites"]["libero_goal"]["worker_cpu_s_per_episode"].as_f64().unwrap() > 0.0, "{cost}");
    let names: Vec<&str> = eps.iter().map(|e| e["task_name"].as_str().unwrap()).collect();
    assert!(names.contains(&"open_the_middle_drawer_of_the_cabinet") && names.contains(&"put_the_bowl_on_the_stove"), "{names:?}");

    let manifest = json(&dir.join("run.json"));
    assert_eq!(manifest["status"], "completed");
    assert_eq!(manifest["config"]["max_steps"], 8);
    assert!(manifest["deviations"].to_string().contains("max_steps overridden to 8"), "{}", manifest["deviations"]);
    // The reference LIBERO client's MuJoCo (bridge_py/requirements.lock), installed exactly as locked.
    assert_eq!(manifest["simulator"]["mujoco"], "3.2.3", "{}", manifest["simulator"]);
    assert_eq!(manifest["simulator"]["lock_drift"], "none", "{}", manifest["simulator"]);
    assert_eq!(manifest["config"]["reset_schedule"], "reference");
    assert_eq!(manifest["simulator"]["robosuite"], "1.4.1");
    assert_eq!(manifest["render_backend"], "egl");
    // --render-devices 0: both workers on EGL device 0, recorded with the session; one renderer.
    assert_eq!(manifest["sessions"][0]["render_devices"], serde_json::json!([0]));
    assert!(manifest["simulator"].get("gl_other").is_none(), "{}", manifest["simulator"]);
    // The OpenGL implementation that rendered the frames (this machine has no GPU: Mesa's llvmpipe).
    let gl = &manifest["simulator"]["gl"];
    assert!(gl["renderer"].as_str().is_some_and(|r| r.starts_with("llvmpipe")), "{gl}");
    assert!(
        gl["vendor"].as_str().is_some_and(|v| v.contains("Mesa")) && gl["version"].as_str().is_some_and(|v| v.contains("Mesa")),
        "{gl}"
    );
    assert_eq!(manifest["policy"]["cameras"], serde_json::json!(["agentview", "robot0_eye_in_hand"]));

    let results = json(&dir.join("results.json"));
    assert_eq!(results["overall"]["n"], 2);
    assert_eq!(results["overall"]["successes"], 0);
    assert_eq!(results["suites"][0]["tasks"].as_array().unwrap().len(), 2);
    let hi = results["overall"]["ci95"][1].as_f64().unwrap();
    assert!((hi - 0.6576).abs() < 1e-3, "Wilson upper bound for 0/2: {hi}");
    assert!(dir.join("workers/w0.log").exists() && dir.join("workers/w1.log").exists());
    // --message-format json: stdout is one event per line, the journal's records among them; the
    // table for people goes to stderr.
    let events: Vec<serde_json::Value> =
        String::from_utf8_lossy(&o.stdout).lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect();
    assert_eq!(events[0]["event"], "run_started", "{events:?}");
    assert_eq!(events[0]["planned"], 2);
    let last = events.last().unwrap();
    assert_eq!((&last["event"], &last["status"], &last["finished"]), (&"run_finished".into(), &"completed".into(), &2.into()), "{last}");
    let mut streamed: Vec<&serde_json::Value> = events.iter().filter(|e| e["event"] == "episode_finished").map(|e| &e["record"]).collect();
    let mut journaled: Vec<&serde_json::Value> = eps.iter().collect();
    streamed.sort_by_key(|r| r["task_index"].as_u64());
    journaled.sort_by_key(|r| r["task_index"].as_u64());
    assert_eq!(streamed, journaled);
    assert!(String::from_utf8_lossy(&o.stderr).contains("overall"), "{}", text(&o));
}

#[test]
fn outcomes_and_frames_do_not_depend_on_worker_count_or_order() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (out_dir(&tmp, "one-worker"), out_dir(&tmp, "two-workers-shuffled"));
    let common = ["run", "libero-goal", "--tasks", "0,1", "--trials", "2", "--max-steps", "16", "--policy", "random:3"];
    let oa = run(&[&common[..], &["--workers", "1", "--out", &a]].concat(), 8 * MIN);
    assert!(oa.status.success(), "{}", text(&oa));
    let ob = run(&[&common[..], &["--workers", "2", "--shuffle", "5", "--out", &b]].concat(), 8 * MIN);
    assert!(ob.status.success(), "{}", text(&ob));

    let (ea, eb) = (episodes(a.as_ref()), episodes(b.as_ref()));
    let order = |e: &[serde_json::Value]| e.iter().map(|r| format!("{}/{}", r["task_index"], r["trial"])).collect::<Vec<_>>();
    assert_ne!(order(&ea), order(&eb), "the second run must really run in another order");
    let (ka, kb) = (by_key(&ea), by_key(&eb));
    assert_eq!(ka.len(), 4);
    assert_eq!(ka, kb, "episode records differ between schedules");
    // The hashes are not trivially equal: other init states and other tasks render other frames.
    let hashes: std::collections::BTreeSet<&str> = ka.values().map(|v| v["frames_sha256"].as_str().unwrap()).collect();
    assert_eq!(hashes.len(), 4, "{ka:#?}");
    let starts: std::collections::BTreeSet<&str> = ka.values().map(|v| v["start_state_sha256"].as_str().unwrap()).collect();
    assert_eq!(starts.len(), 4, "every episode records its own starting scene: {ka:#?}");
    assert_eq!(json(format!("{a}/results.json").as_ref()), json(format!("{b}/results.json").as_ref()));
    // The same scenes under another schedule: compare pairs every episode (McNemar's test).
    let o = run(&["compare", &a, &b], MIN);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("4 of 4 cells paired"), "{out}");
}

#[test]
fn resume_after_sigkill_gives_the_same_results_and_no_orphans() {
    let tmp = tempfile::tempdir().unwrap();
    let (reference, killed) = (out_dir(&tmp, "reference"), out_dir(&tmp, "killed"));
    let common = ["run", "libero-goal", "--tasks", "2,3", "--trials", "2", "--max-steps", "8", "--policy", "random:9", "--workers", "1"];

    let child = fomo(&[&common[..], &["--out", &killed]].concat()).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let orchestrator = child.id();
    let mut child = child;
    wait_until(5 * MIN, "the first journaled episode", || !episodes(killed.as_ref()).is_empty());
    let workers = worker_pids(orchestrator);
    assert!(!workers.is_empty(), "no worker process found for orchestrator {orchestrator}");
    signal(orchestrator, "KILL");
    let _ = child.wait();
    wait_until(Duration::from_secs(20), "workers to exit after their orchestrator died", || worker_pids(orchestrator).is_empty());
    let finished_before = episodes(killed.as_ref()).len();
    assert!(finished_before < 4, "the kill came too late to test anything");

    let o = run(&["run", "--resume", &killed], 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains(&format!("resuming: {finished_before} of 4")), "{}", text(&o));
    let resumed = episodes(killed.as_ref());
    assert_eq!(resumed.len(), 4, "every episode exactly once: {resumed:#?}");
    let manifest = json(format!("{killed}/run.json").as_ref());
    assert_eq!(manifest["status"], "completed");
    assert_eq!(manifest["sessions"].as_array().unwrap().len(), 2);

    let o = run(&[&common[..], &["--out", &reference]].concat(), 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(json(format!("{killed}/results.json").as_ref()), json(format!("{reference}/results.json").as_ref()));
    assert_eq!(by_key(&resumed), by_key(&episodes(reference.as_ref())));

    // A finished run resumed again runs nothing and changes nothing; a changed protocol argument
    // is refused with both values.
    let o = run(&["run", "--resume", &killed], 2 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(episodes(killed.as_ref()).len(), 4);
    let o = run(&["run", "--resume", &killed, "--trials", "3", "--policy", "random:9"], MIN);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("--trials: stored 2, given 3") && !stderr.contains("--policy"), "{}", text(&o));
}

#[test]
fn a_killed_worker_is_replaced_and_its_episode_retried() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let child =
        spawn_piped(&["run", "libero-goal", "--tasks", "4", "--trials", "2", "--max-steps", "8", "--policy", "zero", "--out", &out]);
    let orchestrator = child.id();
    let mut first = Vec::new();
    wait_until(2 * MIN, "a worker process", || {
        first = worker_pids(orchestrator);
        !first.is_empty()
    });
    // Let it get into the episode (import, env construction, reset), then kill it.
    std::thread::sleep(Duration::from_secs(4));
    signal(first[0], "KILL");
    let o = wait_output(child, 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let eps = episodes(out.as_ref());
    assert_eq!(eps.len(), 2, "{}", text(&o));
    let retried: Vec<_> = eps.iter().filter(|e| e["attempts"] == 2).collect();
    assert_eq!(retried.len(), 1, "exactly the interrupted episode is retried: {eps:#?}");
    assert!(eps.iter().all(|e| e["outcome"] == "failure"), "a crash is never recorded as the episode's outcome: {eps:#?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("killed by signal 9"), "{}", text(&o));
}

/// A worker killed while it starts (a flaky machine: the OOM killer, a node's watchdog) is a flaky
/// start, tried again after a back-off, and the run goes on with the others. What the executor
/// does after that (more tries, retiring, the run failing when every worker retired) is
/// unit-tested against fake workers (harness/fomo-eval/src/run/tests.rs).
#[test]
fn a_worker_killed_while_it_starts_is_tried_again_and_the_run_goes_on_with_the_others() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let args = ["run", "libero-goal", "--tasks", "0,1", "--trials", "1", "--max-steps", "8", "--policy", "zero", "--workers", "2"];
    let mut child = spawn_piped(&[&args[..], &["--out", &out]].concat());
    let orchestrator = child.id();
    // Every start of worker w1 is killed as soon as its process appears; w0 is left alone.
    let is_w1 =
        |pid: &u32| std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| String::from_utf8_lossy(&c).contains("--worker-id\0w1\0"));
    let mut killed = 0;
    let start = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() && start.elapsed() < 5 * MIN {
        for pid in worker_pids(orchestrator).iter().filter(|p| is_w1(p)) {
            // Not `signal`: the process may be gone by now, which is fine.
            let _ = std::process::Command::new("kill").args(["-KILL", &pid.to_string()]).status();
            killed += 1;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = wait_output(child, MIN);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "the run must go on without w1: {}", text(&o));
    assert!(killed >= 1, "w1 was never started");
    assert!(err.contains("worker w1 failed to start (try 1; trying again in 2 s)"), "a killed start is a flaky one: {err}");
    let eps = episodes(out.as_ref());
    assert_eq!(eps.len(), 2, "{}", text(&o));
    assert!(eps.iter().all(|e| e["worker"] == "w0" && e["outcome"] != "error"), "{eps:#?}");
}

/// The endpoint of one of `orchestrator`'s workers, from its command line, as any local user could read it.
fn worker_endpoint(orchestrator: u32, scheme: &str) -> String {
    let mut endpoint = String::new();
    wait_until(2 * MIN, "a worker's endpoint", || {
        for pid in worker_pids(orchestrator) {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let args: Vec<String> = cmdline.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
            if let Some(i) = args.iter().position(|a| a == "--endpoint") {
                endpoint = args[i + 1].clone();
            }
        }
        endpoint.starts_with(scheme)
    });
    endpoint
}

/// Runs `python -c script endpoint stop-file` beside a run; returns what it printed once the run ended.
fn rogue_beside(child: std::process::Child, script: &str, endpoint: &str, tmp: &tempfile::TempDir) -> (std::process::Output, String) {
    let stop = tmp.path().join(format!("stop-{}", script.len()));
    let rogue = std::process::Command::new(python())
        .args(["-c", script, endpoint, stop.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = wait_output(child, 5 * MIN);
    std::fs::write(&stop, "").unwrap();
    let r = rogue.wait_with_output().unwrap();
    (o, format!("{}{}", String::from_utf8_lossy(&r.stdout), String::from_utf8_lossy(&r.stderr)))
}

#[test]
fn another_process_on_a_tcp_worker_endpoint_gets_no_request_and_the_run_is_unaffected() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let child =
        spawn_piped(&["run", "libero-goal", "--tasks", "0", "--trials", "2", "--max-steps", "8", "--tcp", "127.0.0.1", "--out", &out]);
    let endpoint = worker_endpoint(child.id(), "tcp://");
    // The worker's secret is not where any process of the user can read it.
    for pid in worker_pids(child.id()) {
        let environ = String::from_utf8_lossy(&std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default()).into_owned();
        assert!(!environ.to_lowercase().contains("secret"), "a secret in /proc/{pid}/environ");
    }
    // A rogue peer that announces a 2^62-byte frame: its connection is dropped, nothing else happens.
    send_huge_frames(&endpoint);
    // A rogue peer: connects, claims to be the worker (without its secret), and counts what it is sent.
    let (o, said) = rogue_beside(child, ROGUE, &endpoint, &tmp);
    assert!(said.contains("connected"), "the rogue peer did not run: {said}");
    assert!(said.trim_end().ends_with("received 0"), "requests reached another process: {said}");
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(episodes(out.as_ref()).len(), 2, "{}", text(&o));
}

#[test]
fn a_peer_announcing_a_huge_frame_on_an_ipc_worker_endpoint_is_disconnected_and_the_run_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let child = spawn_piped(&["run", "libero-goal", "--tasks", "0", "--trials", "1", "--max-steps", "8", "--out", &out]);
    let endpoint = worker_endpoint(child.id(), "ipc://");
    send_huge_frames(&endpoint);
    // With the frame length trusted, the orchestrator aborted here (SIGABRT, a failed allocation).
    let o = wait_output(child, 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(episodes(out.as_ref()).len(), 1, "{}", text(&o));
}

/// Runs [`HUGE_FRAME`] against `endpoint` and checks it sent both frames.
fn send_huge_frames(endpoint: &str) {
    let huge = std::process::Command::new(python()).args(["-c", HUGE_FRAME, endpoint]).output().unwrap();
    let said = String::from_utf8_lossy(&huge.stdout).into_owned();
    assert!(said.contains("sent 2"), "the huge-frame peer did not run: {said} {}", String::from_utf8_lossy(&huge.stderr));
}

/// Two raw connections that each complete a valid ZMTP 3.0 greeting (NULL mechanism) and then
/// announce a frame of 2^62 bytes: one as a command (before the handshake's READY), one as a message
/// after a valid READY. Each then waits for the orchestrator to close it.
const HUGE_FRAME: &str = r#"
import socket, struct, sys
endpoint = sys.argv[1]
def connect():
    if endpoint.startswith("tcp://"):
        host, port = endpoint[6:].rsplit(":", 1)
        return socket.create_connection((host, int(port)), timeout=30)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(30)
    s.connect(endpoint[6:])
    return s
greeting = b"\xff" + b"\x00" * 8 + b"\x7f" + b"\x03\x00" + b"NULL".ljust(20, b"\x00") + b"\x00" + b"\x00" * 31
prop = lambda k, v: bytes([len(k)]) + k + struct.pack(">I", len(v)) + v
ready = b"\x05READY" + prop(b"Socket-Type", b"DEALER")
huge = struct.pack(">Q", 1 << 62)
sent = 0
for after_ready in (False, True):
    s = connect()
    s.sendall(greeting)
    got = b""
    while len(got) < 64:
        chunk = s.recv(64 - len(got))
        if not chunk:
            break
        got += chunk
    if after_ready:
        s.sendall(bytes([0x04, len(ready)]) + ready)
        s.sendall(b"\x02" + huge)
    else:
        s.sendall(b"\x06" + huge)
    sent += 1
    try:
        while s.recv(4096):
            pass
    except OSError:
        pass
    s.close()
print(f"sent {sent}", flush=True)
"#;

/// A peer that is not the worker: it sends a `ready` with a guessed secret and counts the messages
/// it receives until the stop file appears.
const ROGUE: &str = r#"
import json, os, sys, time, zmq
s = zmq.Context().socket(zmq.DEALER)
s.connect(sys.argv[1])
print("connected", flush=True)
s.send_multipart([json.dumps({"type": "ready", "protocol": 7, "pid": 1, "secret": "00" * 16, "blobs": []}).encode()])
got = 0
while not os.path.exists(sys.argv[2]):
    if s.poll(100):
        s.recv_multipart()
        got += 1
        s.send_multipart([json.dumps({"type": "error", "id": 0, "error_type": "X", "message": "rogue", "blobs": []}).encode()])
print(f"received {got}", flush=True)
"#;

#[test]
fn a_hung_worker_times_out_and_is_replaced() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let child = spawn_piped(&[
        "run",
        "libero-goal",
        "--tasks",
        "5",
        "--trials",
        "2",
        "--max-steps",
        "8",
        "--policy",
        "zero",
        "--reset-timeout",
        "40",
        "--out",
        &out,
    ]);
    let orchestrator = child.id();
    wait_until(5 * MIN, "the first journaled episode", || !episodes(out.as_ref()).is_empty());
    let pids = worker_pids(orchestrator);
    assert_eq!(pids.len(), 1);
    signal(pids[0], "STOP"); // a worker that no longer answers, but whose process is alive
    let o = wait_output(child, 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let eps = episodes(out.as_ref());
    assert_eq!(eps.len(), 2);
    assert_eq!(eps[1]["attempts"], 2, "{eps:#?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("did not answer"), "{}", text(&o));
    assert!(worker_pids(orchestrator).is_empty());
}

#[test]
fn ctrl_c_flushes_stops_workers_and_exits_130() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let child =
        spawn_piped(&["run", "libero-goal", "--tasks", "6", "--trials", "3", "--max-steps", "8", "--policy", "zero", "--out", &out]);
    let orchestrator = child.id();
    wait_until(5 * MIN, "the first journaled episode", || !episodes(out.as_ref()).is_empty());
    // One writer per run: a resume while it runs is refused, naming the writer, and changes nothing.
    let journal_before = std::fs::read(format!("{out}/episodes.jsonl")).unwrap();
    let second = run(&["run", "--resume", &out], MIN);
    assert_eq!(second.status.code(), Some(2), "{}", text(&second));
    assert!(
        String::from_utf8_lossy(&second.stderr).contains(&format!("being written by another fomo-eval (pid {orchestrator})")),
        "{}",
        text(&second)
    );
    assert!(std::fs::read(format!("{out}/episodes.jsonl")).unwrap().starts_with(&journal_before));
    signal(orchestrator, "INT");
    let o = wait_output(child, MIN);
    assert_eq!(o.status.code(), Some(130), "{}", text(&o));
    assert!(worker_pids(orchestrator).is_empty());
    let manifest = json(format!("{out}/run.json").as_ref());
    assert_eq!(manifest["status"], "interrupted");
    let n = episodes(out.as_ref()).len();
    assert!((1..3).contains(&n));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"), "{}", text(&o));
}

/// SIGTERM (Slurm's, a CI job's cancel) while the run prepares, here while its policy server is
/// still down: exit 130 as for an interruption later on (the default action would be 143), at once.
#[test]
fn sigterm_while_the_run_prepares_exits_130_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let args = ["run", "libero-goal", "--tasks", "0", "--trials", "1", "--policy", "openpi+ws://127.0.0.1:1", "--connect-timeout", "120"];
    let child = spawn_piped(&[&args[..], &["--out", &out]].concat());
    std::thread::sleep(Duration::from_secs(3));
    let sent = std::time::Instant::now();
    signal(child.id(), "TERM");
    let o = wait_output(child, MIN);
    assert_eq!(o.status.code(), Some(130), "{}", text(&o));
    assert!(sent.elapsed() < Duration::from_secs(10), "it waited for the policy: {:?}", sent.elapsed());
    assert!(String::from_utf8_lossy(&o.stderr).contains("interrupted before the first episode ran"), "{}", text(&o));
}

#[test]
fn a_goal_that_already_holds_is_a_success_through_the_real_bddl_check() {
    let tmp = tempfile::tempdir().unwrap();
    let states = tmp.path().join("goal_state.json");
    let gen = std::process::Command::new(python())
        .arg(repo().join("tests/support/goal_state.py"))
        .arg(&states)
        .env("PYTHONPATH", repo().join("bridge_py"))
        .output()
        .unwrap();
    assert!(gen.status.success(), "{}", String::from_utf8_lossy(&gen.stderr));
    let out = out_dir(&tmp, "run");
    let o = run(
        &[
            "run",
            "libero-goal",
            "--tasks",
            "8",
            "--trials",
            "1",
            "--max-steps",
            "20",
            "--init-states",
            states.to_str().unwrap(),
            "--out",
            &out,
            "--record",
            "mcap,video",
            "--record-episodes",
            "failures",
        ],
        3 * MIN,
    );
    assert!(o.status.success(), "{}", text(&o));
    let eps = episodes(out.as_ref());
    assert_eq!(eps[0]["outcome"], "success", "{eps:#?}");
    let kept: Vec<_> = std::fs::read_dir(format!("{out}/recordings/libero_goal")).unwrap().collect();
    assert!(kept.is_empty(), "--record-episodes failures keeps nothing of a success (not even a partial file): {kept:?}");
    assert_eq!(eps[0]["steps"], 1, "the BDDL check runs after every action; the first one already succeeds: {eps:#?}");
    let manifest = json(format!("{out}/run.json").as_ref());
    assert!(manifest["deviations"].to_string().contains("init states replaced"), "{}", manifest["deviations"]);
    assert_eq!(json(format!("{out}/results.json").as_ref())["overall"]["successes"], 1);

    // Inputs are pinned by content: the same path with other content is refused on resume.
    let pinned = &manifest["inputs"]["init_states"];
    assert_eq!(pinned["bytes"], std::fs::metadata(&states).unwrap().len(), "{manifest}");
    let mut other = std::fs::read(&states).unwrap();
    other.push(b'\n');
    std::fs::write(&states, other).unwrap();
    let o = run(&["run", "--resume", &out], 2 * MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("goal_state.json changed: sha256") && stderr.contains(pinned["sha256"].as_str().unwrap()), "{stderr}");
}

#[test]
fn bad_input_is_refused_with_exit_code_2_and_a_clear_message() {
    let o = run(&["run", "libero-nope"], MIN);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown suite \"libero-nope\"; known suites: fomo-plus, libero, libero-10, libero-90, libero-goal, libero-object, libero-plus, libero-pro, libero-spatial"), "{}", text(&o));

    let o = run(&["run", "libero-goal", "--policy", "telepathy"], MIN);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown policy"), "{}", text(&o));

    let tmp = tempfile::tempdir().unwrap();
    let o = run(&["run", "libero-goal", "--tasks", "12", "--out", &out_dir(&tmp, "x")], MIN);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("task 12 does not exist in libero_goal: it has tasks 0..9"), "{}", text(&o));

    std::fs::write(tmp.path().join("stray.txt"), "x").unwrap();
    let o = run(&["run", "libero-goal", "--out", tmp.path().to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("already exists and is not empty"), "{}", text(&o));

    let o = run(&["run", "libero-goal", "--workers", "0"], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));

    // Each refused in one line, before anything is written.
    for (args, needle) in [
        (&["--tasks", "-1"][..], "invalid value '-1' for '--tasks"),
        (&["--tasks", "0,0"][..], "--tasks lists task 0 twice"),
        (&["--seed", "4294967296"][..], "4294967296 is not in 0..=4294967295"),
    ] {
        let o = run(&[&["run", "libero-goal"][..], args, &["--out", &out_dir(&tmp, "never")]].concat(), MIN);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(stderr.contains(needle) && stderr.trim().lines().count() == 1, "{args:?}: {stderr}");
    }
    assert!(!tmp.path().join("never").exists());
    let o = run(&["run", "libero-goal", "--tasks", "0", "--out", tmp.path().join("stray.txt").to_str().unwrap()], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("stray.txt is a file, not a directory"), "{}", text(&o));

    let o = run(&["run", "--resume", tmp.path().to_str().unwrap(), "--trials", "3"], MIN);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("run.json"), "{}", text(&o));

    // --strict: a run that deviates from the official protocol is refused, each deviation named,
    // before its directory exists.
    let strict = out_dir(&tmp, "strict");
    let o = run(
        &["run", "libero-goal", "--tasks", "0", "--trials", "1", "--max-steps", "1", "--policy", "zero", "--strict", "--out", &strict],
        2 * MIN,
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("--strict: this run deviates")
            && stderr.contains("max_steps overridden to 1")
            && stderr.contains("1 trials per task"),
        "{stderr}"
    );
    assert!(!Path::new(&strict).exists(), "nothing is written for a refused run");

    let o = run(&["--python", "/nonexistent/python", "run", "libero-goal", "--out", &out_dir(&tmp, "y")], MIN);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("make setup"), "{}", text(&o));

    // A finished run whose run.json config, or whose journal's seed, was edited before a resume:
    // refused, never one journal of two configurations.
    let done = out_dir(&tmp, "done");
    let o = run(&["run", "libero-goal", "--tasks", "0", "--trials", "1", "--max-steps", "1", "--policy", "zero", "--out", &done], 2 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let manifest = std::fs::read_to_string(Path::new(&done).join("run.json")).unwrap();
    std::fs::write(Path::new(&done).join("run.json"), manifest.replace("\"seed\": 7,", "\"seed\": 8,")).unwrap();
    let o = run(&["run", "--resume", &done], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("was edited since fomo-eval wrote it"), "{}", text(&o));
    std::fs::write(Path::new(&done).join("run.json"), &manifest).unwrap();
    let journal = std::fs::read_to_string(Path::new(&done).join("episodes.jsonl")).unwrap();
    std::fs::write(Path::new(&done).join("episodes.jsonl"), journal.replace("\"seed\":7,", "\"seed\":9,")).unwrap();
    let o = run(&["run", "--resume", &done], MIN);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("ran with seed 9, this run's plan has seed 7"), "{}", text(&o));
}

#[test]
fn doctor_reports_a_working_setup() {
    let o = run(&["doctor"], MIN);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for check in ["worker python", "simulator import", "LIBERO assets", "rendering", "libtorch", "gpu"] {
        assert!(stdout.lines().any(|l| l.starts_with("ok") && l.contains(check)), "{check}: {stdout}");
    }
    // `--render-backend cpu` renders through Mesa's llvmpipe only (what this GPU-less machine has).
    let o = run(&["doctor", "--render-backend", "cpu"], MIN);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.lines().any(|l| l.starts_with("ok") && l.contains("rendering") && l.contains("llvmpipe")), "{stdout}");
    // --render-devices picks EGL devices: with another backend it is bad input, before any worker starts.
    let tmp = tempfile::tempdir().unwrap();
    let o = run(
        &[
            "run",
            "libero-goal",
            "--policy",
            "random:1",
            "--render-backend",
            "osmesa",
            "--render-devices",
            "0",
            "--out",
            &out_dir(&tmp, "r"),
        ],
        MIN,
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--render-devices picks EGL devices; it needs --render-backend egl, not osmesa"));
    let o = run(&["--python", "/nonexistent/python", "doctor"], MIN);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stdout).contains("fix: run `make setup`"), "{}", text(&o));
}

#[test]
fn a_worker_speaking_another_protocol_version_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    // A real worker whose protocol constant says 99, as an older or newer bridge would.
    let wrapper = tmp.path().join("python");
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/sh\n# called as: python -m fomo_bridge ARGS\nshift 2\nexec {} -c 'import sys, fomo_bridge; fomo_bridge.PROTOCOL_VERSION = 99; \
             from fomo_bridge.__main__ import main; sys.exit(main(sys.argv[1:]))' \"$@\"\n",
            python().display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&wrapper, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let out = out_dir(&tmp, "run");
    let o = run(
        &["--python", wrapper.to_str().unwrap(), "run", "libero-goal", "--tasks", "0", "--trials", "1", "--max-steps", "2", "--out", &out],
        3 * MIN,
    );
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let stderr = String::from_utf8_lossy(&o.stderr);
    // The version this harness speaks, as the committed schema (generated from its types) says.
    let ours = format!("protocol {}", json(&repo().join("docs/protocol.schema.json"))["protocol"]);
    assert!(stderr.contains("protocol version mismatch") && stderr.contains(&ours) && stderr.contains("protocol 99"), "{}", text(&o));
    assert!(episodes(out.as_ref()).is_empty(), "nothing is journaled by a worker that was refused");
}

/// The per-user socket directory under TMPDIR cannot be planted by someone else (a symlink, a
/// directory open to others); SIGKILLed runs' directories are removed by the next run, and a run
/// leaves none behind.
#[test]
fn the_socket_directory_is_private_and_stale_ones_are_cleaned() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().unwrap();
    let uid = String::from_utf8(std::process::Command::new("id").arg("-u").output().unwrap().stdout).unwrap().trim().to_string();
    let base = tmp.path().join(format!("fomo-eval-{uid}"));
    let planted = tmp.path().join("planted");
    std::fs::create_dir(&planted).unwrap();
    let go = |out: &str| {
        let mut cmd = fomo(&["run", "libero-goal", "--tasks", "0", "--trials", "1", "--max-steps", "2", "--out", out]);
        wait_output(cmd.env("TMPDIR", tmp.path()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap(), 3 * MIN)
    };

    std::os::unix::fs::symlink(&planted, &base).unwrap();
    let o = go(&out_dir(&tmp, "a"));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is not a directory (a symlink or a file)"), "{}", text(&o));
    assert!(!tmp.path().join("a").exists(), "refused before anything was written");
    std::fs::remove_file(&base).unwrap();

    std::fs::create_dir(&base).unwrap();
    std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o755)).unwrap();
    let o = go(&out_dir(&tmp, "b"));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("with mode 755, it must be yours"), "{}", text(&o));

    std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o700)).unwrap();
    let (stale, alive) = (base.join("999999999-1"), base.join("1-1"));
    std::fs::create_dir(&stale).unwrap();
    std::fs::create_dir(&alive).unwrap();
    let o = go(&out_dir(&tmp, "c"));
    assert!(o.status.success(), "{}", text(&o));
    assert!(!stale.exists(), "the directory of a dead pid is removed");
    assert!(alive.exists(), "pid 1 is alive: its directory stays");
    assert_eq!(std::fs::read_dir(&base).unwrap().count(), 1, "the run removed its own socket directory");
}

/// With no retries left, a worker fault is an `error` record that says how far the episode got and
/// why, with the worker's own last lines, not the simulator's import banners.
#[test]
fn a_fault_without_retries_left_is_recorded_with_its_progress_and_cause() {
    let tmp = tempfile::tempdir().unwrap();
    let out = out_dir(&tmp, "run");
    let args = ["run", "libero-goal", "--tasks", "4", "--trials", "1", "--max-steps", "8", "--policy", "zero", "--max-retries", "0"];
    let child = spawn_piped(&[&args[..], &["--out", &out]].concat());
    let orchestrator = child.id();
    let mut pids = Vec::new();
    wait_until(2 * MIN, "a worker process", || {
        pids = worker_pids(orchestrator);
        !pids.is_empty()
    });
    std::thread::sleep(Duration::from_secs(4));
    signal(pids[0], "KILL");
    let o = wait_output(child, 3 * MIN);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    let eps = episodes(out.as_ref());
    assert_eq!((eps.len(), &eps[0]["outcome"]), (1, &serde_json::json!("error")), "{eps:#?}");
    let error = eps[0]["error"].as_str().unwrap();
    assert!(error.starts_with("worker_fault after 1 attempts: ") && error.contains("killed by signal 9"), "{error}");
    assert!(!error.contains("robosuite WARNING") && !error.contains("Gym has been unmaintained"), "banners in the record: {error}");
    assert!(eps[0]["wall_s"].as_f64().unwrap() > 1.0, "the time spent is kept: {}", eps[0]);

    // --retry-errors runs it again; its evaluated record is the one that counts.
    let o = run(&["run", "--resume", &out, "--retry-errors"], 3 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 episode(s) that had ended in an error were run again"), "{}", text(&o));
    let lines = std::fs::read_to_string(format!("{out}/episodes.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 2, "the error line stays in the journal: {lines}");
    let results = json(format!("{out}/results.json").as_ref());
    assert_eq!((&results["overall"]["n"], &results["overall"]["errors"]), (&1.into(), &0.into()), "{results}");
    assert_eq!(json(format!("{out}/run.json").as_ref())["sessions"][1]["retried_errors"], 1);
}

/// A full disk (a 2 MB tmpfs as the run's filesystem, filled after the first episode): the run
/// stops with exit 1 naming the failed write, the journal holds only whole records, and once there
/// is room again `--resume` finishes with every episode exactly once. (A journal line is ~480
/// bytes, so the journal's first 4 KiB page takes 8 of them: the 9th append is the one that fails.)
#[test]
fn a_full_disk_stops_the_run_and_loses_nothing() {
    use std::io::Write;
    let tmp = tempfile::tempdir().unwrap();
    let mnt = tmp.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = std::process::Command::new("mount").args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"]).arg(&mnt).status().unwrap();
    assert!(mounted.success(), "this test mounts a tmpfs: it needs root, as `make test` has");
    struct Unmount(std::path::PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).status();
        }
    }
    let _unmount = Unmount(mnt.clone());
    let out = mnt.join("run");
    let out_s = out.to_str().unwrap();
    let args =
        ["run", "libero-goal", "--tasks", "6", "--trials", "10", "--max-steps", "2", "--workers", "2", "--policy", "zero", "--out", out_s];
    let child = spawn_piped(&args);
    wait_until(5 * MIN, "the first journaled episode", || !episodes(&out).is_empty());
    let filler = mnt.join("filler");
    let mut f = std::fs::File::create(&filler).unwrap();
    for block in [65536, 4096, 1] {
        while f.write_all(&vec![0u8; block]).and_then(|_| f.flush()).is_ok() {}
    }
    let o = wait_output(child, 5 * MIN);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("No space left on device"), "{}", text(&o));
    let before = episodes(&out); // every line parses, or this panics
    assert!(before.len() < 10, "the disk filled too late to test anything: {}", text(&o));

    drop(f);
    std::fs::remove_file(&filler).unwrap();
    let o = run(&["run", "--resume", out_s], 5 * MIN);
    assert!(o.status.success(), "{}", text(&o));
    let after = episodes(&out);
    assert_eq!(after.len(), 10, "every episode exactly once: {after:#?}");
    assert_eq!(by_key(&after).len(), 10);
    assert_eq!(json(&out.join("run.json"))["status"], "completed");
}

/// The progress display as a person sees it, under a real pseudo-terminal (util-linux `script`):
/// the clock ticks between episodes, and after Ctrl-C (the terminal's own ^C, written to the
/// pty) the bar stays where the run stopped instead of jumping to the end.
#[test]
fn the_progress_bar_ticks_under_a_terminal_and_stays_honest_on_ctrl_c() {
    use std::io::Write;
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let cmd = format!("{BIN} run libero-spatial --tasks 0 --trials 6 --max-steps 40 --out {}", out.display());
    let mut child = std::process::Command::new("script")
        .args(["-qefc", &cmd, "/dev/null"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("util-linux script");
    let journal = out.join("episodes.jsonl");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&journal).map_or(0, |j| j.lines().count()) < 1 {
        assert!(start.elapsed() < 3 * MIN, "no episode finished");
        std::thread::sleep(Duration::from_millis(200));
    }
    // Two more seconds for the clock to tick, then ^C from the terminal.
    std::thread::sleep(Duration::from_secs(2));
    let mut stdin = child.stdin.take().unwrap();
    stdin.write_all(b"\x03").unwrap();
    stdin.flush().unwrap();
    let o = wait_output(child, 2 * MIN);
    let screen = String::from_utf8_lossy(&o.stdout).into_owned();
    let finished = std::fs::read_to_string(&journal).unwrap().lines().count();
    assert!(finished < 6, "the run was not interrupted: {screen}");
    // indicatif redraws the bar line; the last drawing is what stays on the screen.
    let bars: Vec<&str> = screen.split(['\r', '\n']).filter(|l| l.contains("episodes  eta")).collect();
    let last = bars.last().unwrap_or_else(|| panic!("no progress bar drawn: {screen:?}"));
    assert!(last.contains(&format!("{finished}/6 episodes")), "the bar jumped: {last:?} after {finished} episodes");
    let clocks: std::collections::BTreeSet<&str> = bars.iter().filter_map(|l| l.find("00:00:").and_then(|i| l.get(i..i + 8))).collect();
    assert!(clocks.len() >= 3, "the clock did not tick: {clocks:?}");
    // Each worker's line says which episode it runs and how far it is.
    assert!(screen.contains("libero_spatial task 0 trial ") && screen.contains("/40"), "{screen}");
    assert!(screen.split(": step ").count() > 2, "{screen}");
    assert!(screen.contains("interrupted"), "{screen}");
}
