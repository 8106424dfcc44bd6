//! `fomo-eval run`'s arguments as a request: the protocol (what is computed: suite, tasks, trials,
//! policy, seed, perturbations, ...), which run.json stores and a resume must keep, and the runtime
//! (where and how it runs: device, workers, timeouts, sockets), which may change between sessions.
//!
//! On `--resume DIR` every unset argument takes the stored value, so re-running the first command
//! with `--resume DIR` added is accepted; an argument that would change the protocol is refused,
//! naming each key with the stored and the given value.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::anyhow;

use super::{seconds, RunArgs};
use crate::manifest::Manifest;
use crate::plan::{ResetSchedule, RunConfig};
use crate::suite::SuiteDir;
use crate::{episode, paths, recording, run, BadInput};

pub struct RunRequest {
    pub protocol: RunConfig,
    pub runtime: run::RunOptions,
    /// The run history the finished run is registered in.
    pub history: PathBuf,
}

impl RunRequest {
    pub fn from_args(args: RunArgs, suite_dir: &SuiteDir, paths: paths::Paths) -> Result<Self, BadInput> {
        let stored = match &args.resume {
            Some(dir) => Some(Manifest::load_for_resume(dir)?),
            None => None,
        };
        let protocol = protocol(&args, suite_dir, stored.as_ref().map(|m| &m.config))?;
        if let Some(m) = &stored {
            let changed = m.config.differences(&protocol);
            if !changed.is_empty() {
                let lines: Vec<String> =
                    changed.iter().map(|(key, was, now)| format!("{}: stored {was}, given {now}", flag_of(key))).collect();
                return Err(BadInput(anyhow!(
                    "--resume continues the configuration stored in {}/run.json; these arguments would change it \
                     (start a new run instead):\n  {}",
                    args.resume.as_deref().unwrap_or(Path::new("")).display(),
                    lines.join("\n  ")
                )));
            }
        }
        if let Some(host) = &args.tcp {
            let ip = host.trim_matches(['[', ']']).parse::<std::net::IpAddr>().ok();
            // The workers' sockets are IPv4 only: an IPv6 endpoint is bound but never connected
            // to, and every worker start would wait out --connect-timeout.
            if ip.is_some_and(|ip| ip.is_ipv6()) {
                return Err(BadInput(anyhow!(
                    "--tcp {host} is an IPv6 address: the worker transport is IPv4 only; use 127.0.0.1 (or an IPv4 address \
                     with --tcp-allow-remote)"
                )));
            }
            let loopback = host == "localhost" || ip.is_some_and(|ip| ip.is_loopback());
            if !loopback && !args.tcp_allow_remote {
                return Err(BadInput(anyhow!(
                    "--tcp {host} is not a loopback address: the worker traffic is not encrypted, so anyone on the path \
                     could read it; use 127.0.0.1, or add --tcp-allow-remote on a trusted network"
                )));
            }
            if !loopback {
                eprintln!(
                    "warning: --tcp {host} with --tcp-allow-remote: the worker traffic is reachable from other machines, unencrypted"
                );
            }
        }
        let last = stored.as_ref().and_then(|m| m.sessions.last());
        let out = match (&args.resume, &args.out) {
            (Some(dir), _) => dir.clone(),
            (None, Some(out)) => out.clone(),
            (None, None) => PathBuf::from("runs").join(format!("{}-{}", protocol.suite.name, crate::manifest::now().replace(':', "-"))),
        };
        let reset = seconds("--reset-timeout", args.reset_timeout)?;
        args.render_backend.check_devices(&args.render_devices).map_err(|e| BadInput(anyhow!(e)))?;
        let runtime = run::RunOptions {
            connect_timeout: seconds("--connect-timeout", args.connect_timeout)?,
            request_timeout: seconds("--request-timeout", args.request_timeout)?,
            resume: stored.is_some(),
            workers: args.workers.map(|w| w as usize).or_else(|| last.map(|s| s.workers_asked.unwrap_or(s.workers))).unwrap_or(1),
            // A stored session's device was written by fomo-eval (a typed value's text).
            device: match args.device {
                Some(d) => Some(d),
                None => last
                    .and_then(|s| s.device.as_deref())
                    .map(str::parse)
                    .transpose()
                    .map_err(|e: String| BadInput(anyhow!("run.json's device: {e}")))?,
            },
            max_retries: args.max_retries,
            render_backend: args.render_backend,
            render_devices: args.render_devices,
            tcp: args.tcp,
            paths,
            timeouts: episode::Timeouts {
                per_action: seconds("--step-timeout", args.step_timeout)?,
                step_base: Duration::from_secs(30),
                load: reset,
                reset,
            },
            out: out.clone(),
            message_format: args.message_format,
            retry_errors: args.retry_errors,
            strict: args.strict,
            until_decided: args.until_decided.clone(),
        };
        let history = args.history.unwrap_or_else(|| out.parent().unwrap_or(Path::new(".")).join("history.sqlite"));
        Ok(RunRequest { protocol, runtime, history })
    }
}

