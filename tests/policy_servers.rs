//! fomo-eval against the policy servers the field runs: real test servers built on each project's
//! public protocol (tests/servers/), real sockets, the real simulator.

mod common;

use std::time::Duration;

use common::*;

const MIN: Duration = Duration::from_secs(60);

fn eval(policy: &str, extra: &[&str], out: &str) -> std::process::Output {
    let base = ["run", "libero-goal", "--tasks", "0", "--policy", policy, "--out", out];
    run(&[&base[..], extra].concat(), 5 * MIN)
}

/// A folder of its own for a second server in one test, so its request log starts empty.
fn fresh_dir(parent: &std::path::Path, name: &str) -> std::path::PathBuf {
    let dir = parent.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn outcomes(out: &str) -> Vec<String> {
    let mut eps = episodes(out.as_ref());
    eps.sort_by_key(|e| e["trial"].as_u64());
    eps.iter().map(|e| e["outcome"].as_str().unwrap().to_string()).collect()
}

#[test]
fn openpi_server_evaluates_a_libero_run_with_one_connection_per_worker() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start("openpi_server.py", &[], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&format!("openpi+ws://127.0.0.1:{}", server.port), &["--trials", "2", "--max-steps", "10", "--workers", "2"], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure", "failure"]);
    assert!(episodes(out.as_ref()).iter().all(|e| e["steps"] == 10));
    // openpi replans every 5 steps: 10 steps = 2 requests per episode, each shaped like openpi's
    // LIBERO client's element.
    let reqs = server.requests();
    assert_eq!(reqs.len(), 4, "{reqs:#?}");
    // --replan-every overrides it (and is recorded as a deviation): 10 steps at 2 = 5 requests.
    let again = tmp.path().join("replan2").to_string_lossy().into_owned();
    let o = eval(&format!("openpi+ws://127.0.0.1:{}", server.port), &["--trials", "1", "--max-steps", "10", "--replan-every", "2"], &again);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(server.requests().len(), 4 + 5);
    let m = json(format!("{again}/run.json").as_ref());
    assert!(m["deviations"].to_string().contains("replan every 2 steps (policy chunk length 5)"), "{}", m["deviations"]);
    for r in &reqs {
        assert_eq!(r["observation/image"], serde_json::json!({"dtype": "uint8", "shape": [224, 224, 3]}));
        assert_eq!(r["observation/wrist_image"]["shape"], serde_json::json!([224, 224, 3]));
        assert_eq!(r["observation/state"], serde_json::json!({"dtype": "float64", "shape": [8]}));
        assert_eq!(r["prompt"], "open the middle drawer of the cabinet");
    }
    let m = json(format!("{out}/run.json").as_ref());
    assert_eq!(m["policy_details"]["connections"], 2);
    assert_eq!(m["policy_details"]["preset"]["replan_every"], 5);
    assert!(m["policy_details"]["server_metadata"].as_str().unwrap().contains("openpi test server"));
    assert_eq!(m["resize"], "bilinear");
}

#[test]
fn openpi_server_errors_fail_only_their_episode() {
    let tmp = tempfile::tempdir().unwrap();
    // Request 1 raises in the policy (text frame + close 1011), request 3 answers NaN.
    let server = Server::start("openpi_server.py", &["--fail-on", "1", "--nan-on", "3"], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&format!("openpi+ws://127.0.0.1:{}", server.port), &["--trials", "3", "--max-steps", "10"], &out);
    assert_eq!(o.status.code(), Some(3), "episodes with errors exit 3: {}", text(&o));
    assert_eq!(outcomes(&out), ["error", "error", "failure"]);
    let eps = episodes(out.as_ref());
    let error = |trial: u64| eps.iter().find(|e| e["trial"] == trial).unwrap()["error"].as_str().unwrap().to_string();
    assert!(error(0).contains("injected policy failure") && error(0).contains("policy_error"), "{}", error(0));
    assert!(error(1).contains("non-finite"), "{}", error(1));
    let results = json(format!("{out}/results.json").as_ref());
    assert_eq!(results["overall"]["n"], 1, "errors are not failures");
    assert_eq!(results["overall"]["errors"], 2);
}

#[test]
fn openpi_server_restart_and_hang_are_survived() {
    let tmp = tempfile::tempdir().unwrap();
    // After its first reply the server drops every connection and listens again a second later:
    // the client reconnects and sends the step again.
    let server = Server::start("openpi_server.py", &["--restart-after", "1"], tmp.path());
    let out = tmp.path().join("restart").to_string_lossy().into_owned();
    let o = eval(&format!("openpi+ws://127.0.0.1:{}", server.port), &["--trials", "1", "--max-steps", "10"], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure"]);
    // Two steps reached the server (a third is possible: the second request can race the shutdown).
    let n = server.requests().len();
    assert!((2..=3).contains(&n), "{n} requests");
    drop(server);

    // A request that is never answered times out; that episode errors, the next one runs. So does one
    // answered only with websocket pings (each of which the client answers), or with fragments of a
    // reply that never ends in time: one deadline per request, which no frame extends.
    let faults = ["--hang-on", "1", "--ping-on", "2", "--fragment-on", "3", "--hang-seconds", "60"];
    let server = Server::start("openpi_server.py", &faults, tmp.path());
    let out = tmp.path().join("hang").to_string_lossy().into_owned();
    let started = std::time::Instant::now();
    let o = eval(&format!("openpi+ws://127.0.0.1:{}", server.port), &["--trials", "4", "--max-steps", "5", "--request-timeout", "3"], &out);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert_eq!(outcomes(&out), ["error", "error", "error", "failure"]);
    let eps = episodes(out.as_ref());
    let timed_out = eps.iter().filter(|e| e["error"].as_str().unwrap_or("").contains("did not answer within 3.0s")).count();
    assert_eq!(timed_out, 3, "{eps:#?}");
    // Far less than one stall (60 s) per fault: each ended at its request's deadline.
    assert!(started.elapsed() < std::time::Duration::from_secs(60), "{:?}", started.elapsed());
}

#[test]
fn an_unreachable_server_is_a_clear_error_before_any_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&format!("openpi+ws://127.0.0.1:{port}"), &["--connect-timeout", "1"], &out);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains(&format!("cannot reach the policy server at ws://127.0.0.1:{port}")),
        "{}",
        text(&o)
    );
    assert!(episodes(out.as_ref()).is_empty());
}

