//! The orchestrator: plans a run, keeps N workers busy, journals every finished episode, retries
//! episodes whose worker crashed or hung, and writes the manifest and tables.
//!
//! Dispatcher/executor split: this module only schedules; `episode` runs one episode, `worker`
//! owns the processes, `policy::runtime` batches inference across workers.

use std::collections::{BTreeMap, VecDeque};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use serde_json::Value;
use tokio::task::JoinSet;

use crate::catalog::{self, TaskEntry};
use crate::dispatch::{self, Dispatch, TaskKey};
use crate::episode::{self, EpisodeSettings, Timeouts, WorkerSlot};
use crate::journal::{EpisodeRecord, Journal, Outcome};
use crate::manifest::{self, Machine, Manifest, Session};
use crate::paths::Paths;
use crate::perturb::liberoplus;
use crate::plan::{EpisodePlan, RunConfig};
use crate::policy::{self, runtime::PolicyClient};
use crate::progress::Progress;
use crate::results;
use crate::suite::Member;
use crate::worker::{WorkerError, WorkerHandle, WorkerLaunch};
use crate::BadInput;

pub struct RunOptions {
    pub out: PathBuf,
    pub connect_timeout: Duration,
    pub request_timeout: Duration,
    pub resume: bool,
    pub workers: usize,
    pub max_retries: u32,
    pub render_backend: String,
    pub tcp: Option<String>,
    pub paths: Paths,
    pub timeouts: Timeouts,
}

#[derive(Debug, PartialEq, Eq)]
pub enum RunExit {
    Completed,
    CompletedWithErrors(usize),
    Interrupted,
}

struct Shared {
    queue: Mutex<Dispatch>,
    journal: Mutex<Journal>,
    progress: Mutex<Progress>,
    finished: Mutex<Vec<EpisodeRecord>>,
    simulator: Mutex<Option<Value>>,
}

impl Shared {
    fn record(&self, rec: EpisodeRecord) -> Result<()> {
        self.journal.lock().unwrap().append(&rec)?;
        self.progress.lock().unwrap().finished(&rec);
        self.finished.lock().unwrap().push(rec);
        Ok(())
    }

    fn status(&self, worker: usize, text: &str) {
        self.progress.lock().unwrap().worker(worker, text);
    }
}