/// The protocol the arguments ask for; with `stored`, every unset argument takes its stored value.
fn protocol(args: &RunArgs, suite_dir: &SuiteDir, stored: Option<&RunConfig>) -> Result<RunConfig, BadInput> {
    let suite = match (&args.suite, stored) {
        (Some(name), Some(s)) if *name == s.suite.name => s.suite.clone(),
        (Some(name), _) => suite_dir.get(name)?.clone(),
        (None, Some(s)) => s.suite.clone(),
        (None, None) => return Err(BadInput(anyhow!("name a SUITE to run (or --resume DIR); see `fomo-eval list suites`"))),
    };
    let members = args.members.clone().or_else(|| stored.and_then(|s| s.members.clone()));
    let suite = match (&members, stored) {
        // The stored suite holds the stored members already.
        (Some(m), Some(s)) if s.suite.name == suite.name && s.members.as_ref() == Some(m) => suite,
        // Other members than the stored ones: narrowed from the suite file, for the difference to name them.
        (Some(m), _) => only_members(suite_dir.get(&suite.name).cloned().unwrap_or(suite), m)?,
        (None, _) => suite,
    };
    if let Some(tasks) = &args.tasks {
        let mut seen = std::collections::BTreeSet::new();
        if let Some(t) = tasks.iter().find(|t| !seen.insert(**t)) {
            return Err(BadInput(anyhow!("--tasks lists task {t} twice; each task runs --trials times")));
        }
    }
    let absolute = |p: &PathBuf| std::path::absolute(p).unwrap_or_else(|_| p.clone());
    let record = match recording::parse_config(&args.record, args.record_episodes)? {
        Some(r) => Some(r),
        None => stored.and_then(|s| s.record.clone()),
    };
    Ok(RunConfig {
        tasks: args.tasks.clone().or_else(|| stored.and_then(|s| s.tasks.clone())),
        members,
        trials: args.trials.or(stored.map(|s| s.trials)).unwrap_or(suite.defaults.trials),
        max_steps: args.max_steps.or(stored.and_then(|s| s.max_steps)),
        seed: args.seed.or(stored.map(|s| s.seed)).unwrap_or(suite.defaults.seed),
        policy: args
            .policy
            .clone()
            .map(|p| p.absolute().to_string())
            .or_else(|| stored.map(|s| s.policy.clone()))
            .unwrap_or_else(|| "zero".into()),
        replan_every: args.replan_every.map(|k| k as usize).or(stored.and_then(|s| s.replan_every)),
        resize: args.resize.or(stored.and_then(|s| s.resize)),
        policy_config: args.policy_config.as_ref().map(absolute).or_else(|| stored.and_then(|s| s.policy_config.clone())),
        init_states_file: args.init_states.as_ref().map(absolute).or_else(|| stored.and_then(|s| s.init_states_file.clone())),
        shuffle: args.shuffle.or(stored.and_then(|s| s.shuffle)),
        // Stored as text (a run.json's config digest covers it as written): a new value in its one
        // spelling, a stored one as it was.
        policy_dtype: args.dtype.map(|d| d.to_string()).or_else(|| stored.and_then(|s| s.policy_dtype.clone())),
        record,
        families: args.families.clone().or_else(|| stored.and_then(|s| s.families.clone())),
        sample: args.sample.map(|n| n as usize).or(stored.and_then(|s| s.sample)),
        zero_shot: args.zero_shot || stored.is_some_and(|s| s.zero_shot),
        upstream_prompts: args.upstream_prompts || stored.is_some_and(|s| s.upstream_prompts),
        classification: args
            .classification
            .as_ref()
            .map(|p| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone()))
            .or_else(|| stored.and_then(|s| s.classification.clone())),
        demos: args.demos.clone().or_else(|| stored.and_then(|s| s.demos.clone())),
        reset_schedule: args.reset_schedule.or(stored.map(|s| s.reset_schedule)).unwrap_or(ResetSchedule::Reference),
        // Not an argument: a new run seeds noise the one way this version computes; a resumed one
        // keeps what it was made with (and is refused if that is no longer computed, run/mod.rs).
        sensor_noise: stored.map_or(crate::perturb::sensor::Seeding::FrameStream, |s| s.sensor_noise),
        // Likewise the one Robot start this version computes (refused on resume if not, run/mod.rs).
        robot_start: stored.map_or(crate::perturb::liberoplus::RobotStart::PublishedLoop, |s| s.robot_start),
        shard: args.shard.or(stored.and_then(|s| s.shard)),
        suite,
    })
}