/// openpi's client reaches hosted servers over wss:// with an API key: TLS with the system's
/// roots (here SSL_CERT_FILE naming a CA made for the test), the key in the
/// handshake's `Authorization: Api-Key` header. A missing key and an untrusted certificate are
/// refused before any request, each naming why.
#[test]
fn openpi_over_wss_with_an_api_key() {
    let tmp = tempfile::tempdir().unwrap();
    // A test CA and a server certificate it signs (webpki refuses a self-signed end entity).
    let path = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    let (ca, cert, key) = (path("ca.pem"), path("cert.pem"), path("key.pem"));
    std::fs::write(path("ext.cnf"), "subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\n").unwrap();
    let openssl = |args: &[&str]| {
        let o = std::process::Command::new("openssl")
            .args(args)
            .output()
            .expect("openssl is a test package: bash scripts/setup.sh --with-test-packages installs it");
        assert!(o.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    };
    // A self-signed CA certificate and its key.
    let new_ca = |subject: &str, key: &str, out: &str| {
        openssl(&["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", subject, "-keyout", key, "-out", out]);
    };
    let ca_key = path("ca.key");
    new_ca("/CN=fomo-eval test CA", &ca_key, &ca);
    let csr = path("server.csr");
    openssl(&["req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1", "-keyout", &key, "-out", &csr]);
    let ext = path("ext.cnf");
    openssl(&[
        "x509",
        "-req",
        "-in",
        &csr,
        "-CA",
        &ca,
        "-CAkey",
        &ca_key,
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        &ext,
        "-out",
        &cert,
    ]);
    let args = ["--tls-cert", cert.as_str(), "--tls-key", key.as_str(), "--api-key", "s3cret"];
    let server = Server::start("openpi_server.py", &args, tmp.path());
    let spec = format!("openpi+wss://127.0.0.1:{}", server.port);
    let with_key = tmp.path().join("key.toml");
    std::fs::write(&with_key, "api_key = \"s3cret\"\n").unwrap();
    // Another CA, trusted instead of the test CA: the refusal then needs no system trust store.
    let other_ca = path("other-ca.pem");
    new_ca("/CN=another CA", &path("other-ca.key"), &other_ca);
    let probe = |config: Option<&std::path::Path>, trust: bool| {
        let mut cmd = fomo(&["policy", "probe", &spec, "--requests", "2", "--connect-timeout", "2"]);
        if let Some(c) = config {
            cmd.arg("--policy-config").arg(c);
        }
        cmd.env("SSL_CERT_FILE", if trust { &ca } else { &other_ca });
        wait_output(cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap(), MIN)
    };
    let o = probe(Some(&with_key), true);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(server.requests().len(), 2, "{}", text(&o));
    let o = probe(None, true);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("401"), "{}", text(&o));
    let o = probe(Some(&with_key), false);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("invalid peer certificate: UnknownIssuer"), "{}", text(&o));
    assert_eq!(server.requests().len(), 2, "refused connections sent no request");
}