pub async fn execute(config: RunConfig, opts: RunOptions) -> Result<RunExit> {
    let policy = {
        let (spec, config_file, workers) = (config.policy.clone(), config.policy_config.clone(), opts.workers);
        let (device, dtype) = (config.policy_device.clone(), config.policy_dtype.clone());
        let (connect_timeout, request_timeout) = (opts.connect_timeout, opts.request_timeout);
        tokio::task::spawn_blocking(move || {
            let popts = policy::PolicyOptions {
                workers,
                config: config_file.as_deref(),
                connect_timeout,
                request_timeout,
                device: device.as_deref(),
                dtype: dtype.as_deref(),
                log_stages: false,
            };
            policy::from_spec(&spec, &popts)
        })
        .await
        .map_err(|e| anyhow!("policy set-up panicked: {e}"))?
        .map_err(BadInput::from)?
    };
    let spec = policy.spec().clone();
    let policy_details = policy.describe();
    let resize = config.effective_resize(spec.resize);
    let init_states = match &config.init_states_file {
        None => None,
        Some(p) => Some(read_init_states(p).map_err(BadInput::from)?),
    };
    let (catalogs, classification) = read_catalogs(&config, &opts.paths).await?;
    let perturbed = config.suite.perturbations.is_some() || config.suite.members.iter().any(|m| m.benchmark == "liberoplus");
    if config.zero_shot {
        if !perturbed {
            bail!(BadInput(anyhow!("--zero-shot applies to perturbation suites (libero-plus, fomo-plus), not {}", config.suite.name)));
        }
        liberoplus::check_zero_shot(&spec.name, &spec.training_data).map_err(BadInput::from)?;
    }
    if !perturbed && (config.families.is_some() || config.sample.is_some() || config.upstream_prompts) {
        bail!(BadInput(anyhow!(
            "--families, --sample and --upstream-prompts apply to perturbation suites (libero-plus, fomo-plus), not {}",
            config.suite.name
        )));
    }
    let plan = config.plan(&catalogs).map_err(BadInput::from)?;
    let unavailable = config.unavailable(&catalogs).map_err(BadInput::from)?;

    prepare_out_dir(&opts.out, opts.resume)?;
    let (journal, done) = Journal::open(&opts.out.join("episodes.jsonl"))?;
    let planned_ids: BTreeMap<String, ()> = plan.iter().map(|p| (p.id(), ())).collect();
    if let Some(stray) = done.keys().find(|k| !planned_ids.contains_key(*k)) {
        bail!(BadInput(anyhow!("{} holds episode {stray}, which this run's plan does not contain", opts.out.display())));
    }
    let remaining: VecDeque<EpisodePlan> = plan.iter().filter(|p| !done.contains_key(&p.id())).cloned().collect();

    let mut manifest = if opts.resume {
        let mut m = Manifest::load(&opts.out)?;
        if m.config != config {
            bail!(BadInput(anyhow!("the configuration differs from the one stored in {}/run.json", opts.out.display())));
        }
        m.status = "running".into();
        m.ended_at = None;
        m
    } else {
        Manifest {
            fomo_eval_version: crate::VERSION.into(),
            git_revision: crate::GIT_REVISION.into(),
            deviations: config.deviations(spec.chunk_len),
            policy: spec.clone(),
            policy_details,
            resize,
            config: config.clone(),
            render_backend: opts.render_backend.clone(),
            simulator: Value::Null,
            machine: Machine::detect(),
            started_at: manifest::now(),
            ended_at: None,
            status: "running".into(),
            sessions: Vec::new(),
            protocol_notes: protocol_notes(&config, perturbed, classification.as_deref()),
            unavailable: unavailable.clone(),
        }
    };
    let n_workers = opts.workers.min(remaining.len()).max(1);
    manifest.sessions.push(Session {
        started_at: manifest::now(),
        workers: n_workers,
        render_threads: std::env::var("LP_NUM_THREADS").unwrap_or_else(|_| render_threads(n_workers).to_string()),
        ended_at: None,
        status: "running".into(),
    });
    manifest.save(&opts.out)?;

    let mut progress = Progress::new(plan.len(), done.len(), n_workers);
    progress.seed_counts(done.values());
    if !done.is_empty() {
        progress.note(&format!("resuming: {} of {} episodes already finished", done.len(), plan.len()));
    }
    let sock_dir = private_socket_dir()?;
    let launch = WorkerLaunch {
        paths: opts.paths.clone(),
        sock_dir: sock_dir.clone(),
        log_dir: opts.out.join("workers"),
        render_backend: opts.render_backend.clone(),
        tcp: opts.tcp.clone(),
        startup_timeout: Duration::from_secs(180),
        render_threads: render_threads(n_workers),
    };
    let settings = Arc::new(EpisodeSettings {
        warmup_steps: config.suite.defaults.warmup_steps,
        warmup_action: config.suite.defaults.warmup_action.clone(),
        render_size: config.demos.as_ref().map_or(config.suite.defaults.render_size, |d| d.image_size),
        rotate_180: config.suite.defaults.rotate_180,
        resize,
        replan_every: config.replan_every.unwrap_or(spec.chunk_len),
        init_states,
        timeouts: opts.timeouts.clone(),
        recording: config
            .record
            .clone()
            .map(|c| crate::record::Recording::new(c, &opts.out, config.replan_every.unwrap_or(spec.chunk_len))),
        policy_name: spec.name.clone(),
        demos: config.demos.as_ref().map(|d| d.parts_dir()),
        reset_schedule: config.reset_schedule,
    });
    if let Some(r) = &settings.recording {
        let stale = r.clean_partials()?;
        if stale > 0 {
            progress.note(&format!("removed {stale} partial recording(s) of episodes that did not finish"));
        }
    }
    let shared = Arc::new(Shared {
        queue: Mutex::new(Dispatch::new(remaining)),
        journal: Mutex::new(journal),
        progress: Mutex::new(progress),
        finished: Mutex::new(Vec::new()),
        simulator: Mutex::new(None),
    });

    let client = policy::runtime::start(policy);
    let mut tasks = JoinSet::new();
    if !shared.queue.lock().unwrap().is_empty() {
        for index in 0..n_workers {
            tasks.spawn(worker_loop(index, launch.clone(), shared.clone(), client.clone(), settings.clone(), opts.max_retries));
        }
    }
    drop(client);

    let outcome = tokio::select! {
        r = join_all(&mut tasks) => r.map(|_| false),
        _ = interrupted() => Ok(true),
    };
    // Aborting drops every WorkerHandle, which kills its process (kill_on_drop); in-flight
    // episodes are simply not journaled and will run again on --resume.
    tasks.abort_all();
    while tasks.join_next().await.is_some() {}
    let _ = std::fs::remove_dir_all(&sock_dir);
    shared.progress.lock().unwrap().finish();

    let mut all: BTreeMap<String, EpisodeRecord> = done;
    for r in shared.finished.lock().unwrap().drain(..) {
        all.entry(r.key()).or_insert(r);
    }
    let ordered: Vec<&EpisodeRecord> = {
        let mut v: Vec<&EpisodeRecord> = all.values().collect();
        v.sort_by_key(|r| (member_rank(&config, &r.suite), r.task_index, r.trial));
        v
    };
    let suite_order: Vec<String> = config.suite.members.iter().map(|m| m.suite.clone()).collect();
    let table = results::aggregate(ordered.iter().copied(), &suite_order, plan.len(), &unavailable);
    manifest::write_json_atomic(&opts.out.join("results.json"), &table)?;

    if manifest.simulator.is_null() {
        if let Some(v) = shared.simulator.lock().unwrap().take() {
            manifest.simulator = v;
        }
    }
    let status = match &outcome {
        Ok(false) => "completed",
        Ok(true) => "interrupted",
        Err(_) => "failed",
    };
    manifest.status = status.into();
    manifest.ended_at = Some(manifest::now());
    if let Some(s) = manifest.sessions.last_mut() {
        s.ended_at = manifest.ended_at.clone();
        s.status = status.into();
    }
    manifest.save(&opts.out)?;

    print!("{}", results::render_table(&table));
    println!("run directory: {}", opts.out.display());
    match outcome {
        Err(e) => Err(e),
        Ok(true) => {
            eprintln!("interrupted: finished episodes are in the journal; continue with `fomo-eval run --resume {}`", opts.out.display());
            Ok(RunExit::Interrupted)
        }
        Ok(false) => {
            let errors = all.values().filter(|r| r.outcome == Outcome::Error).count();
            Ok(if errors > 0 { RunExit::CompletedWithErrors(errors) } else { RunExit::Completed })
        }
    }
}