/// `suite` with only the `names` members, in the suite's order.
fn only_members(mut suite: crate::suite::SuiteDef, names: &[String]) -> Result<crate::suite::SuiteDef, BadInput> {
    let known: Vec<&str> = suite.members.iter().map(|m| m.suite.as_str()).collect();
    let mut seen = std::collections::BTreeSet::new();
    for n in names {
        if !known.contains(&n.as_str()) {
            return Err(BadInput(anyhow!("--members: {n:?} is not a member of {} (its members: {})", suite.name, known.join(", "))));
        }
        if !seen.insert(n) {
            return Err(BadInput(anyhow!("--members lists {n} twice")));
        }
    }
    suite.members.retain(|m| names.contains(&m.suite));
    Ok(suite)
}

/// The command-line name of a stored protocol key (or, for a key no flag sets, what it is).
fn flag_of(key: &str) -> &str {
    match key {
        "robot_start" => "the LIBERO-Plus Robot start (fixed by the fomo-eval that started the run)",
        "sensor_noise" => "the sensor-noise seeding (fixed by the fomo-eval that started the run)",
        "suite" => "SUITE",
        "max_steps" => "--max-steps",
        "replan_every" => "--replan-every",
        "policy_config" => "--policy-config",
        "init_states_file" => "--init-states",
        "policy_dtype" => "--dtype",
        "record" => "--record/--record-episodes",
        "zero_shot" => "--zero-shot",
        "upstream_prompts" => "--upstream-prompts",
        "reset_schedule" => "--reset-schedule",
        "shard" => "--shard",
        "tasks" => "--tasks",
        "members" => "--members",
        "trials" => "--trials",
        "seed" => "--seed",
        "policy" => "--policy",
        "resize" => "--resize",
        "shuffle" => "--shuffle",
        "families" => "--families",
        "sample" => "--sample",
        "classification" => "--classification",
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::cli::{Cli, Command};

    fn args(argv: &[&str]) -> RunArgs {
        match Cli::try_parse_from(["fomo-eval", "run"].iter().chain(argv)) {
            Ok(Cli { command: Command::Run(a), .. }) => a,
            Ok(_) => unreachable!(),
            Err(e) => panic!("{e}"),
        }
    }

    fn suite_dir() -> SuiteDir {
        SuiteDir::load(&Path::new(paths::BUILD_ROOT).join("suites")).unwrap()
    }

    #[test]
    fn every_stored_protocol_key_is_named_by_a_flag_of_run() {
        use clap::CommandFactory;
        let cli = Cli::command();
        let run = cli.find_subcommand("run").unwrap();
        let longs: Vec<String> = run.get_arguments().filter_map(|a| a.get_long().map(|l| format!("--{l}"))).collect();
        let config = serde_json::to_value(protocol(&args(&["libero-goal"]), &suite_dir(), None).unwrap()).unwrap();
        let mut unnamed = Vec::new();
        for key in config.as_object().unwrap().keys() {
            let described = flag_of(key).starts_with("the ");
            let named = described || flag_of(key).split('/').all(|f| f == "SUITE" || longs.iter().any(|l| l == f));
            if !named {
                unnamed.push(format!("{key} -> {}", flag_of(key)));
            }
        }
        assert!(unnamed.is_empty(), "stored keys whose message would name no flag of `run`: {unnamed:?}");
    }

    #[test]
    fn the_first_command_again_keeps_the_stored_protocol_and_unset_arguments_inherit_it() {
        let first = ["libero-goal", "--tasks", "0,3", "--trials", "2", "--policy", "random:4", "--shuffle", "1"];
        let stored = protocol(&args(&first), &suite_dir(), None).unwrap();
        assert_eq!((stored.trials, stored.seed, stored.shuffle), (2, stored.suite.defaults.seed, Some(1)));
        let again =
            protocol(&args(&[&first[..], &["--resume", "/r", "--device", "cpu", "--workers", "3"]].concat()), &suite_dir(), Some(&stored));
        assert!(stored.differences(&again.unwrap()).is_empty());
        let bare = protocol(&args(&["--resume", "/r"]), &suite_dir(), Some(&stored)).unwrap();
        assert_eq!(bare, stored);
    }

    #[test]
    fn a_nightly_job_makes_the_same_protocol_as_the_run_command_it_stands_for() {
        let job: crate::nightly::Job = toml::from_str(
            "suite = \"libero-goal\"\npolicy = \"random:1\"\ntasks = [0, 2]\ntrials = 3\nseed = 9\nmax_steps = 20\nworkers = 2\n",
        )
        .unwrap();
        let typed = RunArgs::for_nightly(&job, Path::new("runs/n/x")).unwrap();
        let argv = ["libero-goal", "--policy", "random:1", "--tasks", "0,2", "--trials", "3", "--seed", "9", "--max-steps", "20"];
        let parsed = args(&[&argv[..], &["--workers", "2", "--out", "runs/n/x"]].concat());
        assert_eq!(protocol(&typed, &suite_dir(), None).unwrap(), protocol(&parsed, &suite_dir(), None).unwrap());
        assert_eq!((typed.workers, typed.out.as_deref()), (Some(2), Some(Path::new("runs/n/x"))));
        // Every flag the plan does not set keeps the default a typed `fomo-eval run` gets.
        let (d, bare) = (RunArgs::defaults(), args(&["libero-goal"]));
        assert_eq!(
            (d.connect_timeout, d.step_timeout, d.max_retries, &d.render_backend),
            (60.0, 5.0, 2, &crate::worker::RenderBackend::Egl)
        );
        assert_eq!(
            (d.connect_timeout, d.step_timeout, d.max_retries, &d.render_backend),
            (bare.connect_timeout, bare.step_timeout, bare.max_retries, &bare.render_backend)
        );
    }

    #[test]
    fn tcp_needs_a_loopback_ipv4_address_unless_remote_is_allowed() {
        let p = || paths::Paths::resolve(None, None);
        for host in ["127.0.0.1", "localhost", "127.0.0.2"] {
            assert!(RunRequest::from_args(args(&["libero-goal", "--tcp", host]), &suite_dir(), p()).is_ok(), "{host}");
        }
        // IPv6 is refused at once (it used to wait out every worker's connect timeout).
        for host in ["::1", "[::1]", "fe80::1"] {
            let e = RunRequest::from_args(args(&["libero-goal", "--tcp", host, "--tcp-allow-remote"]), &suite_dir(), p()).err().unwrap();
            assert!(e.to_string().contains("IPv6") && e.to_string().contains("127.0.0.1"), "{e}");
        }
        let e = RunRequest::from_args(args(&["libero-goal", "--tcp", "0.0.0.0"]), &suite_dir(), p()).err().unwrap();
        assert!(e.to_string().contains("not a loopback address"), "{e}");
        assert!(RunRequest::from_args(args(&["libero-goal", "--tcp", "0.0.0.0", "--tcp-allow-remote"]), &suite_dir(), p()).is_ok());
    }

    #[test]
    fn members_narrow_the_suite_and_a_resume_keeps_them() {
        let first = ["libero-pro", "--members", "libero_10,libero_goal", "--trials", "1"];
        let stored = protocol(&args(&first), &suite_dir(), None).unwrap();
        // The suite's order, not the argument's; recorded as a deviation.
        assert_eq!(stored.suite.members.iter().map(|m| m.suite.as_str()).collect::<Vec<_>>(), ["libero_goal", "libero_10"]);
        assert!(stored.deviations(8).contains(&"member subset libero_10,libero_goal".to_string()));
        let bare = protocol(&args(&["--resume", "/r"]), &suite_dir(), Some(&stored)).unwrap();
        assert_eq!(bare, stored);
        let again = protocol(&args(&[&first[..], &["--resume", "/r"]].concat()), &suite_dir(), Some(&stored)).unwrap();
        assert!(stored.differences(&again).is_empty());
        let other = protocol(&args(&["--resume", "/r", "--members", "libero_object"]), &suite_dir(), Some(&stored)).unwrap();
        assert_eq!(
            stored.differences(&other).iter().map(|(k, _, _)| flag_of(k)).collect::<Vec<_>>(),
            ["--members"],
            "the suite is compared by name; the members key names the change"
        );
        let e = protocol(&args(&["libero-pro", "--members", "libero_90"]), &suite_dir(), None).err().unwrap();
        assert!(
            e.to_string().contains("not a member of libero-pro (its members: libero_goal, libero_spatial, libero_10, libero_object)"),
            "{e}"
        );
        assert!(protocol(&args(&["libero-pro", "--members", "libero_10,libero_10"]), &suite_dir(), None).is_err());
    }

    #[test]
    fn a_changed_argument_is_named_with_both_values() {
        let stored = protocol(&args(&["libero-goal", "--trials", "2"]), &suite_dir(), None).unwrap();
        let given = protocol(&args(&["--resume", "/r", "--trials", "3", "--seed", "9"]), &suite_dir(), Some(&stored)).unwrap();
        let d: Vec<String> = stored.differences(&given).iter().map(|(k, a, b)| format!("{}: {a} -> {b}", flag_of(k))).collect();
        assert_eq!(d, vec![format!("--seed: {} -> 9", stored.seed), "--trials: 2 -> 3".to_string()]);
    }
}