/// A server that is not up yet: the client says every 5 s what it waits for (the screen would
/// otherwise stay silent for the whole --connect-timeout), and goes on once the server listens.
#[test]
fn a_server_that_comes_up_late_is_waited_for_and_announced() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let spec = format!("openpi+ws://127.0.0.1:{port}");
    let probe = spawn_piped(&["policy", "probe", &spec, "--requests", "2", "--connect-timeout", "30"]);
    std::thread::sleep(Duration::from_secs(7));
    let port_arg = port.to_string();
    let _server = Server::start("openpi_server.py", &["--port", &port_arg], tmp.path());
    let o = wait_output(probe, MIN);
    assert!(o.status.success(), "{}", text(&o));
    let stderr = String::from_utf8_lossy(&o.stderr);
    let waiting: Vec<&str> = stderr.lines().filter(|l| l.starts_with("waiting for the policy server")).collect();
    // At 5 s (not yet at 10 s: the server listened at about 7 s).
    assert_eq!(waiting.len(), 1, "{}", text(&o));
    assert!(
        waiting[0].starts_with(&format!("waiting for the policy server at ws://127.0.0.1:{port} (5 s of 30, --connect-timeout): ")),
        "{}",
        waiting[0]
    );
}

#[test]
fn starvla_server_sets_the_chunk_and_unnorm_key_like_its_client() {
    let tmp = tempfile::tempdir().unwrap();
    // A current server (it un-normalizes itself) announcing a 4-step chunk and two datasets.
    let keys = ["--chunk", "4", "--unnorm-keys", "libero_goal_no_noops,libero_10_no_noops", "--default-unnorm-key", "libero_goal_no_noops"];
    let server = Server::start("starvla_server.py", &keys, tmp.path());
    let spec = format!("starvla+ws://127.0.0.1:{}", server.port);
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&spec, &["--trials", "2", "--max-steps", "8", "--workers", "2"], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure", "failure"]);
    // 8 steps at the announced 4 per chunk = 2 requests per episode, batched across the workers.
    let reqs = server.requests();
    assert_eq!(reqs.iter().map(|r| r["batch"].as_u64().unwrap()).sum::<u64>(), 4, "{reqs:#?}");
    assert_eq!(reqs[0]["keys"], serde_json::json!(["do_sample", "examples", "num_ddim_steps", "unnorm_key", "use_ddim"]));
    assert_eq!(reqs[0]["unnorm_key"], serde_json::Value::Null, "no key configured: left to the server's default, as StarVLA's client does");
    assert_eq!(reqs[0]["lang"], "open the middle drawer of the cabinet");
    let m = json(format!("{out}/run.json").as_ref());
    assert_eq!(m["resize"], "bilinear", "StarVLA's current client resizes with PIL bilinear");
    assert_eq!(m["policy_details"]["starvla"]["action_chunk_size"], 4);
    assert_eq!(m["policy_details"]["starvla"]["unnorm_key"], "libero_goal_no_noops");

    // A configured key is sent with every request.
    let config = tmp.path().join("starvla.toml");
    std::fs::write(&config, "[starvla]\nunnorm_key = \"libero_10_no_noops\"\n").unwrap();
    let out = tmp.path().join("keyed").to_string_lossy().into_owned();
    let o = eval(&spec, &["--trials", "1", "--max-steps", "4", "--policy-config", config.to_str().unwrap()], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(server.requests().last().unwrap()["unnorm_key"], "libero_10_no_noops");
    drop(server);

    // Several datasets and no default: refused before any episode, not once per request.
    let server = Server::start("starvla_server.py", &["--unnorm-keys", "a,b"], &fresh_dir(tmp.path(), "ambiguous-server"));
    let out = tmp.path().join("ambiguous").to_string_lossy().into_owned();
    let o = eval(&format!("starvla+ws://127.0.0.1:{}", server.port), &[], &out);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("serves several datasets (a, b)"), "{}", text(&o));
    assert!(episodes(out.as_ref()).is_empty() && server.requests().is_empty());
}