/// Every member's task list, read concurrently (a LIBERO-Plus list takes a few seconds: it checks
/// every instance's assets), with LIBERO-Plus families and difficulty levels filled in; and the
/// classification file the levels came from.
async fn read_catalogs(config: &RunConfig, paths: &Paths) -> Result<(Vec<(Member, Vec<TaskEntry>)>, Option<PathBuf>)> {
    let mut jobs = JoinSet::new();
    for (i, member) in config.suite.members.iter().enumerate() {
        let (paths, member) = (paths.clone(), member.clone());
        jobs.spawn(async move { (i, catalog::suite_tasks(&paths, &member.benchmark, &member.suite).await, member) });
    }
    let mut out: Vec<(usize, Member, catalog::Catalog)> = Vec::new();
    while let Some(done) = jobs.join_next().await {
        let (i, result, member) = done.map_err(|e| anyhow!("reading a task list panicked: {e}"))?;
        out.push((i, member, result?));
    }
    out.sort_by_key(|(i, _, _)| *i);
    let found = out.iter().find_map(|(_, _, c)| c.classification.clone());
    let used = config.classification.clone().or(found).filter(|_| out.iter().any(|(_, m, _)| m.benchmark == "liberoplus"));
    let classification = match &used {
        Some(path) => Some(liberoplus::Classification::load(path).map_err(BadInput::from)?),
        None => None,
    };
    let mut catalogs = Vec::new();
    for (_, member, mut cat) in out {
        if let (Some(c), "liberoplus") = (&classification, member.benchmark.as_str()) {
            c.annotate(&member.suite, &mut cat.tasks).map_err(BadInput::from)?;
        }
        if let Some(spec) = &config.suite.perturbations {
            cat.tasks = crate::perturb::native::expand(&member.suite, &cat.tasks, spec, config.seed);
        }
        catalogs.push((member, cat.tasks));
    }
    Ok((catalogs, used))
}

/// What a reader of the manifest must know about how the protocol was applied.
fn protocol_notes(config: &RunConfig, perturbed: bool, classification: Option<&Path>) -> Vec<String> {
    let mut notes = Vec::new();
    if config.zero_shot {
        notes.push("zero-shot: the policy is evaluated without any adaptation on perturbed (LIBERO-Plus) data".into());
    }
    if config.suite.perturbations.is_some() {
        notes.push("fomo-plus: parameters drawn from (seed, suite, task, family, severity); noise and language applied by the harness, the rest by the worker; realised values in each episode's perturbation.applied".into());
    } else if perturbed {
        notes.push(if config.upstream_prompts {
            "prompts: upstream file-name instructions, suffixes included (--upstream-prompts; reproduces the leaderboard scripts)".into()
        } else {
            "prompts: clean instructions (the base task's LIBERO instruction; the rewritten one for Language instances)".into()
        });
        notes.push("sensor noise: upstream's corruption functions on the agentview image, RNG seeded per (seed, init state, frame)".into());
        notes.push("robot init: a Robot instance's arm starts at its variant's joints, set again after the base init state".into());
        notes.push(match classification {
            Some(p) => format!("difficulty levels from {}", p.display()),
            None => "difficulty levels: none unless a classification file is given (--classification)".into(),
        });
    }
    notes
}

/// llvmpipe renders with one thread per core by default; with several workers that oversubscribes
/// the machine, so the cores are shared out instead (the images do not depend on the thread count:
/// the schedule-independence test runs 1 and 2 workers and compares frame hashes).
fn render_threads(workers: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (cores / workers.max(1)).max(1)
}

fn member_rank(config: &RunConfig, suite: &str) -> usize {
    config.suite.members.iter().position(|m| m.suite == suite).unwrap_or(usize::MAX)
}

async fn join_all(tasks: &mut JoinSet<Result<()>>) -> Result<()> {
    while let Some(r) = tasks.join_next().await {
        r.map_err(|e| anyhow!("worker task failed: {e}"))??;
    }
    Ok(())
}

async fn interrupted() {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).expect("SIGTERM handler");
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
}