#[test]
fn older_starvla_servers_are_unnormalized_like_their_client() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start("starvla_server.py", &["--generation", "older"], tmp.path());
    // min_max statistics: x in [-0.5, 1.5] (normalized 0.5 -> 1.0), gripper unnormalized (mask false).
    let stats = tmp.path().join("dataset_statistics.json");
    std::fs::write(
        &stats,
        r#"{"libero_goal": {"action": {"min": [-0.5, -1, -1, -1, -1, -1, 0], "max": [1.5, 1, 1, 1, 1, 1, 1],
            "mask": [true, true, true, true, true, true, false]}}}"#,
    )
    .unwrap();
    let config = tmp.path().join("starvla.toml");
    std::fs::write(&config, format!("[starvla]\nstatistics = {:?}\n", stats.to_str().unwrap())).unwrap();
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let spec = format!("starvla+ws://127.0.0.1:{}", server.port);
    let o = eval(&spec, &["--trials", "1", "--max-steps", "8", "--policy-config", config.to_str().unwrap()], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure"]);
    let reqs = server.requests();
    assert_eq!(
        reqs[0]["keys"],
        serde_json::json!(["do_sample", "examples", "num_ddim_steps", "use_ddim"]),
        "older servers get no unnorm_key"
    );

    // Without the statistics the normalized actions cannot be used: each episode says so.
    let out = tmp.path().join("nostats").to_string_lossy().into_owned();
    let o = eval(&spec, &["--trials", "1", "--max-steps", "8"], &out);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    let eps = episodes(out.as_ref());
    assert!(eps[0]["error"].as_str().unwrap().contains("dataset_statistics.json"), "{eps:#?}");
}