async fn worker_loop(
    index: usize,
    launch: WorkerLaunch,
    shared: Arc<Shared>,
    client: PolicyClient,
    settings: Arc<EpisodeSettings>,
    max_retries: u32,
) -> Result<()> {
    let mut generation = 0u32;
    let mut slot: Option<WorkerSlot> = None;
    // The task whose env this worker holds (docs/evaluation.md: the next trial of it is cheapest).
    let mut held: Option<TaskKey> = None;
    loop {
        let Some(plan) = shared.queue.lock().unwrap().next(held.as_ref()) else { break };
        held = Some(dispatch::task_of(&plan));
        let mut attempt = 0u32;
        let record = loop {
            attempt += 1;
            if slot.is_none() {
                shared.status(index, "starting worker");
                let handle = spawn_with_retries(&launch, index, &mut generation, max_retries, &shared).await?;
                shared.simulator.lock().unwrap().get_or_insert_with(|| {
                    let mut v = handle.hello.header.get("versions").cloned().unwrap_or(Value::Null);
                    if let Some(b) = handle.hello.header.get("render_backend") {
                        v["render_backend"] = b.clone();
                    }
                    v
                });
                slot = Some(WorkerSlot::new(handle));
            }
            let current = slot.as_mut().expect("worker slot is filled above");
            let pid = current.handle.pid().unwrap_or(0);
            shared.status(
                index,
                &format!("pid {pid}: {} task {} trial {} (attempt {attempt})", plan.key.suite, plan.key.task_index, plan.key.trial),
            );
            match episode::run(current, &plan, &settings, &client, attempt).await {
                Ok(rec) => break rec,
                Err(fault) => {
                    shared.progress.lock().unwrap().note(&format!(
                        "worker w{index} failed on {} (attempt {attempt} of {}): {fault}",
                        plan.id(),
                        max_retries + 1
                    ));
                    if let Some(dead) = slot.take() {
                        dead.handle.kill().await;
                    }
                    if attempt > max_retries {
                        break EpisodeRecord {
                            error: Some(format!("worker_fault after {attempt} attempts: {fault}")),
                            ..plan.record(Outcome::Error, attempt, format!("w{index}"))
                        };
                    }
                }
            }
        };
        shared.record(record)?;
    }
    shared.status(index, "done");
    if let Some(s) = slot {
        s.handle.shutdown(Duration::from_secs(5)).await;
    }
    Ok(())
}

/// A worker that dies or hangs while starting is started again (it may have been killed, or the
/// machine briefly overloaded); one that cannot start at all, or speaks another protocol, stops the run.
async fn spawn_with_retries(
    launch: &WorkerLaunch,
    index: usize,
    generation: &mut u32,
    max_retries: u32,
    shared: &Shared,
) -> Result<WorkerHandle> {
    let mut tries = 0;
    loop {
        tries += 1;
        let result = WorkerHandle::spawn(launch, index, *generation).await;
        *generation += 1;
        match result {
            Ok(handle) => return Ok(handle),
            Err(e) if e.is_worker_fault() && tries <= max_retries => {
                shared.progress.lock().unwrap().note(&format!("worker w{index} failed to start (try {tries}): {e}"));
            }
            Err(e @ WorkerError::VersionMismatch { .. }) => return Err(anyhow!("{e}")),
            Err(e) => return Err(anyhow!("{e}\n  fix: run `fomo-eval doctor`")),
        }
    }
}

fn prepare_out_dir(out: &Path, resume: bool) -> Result<()> {
    if resume {
        if !out.join("run.json").exists() {
            bail!(BadInput(anyhow!("{} is not a fomo-eval run directory (no run.json)", out.display())));
        }
        return Ok(());
    }
    if out.exists() && std::fs::read_dir(out)?.next().is_some() {
        bail!(BadInput(anyhow!(
            "{} already exists and is not empty; continue it with `--resume {}` or choose another --out",
            out.display(),
            out.display()
        )));
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    Ok(())
}

/// ipc socket paths are limited to ~107 bytes, so they live under /tmp rather than the run
/// directory, in a directory only this user can enter.
fn private_socket_dir() -> Result<PathBuf> {
    let base = std::env::temp_dir().join(format!("fomo-eval-{}", unsafe { libc::getuid() }));
    std::fs::create_dir_all(&base)?;
    std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o700))?;
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    let dir = base.join(format!("{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))?;
    Ok(dir)
}

fn read_init_states(path: &Path) -> Result<Vec<Vec<f64>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read init states {}", path.display()))?;
    let rows: Vec<Vec<f64>> =
        serde_json::from_str(&text).with_context(|| format!("{}: expected a JSON array of state vectors", path.display()))?;
    if rows.is_empty() || rows.iter().any(|r| r.is_empty() || r.iter().any(|v| !v.is_finite())) {
        bail!("{}: init states must be non-empty rows of finite numbers", path.display());
    }
    Ok(rows)
}