#[test]
fn gr00t_server_evaluates_a_libero_run_over_zeromq() {
    let tmp = tempfile::tempdir().unwrap();
    // The current serializer (msgpack-numpy) with GR00T's strict observation checks.
    let server = Server::start("gr00t_server.py", &["--fail-on", "3"], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&format!("gr00t+zmq://127.0.0.1:{}", server.port), &["--trials", "2", "--max-steps", "16"], &out);
    // 16 steps at 8 per request = 2 requests per episode; the third request fails.
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure", "error"]);
    let eps = episodes(out.as_ref());
    assert!(eps.iter().any(|e| e["error"].as_str().unwrap_or("").contains("GR00T server error: injected policy failure")), "{eps:#?}");
    let reqs = server.requests();
    assert_eq!(reqs.len(), 3);
    assert_eq!(reqs[0]["video.image"], serde_json::json!({"dtype": "uint8", "shape": [1, 1, 256, 256, 3]}));
    assert_eq!(reqs[0]["state.gripper"], serde_json::json!({"dtype": "float32", "shape": [1, 1, 2]}));
    assert_eq!(reqs[0]["state.x"], serde_json::json!({"dtype": "float32", "shape": [1, 1, 1]}));
    assert_eq!(reqs[0]["annotation.human.action.task_description"], serde_json::json!(["open the middle drawer of the cabinet"]));
    let m = json(format!("{out}/run.json").as_ref());
    assert_eq!(m["policy_details"]["gr00t"]["wire"], "msgpack_numpy");
    assert!(m["policy_details"]["gr00t"]["wire_source"].as_str().unwrap().contains("__ModalityConfig__"));
    assert_eq!(m["policy_details"]["preset"]["gripper"], "open01_sign_to_env");
    drop(server);

    // An older server (np.save arrays) is detected from its modality config and spoken to in kind.
    let server = Server::start("gr00t_server.py", &["--wire", "npy"], &fresh_dir(tmp.path(), "older-server"));
    let out = tmp.path().join("older").to_string_lossy().into_owned();
    let o = eval(&format!("gr00t+zmq://127.0.0.1:{}", server.port), &["--trials", "1", "--max-steps", "8"], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure"]);
    assert_eq!(json(format!("{out}/run.json").as_ref())["policy_details"]["gr00t"]["wire"], "npy");
    drop(server);

    // A checkpoint whose cameras the preset does not send: refused before any episode.
    let server = Server::start("gr00t_server.py", &["--video-keys", "front,wrist_image"], &fresh_dir(tmp.path(), "mismatch-server"));
    let out = tmp.path().join("mismatch").to_string_lossy().into_owned();
    let o = eval(&format!("gr00t+zmq://127.0.0.1:{}", server.port), &[], &out);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("video keys: the server wants [video.front, video.wrist_image], the preset sends [video.image, video.wrist_image]"),
        "{}",
        text(&o)
    );
    assert!(episodes(out.as_ref()).is_empty() && server.requests().is_empty());
}

// -- vla-eval ---------------------------------------------------------------------------------

fn vlaeval_server(args: &[&str], dir: &std::path::Path) -> Server {
    Server::start_with(&repo().join(".venv-vlaeval/bin/python"), "vlaeval_server.py", args, dir)
}

fn of_type<'a>(log: &'a [serde_json::Value], kind: &str) -> Vec<&'a serde_json::Value> {
    log.iter().filter(|m| m["type"] == kind).collect()
}

#[test]
fn vlaeval_server_evaluates_a_libero_run_one_observation_per_step_and_one_session_per_worker() {
    let tmp = tempfile::tempdir().unwrap();
    let server = vlaeval_server(&[], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&format!("vlaeval+ws://127.0.0.1:{}", server.port), &["--trials", "2", "--max-steps", "6", "--workers", "2"], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure", "failure"]);
    assert!(episodes(out.as_ref()).iter().all(|e| e["steps"] == 6));
    let log = server.requests();
    let (starts, observations, ends) = (of_type(&log, "episode_start"), of_type(&log, "observation"), of_type(&log, "episode_end"));
    // The server keeps the chunk: one observation per env step, in one session per episode.
    assert_eq!((starts.len(), observations.len(), ends.len()), (2, 12, 2), "{log:#?}");
    // A session serves one episode at a time: in each session's own order, every episode is
    // EPISODE_START, its 6 observations, EPISODE_END (a session freed by one episode may serve the
    // next; whether the two trials overlap depends on the dispatch).
    let mut by_session: std::collections::BTreeMap<&str, Vec<&str>> = Default::default();
    for m in &log {
        by_session.entry(m["session"].as_str().unwrap()).or_default().push(m["type"].as_str().unwrap());
    }
    let episode = [&["episode_start"][..], &["observation"; 6][..], &["episode_end"][..]].concat();
    for (session, kinds) in &by_session {
        assert!(!kinds.is_empty() && kinds.chunks(8).all(|c| c == episode.as_slice()), "session {session}: {kinds:?}");
    }
    let mut trials: Vec<u64> = starts.iter().map(|s| s["payload"]["task"]["episode_idx"].as_u64().unwrap()).collect();
    trials.sort();
    assert_eq!(trials, [0, 1]);
    for s in &starts {
        let task = &s["payload"]["task"];
        assert_eq!(
            (task["name"].as_str(), task["suite"].as_str(), task["task_id"].as_u64()),
            (Some("open the middle drawer of the cabinet"), Some("libero_goal"), Some(0))
        );
    }
    for obs in &observations {
        let image = serde_json::json!({"dtype": "uint8", "shape": [256, 256, 3]});
        assert_eq!(obs["images"], serde_json::json!({"agentview": image, "wrist": image}), "{obs}");
        assert_eq!(obs["states"], serde_json::json!({"dtype": "float64", "shape": [8]}));
        assert_eq!(obs["task_description"], "open the middle drawer of the cabinet");
    }
    for e in &ends {
        assert_eq!((e["payload"]["steps"].as_u64(), e["payload"]["metrics"]["success"].as_bool()), (Some(6), Some(false)), "{e}");
    }
    let m = json(format!("{out}/run.json").as_ref());
    let details = &m["policy_details"];
    assert_eq!(details["protocol"], "vla-eval");
    assert_eq!(details["sessions"], 2);
    assert_eq!(details["conventions"]["cameras"], serde_json::json!([["agentview", "agentview"], ["robot0_eye_in_hand", "wrist"]]));
    assert_eq!(details["conventions"]["gripper"], "sign_to_env");
    assert!(details["server_hello"].as_str().unwrap().contains("TestServer"), "{details}");
}

#[test]
fn vlaeval_server_errors_hangs_and_a_restart_fail_only_their_episode() {
    let tmp = tempfile::tempdir().unwrap();
    // predict call 1 hangs past the request timeout, call 2 raises (an ERROR reply), call 3 answers.
    let server = vlaeval_server(&["--hang-on", "1", "--hang-seconds", "7", "--fail-on", "2"], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let url = format!("vlaeval+ws://127.0.0.1:{}", server.port);
    let o = eval(&url, &["--trials", "3", "--max-steps", "6", "--request-timeout", "4"], &out);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert_eq!(outcomes(&out), ["error", "error", "failure"]);
    let eps = episodes(out.as_ref());
    let error = |trial: u64| eps.iter().find(|e| e["trial"] == trial).unwrap()["error"].as_str().unwrap().to_string();
    assert!(error(0).contains("did not answer within 4.0s"), "{}", error(0));
    assert!(error(1).contains("observation_failed: RuntimeError: injected policy failure"), "{}", error(1));
    drop(server);

    // The server process dies inside predict call 2 (step 4 of trial 0, chunk 4) and comes back on
    // the same port: trial 0 errors (its server-side episode is gone), trial 1 reconnects.
    let port = free_port().to_string();
    let dir = fresh_dir(tmp.path(), "restart");
    let mut first = vlaeval_server(&["--port", &port, "--close-on", "2"], &dir);
    let restarted = std::thread::spawn({
        let (port, dir) = (port.clone(), dir.clone());
        move || {
            let _ = first.child_wait();
            vlaeval_server(&["--port", &port], &fresh_dir(&dir, "second"))
        }
    });
    let out = tmp.path().join("restart-run").to_string_lossy().into_owned();
    let o = eval(&format!("vlaeval+ws://127.0.0.1:{port}"), &["--trials", "2", "--max-steps", "6", "--connect-timeout", "30"], &out);
    let second = restarted.join().unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert_eq!(outcomes(&out), ["error", "failure"]);
    let eps = episodes(out.as_ref());
    let e0 = eps.iter().find(|e| e["trial"] == 0).unwrap()["error"].as_str().unwrap().to_string();
    assert!(e0.contains("connection to the policy server lost"), "{e0}");
    assert_eq!(of_type(&second.requests(), "observation").len(), 6, "trial 1 ran whole on the restarted server");
}

#[test]
fn a_vlaeval_server_with_conventions_fomo_eval_cannot_satisfy_is_refused_before_any_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let server = vlaeval_server(&["--rotation", "euler"], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&format!("vlaeval+ws://127.0.0.1:{}", server.port), &["--max-steps", "6"], &out);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("rotation is \"euler_xyz\"") && stderr.contains("axis_angle"), "{stderr}");
    assert!(episodes(out.as_ref()).is_empty());
    assert!(of_type(&server.requests(), "observation").is_empty());
}

// -- OpenVLA REST ------------------------------------------------------------------------------

fn openvla_server(args: &[&str], dir: &std::path::Path) -> Server {
    Server::start_with(&repo().join(".venv-openvla/bin/python"), "openvla_server.py", args, dir)
}

#[test]
fn openvla_and_oft_servers_evaluate_a_libero_run_like_their_clients() {
    let tmp = tempfile::tempdir().unwrap();
    let server = openvla_server(&[], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let o = eval(&format!("openvla+http://127.0.0.1:{}", server.port), &["--trials", "2", "--max-steps", "4", "--workers", "2"], &out);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(outcomes(&out), ["failure", "failure"]);
    assert!(episodes(out.as_ref()).iter().all(|e| e["steps"] == 4));
    // One action per request: 4 steps x 2 trials, each body shaped like run_libero_eval.py's.
    let reqs = server.requests();
    assert_eq!(reqs.len(), 8, "{reqs:#?}");
    for r in &reqs {
        assert_eq!(
            r,
            &serde_json::json!({
                "image": {"dtype": "uint8", "shape": [224, 224, 3]},
                "instruction": "open the middle drawer of the cabinet",
                "unnorm_key": "libero_goal",
            })
        );
    }
    let m = json(format!("{out}/run.json").as_ref());
    let preset = &m["policy_details"]["preset"];
    assert_eq!((preset["protocol"].as_str(), preset["gripper"].as_str()), (Some("openvla"), Some("open01_sign_to_env")));
    assert_eq!(m["policy_details"]["connections"], 2);
    assert_eq!(m["resize"], "tf_jpeg_lanczos3");
    drop(server);

    // OpenVLA-OFT's server (its --policy-config from docs/policy-servers.md): two images and the
    // 8-d state, a chunk of 8 actions per request.
    let dir = fresh_dir(tmp.path(), "oft");
    let server = openvla_server(&["--oft"], &dir);
    let config = dir.join("oft.toml");
    std::fs::write(
        &config,
        "cameras = [[\"agentview\", \"full_image\"], [\"robot0_eye_in_hand\", \"wrist_image\"]]\n\
         state_key = \"state\"\nstate = [\"eef_pos\", \"eef_axis_angle\", \"gripper_qpos\"]\nreplan_every = 8\n\
         [openvla]\nunnorm_key = \"\"\ncenter_crop = false\n",
    )
    .unwrap();
    let out = dir.join("run").to_string_lossy().into_owned();
    let url = format!("openvla+http://127.0.0.1:{}", server.port);
    let o = eval(&url, &["--trials", "1", "--max-steps", "8", "--policy-config", config.to_str().unwrap()], &out);
    assert!(o.status.success(), "{}", text(&o));
    let reqs = server.requests();
    assert_eq!(reqs.len(), 1, "{reqs:#?}");
    let keys: Vec<&String> = reqs[0].as_object().unwrap().keys().collect();
    assert_eq!(keys, ["full_image", "instruction", "state", "wrist_image"]);
    assert_eq!(reqs[0]["state"], serde_json::json!({"dtype": "float64", "shape": [8]}));
}

#[test]
fn openvla_server_errors_and_hangs_fail_only_their_episode() {
    let tmp = tempfile::tempdir().unwrap();
    // Request 1 raises in the model (deploy.py answers "error" with status 200), request 2 hangs
    // past the request timeout, trial 2 (requests 3-4) runs on, request 5 answers NaN.
    let server = openvla_server(&["--fail-on", "1", "--hang-on", "2", "--hang-seconds", "6", "--nan-on", "5"], tmp.path());
    let out = tmp.path().join("run").to_string_lossy().into_owned();
    let url = format!("openvla+http://127.0.0.1:{}", server.port);
    let o = eval(&url, &["--trials", "4", "--max-steps", "2", "--request-timeout", "3"], &out);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert_eq!(outcomes(&out), ["error", "error", "failure", "error"]);
    let eps = episodes(out.as_ref());
    let error = |trial: u64| eps.iter().find(|e| e["trial"] == trial).unwrap()["error"].as_str().unwrap().to_string();
    assert!(error(0).contains("answered \"error\""), "{}", error(0));
    assert!(error(1).contains("did not answer within 3.0s"), "{}", error(1));
    assert!(error(3).contains("non-finite"), "{}", error(3));
}
