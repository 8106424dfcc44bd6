//! A run in three steps: `prepare` (policy, catalogues, plan, run directory, manifest), `dispatch`
//! (the dispatcher owns the journal and the reporter and serves one executor per worker; executors
//! send it typed messages and own nothing of the run), `finalize` (results.json, status, table).
//! `episode` runs one episode, `worker` owns the processes, `policy::runtime` batches inference
//! across workers.

mod check;
pub use crate::sequential::UntilDecided;
mod dispatcher;
mod executor;
#[cfg(test)]
mod tests;
mod workers;

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use serde_json::Value;
use tokio::task::JoinSet;

use crate::catalog::{self, TaskEntry};
use crate::dispatch::Dispatch;
use crate::episode::{EpisodeSettings, Timeouts};
use crate::inputs;
use crate::journal::{EpisodeRecord, Journal, Outcome};
use crate::manifest::{self, Machine, Manifest, RunStatus, Session};
use crate::paths::Paths;
use crate::perturb::liberoplus;
use crate::perturb::sensor::{Seeding, SensorNoise};
use crate::plan::{EpisodePlan, RunConfig};
use crate::policies;
use crate::reporter::{MessageFormat, Reporter, RunEvent};
use crate::results;
use crate::rundir::{LockError, RunLock};
use crate::suite::{Benchmark, Member};
use crate::worker::WorkerLaunch;
use crate::BadInput;
use dispatcher::{Dispatcher, Stop};
pub use executor::DispatcherLink;
use executor::ExecutorSettings;

/// What one simulator worker holds at most (LIBERO env, renderer, MuJoCo model), measured.
const WORKER_MEMORY_GIB: f64 = 2.6;

pub struct RunOptions {
    pub out: PathBuf,
    pub connect_timeout: Duration,
    pub request_timeout: Duration,
    pub resume: bool,
    pub workers: usize,
    /// `--device` of an in-process model; None = cpu.
    pub device: Option<fomo_core::compute::Device>,
    pub max_retries: u32,
    pub render_backend: crate::worker::RenderBackend,
    /// `--render-devices`: EGL devices, round-robin over the workers (empty: the default one).
    pub render_devices: Vec<u32>,
    pub tcp: Option<String>,
    pub paths: Paths,
    pub timeouts: Timeouts,
    /// `--message-format`: human output only, or a JSON event stream on stdout as well.
    pub message_format: MessageFormat,
    /// `--retry-errors`: `error` episodes of the journal run again.
    pub retry_errors: bool,
    /// `--strict`: a new run with any deviation from the official protocol is refused.
    pub strict: bool,
    /// `nightly` with `until_decided`: stop when the check against the baseline has decided.
    pub until_decided: Option<UntilDecided>,
}

#[derive(Debug, PartialEq, Eq)]
pub enum RunExit {
    Completed,
    CompletedWithErrors(usize),
    Interrupted,
}

pub async fn execute(config: RunConfig, opts: RunOptions) -> Result<RunExit> {
    // Listening from here: Ctrl-C or SIGTERM while the policy connects or the catalogues are
    // read exits 130 as an interruption later does (the default action would make SIGTERM 143).
    let mut interrupt = Box::pin(dispatcher::interrupted());
    let mut prepared = tokio::select! {
        prepared = prepare(&config, &opts) => prepared?,
        _ = &mut interrupt => {
            eprintln!("interrupted before the first episode ran; nothing was journaled (`--resume DIR` continues a run whose run.json exists)");
            // Not a return: a policy still connecting on a blocking thread would hold the exit.
            std::process::exit(130);
        }
    };
    let stop = dispatch(&mut prepared, &opts, interrupt).await;
    finalize(prepared, stop, &config, &opts)
}

/// A run ready to dispatch: its manifest written with a new session, its journal open.
struct Prepared {
    /// Held until the run's last write (finalize).
    _lock: RunLock,
    /// Where this run's worker sockets go (checked before anything was written).
    socket_base: PathBuf,
    dispatcher: Dispatcher,
    manifest: Manifest,
    plan_len: usize,
    unavailable: Vec<crate::plan::Unavailable>,
    policy: std::sync::Arc<dyn crate::policy::Policy>,
    settings: Arc<EpisodeSettings>,
    workers: usize,
    /// `--retry-errors`: error episodes this session runs again.
    retried: usize,
}

/// Builds the policy, reads the catalogues, checks the protocol against them, plans, opens the run
/// directory and its journal and writes run.json with a new session.
async fn prepare(config: &RunConfig, opts: &RunOptions) -> Result<Prepared> {
    let policy_ref: policies::PolicyRef = config.policy.parse().map_err(BadInput::from)?;
    let policy = build_policy(&policy_ref, config, opts).await?;
    let spec = policy.spec().clone();
    let policy_details = policy.describe();
    let resize = config.effective_resize(spec.resize);
    let init_states = match &config.init_states_file {
        None => None,
        Some(p) => Some(read_init_states(p).map_err(BadInput::from)?),
    };
    let (catalogs, classification) = read_catalogs(config, &opts.paths).await?;
    check_protocol(config, &spec)?;
    let plan = config.plan(&catalogs).map_err(BadInput::from)?;
    let full_plan = crate::shard::plan_text(&config.full_plan(&catalogs).map_err(BadInput::from)?, config.shard.map_or(1, |s| s.count));
    let unavailable = config.unavailable(&catalogs).map_err(BadInput::from)?;

    let deviations: Vec<String> = config.deviations(spec.chunk_len).into_iter().chain(on_training_scenes(&plan, &spec)).collect();
    if opts.strict && !opts.resume && !deviations.is_empty() {
        bail!(BadInput(anyhow!("--strict: this run deviates from the official protocol:\n  {}", deviations.join("\n  "))));
    }
    let socket_base = socket_base()?;
    let lock = prepare_out_dir(&opts.out, opts.resume)?;
    let (journal, mut done) = Journal::open(&opts.out.join("episodes.jsonl"))?;
    let (remaining, retried) = still_to_run(&plan, &mut done, opts.retry_errors, &opts.out)?;
    refuse_what_is_no_longer_computed(config, &remaining, &opts.out)?;

    let inputs = inputs::digests(config, policy_ref.checkpoint_dir()).map_err(BadInput::from)?;
    let mut manifest = if opts.resume {
        resumed_manifest(config, opts, inputs, &full_plan, plan.len())?
    } else {
        Manifest {
            fomo_eval_version: crate::VERSION.into(),
            git_revision: crate::GIT_REVISION.into(),
            deviations,
            policy: spec.clone(),
            policy_details,
            resize,
            config: config.clone(),
            render_backend: opts.render_backend.to_string(),
            simulator: Value::Null,
            machine: Machine::detect(),
            started_at: manifest::now(),
            ended_at: None,
            status: RunStatus::Running,
            sessions: Vec::new(),
            protocol_notes: protocol_notes(config, classification.as_deref()),
            unavailable: unavailable.clone(),
            inputs,
            plan: Some(plan_digest(config, &full_plan, plan.len())),
            merged: None,
            config_sha256: None,
            sequential: None,
        }
    };
    manifest::write_atomic(&opts.out.join(crate::shard::PLAN_FILE), full_plan.as_bytes())?;
    let workers = opts.workers.min(remaining.len()).max(1);
    manifest.sessions.push(session(config, opts, workers, retried));
    manifest.save(&opts.out)?;

    let mut reporter = Reporter::new(opts.message_format, plan.len(), done.len(), workers);
    reporter.seed_counts(done.values());
    reporter.event(&RunEvent::RunStarted {
        run_dir: opts.out.display().to_string(),
        planned: plan.len(),
        already_finished: done.len(),
        workers,
    });
    announce(&mut reporter, &manifest, &unavailable, done.len(), plan.len(), retried, &journal);
    if let Some(line) = Machine::memory_available_gib().and_then(|gib| memory_warning(workers, gib)) {
        reporter.note(line);
    }
    let settings = Arc::new(episode_settings(config, opts, &spec, resize, init_states));
    if let Some(r) = &settings.recording {
        let stale = r.clean_partials()?;
        if stale > 0 {
            reporter.note(format!("removed {stale} partial recording(s) of episodes that did not finish"));
        }
    }
    let (queue, check) = queue(config, opts, remaining, plan.len(), &mut reporter)?;
    let dispatcher = Dispatcher::new(queue, journal, reporter, done, check);
    Ok(Prepared { _lock: lock, socket_base, dispatcher, manifest, plan_len: plan.len(), unavailable, policy, settings, workers, retried })
}

/// The run's policy, built off the async threads (remote clients connect here, blocking).
async fn build_policy(policy: &policies::PolicyRef, config: &RunConfig, opts: &RunOptions) -> Result<Arc<dyn crate::policy::Policy>> {
    let (policy, config_file, workers) = (policy.clone(), config.policy_config.clone(), opts.workers);
    let dtype = config.policy_dtype.as_deref().map(str::parse).transpose().map_err(|e: String| BadInput(anyhow!("--dtype: {e}")))?;
    let device = opts.device;
    let (connect_timeout, request_timeout) = (opts.connect_timeout, opts.request_timeout);
    let policy = tokio::task::spawn_blocking(move || {
        let popts = policies::PolicyOptions {
            workers,
            config: config_file.as_deref(),
            connect_timeout,
            request_timeout,
            device,
            dtype,
            log_stages: false,
        };
        policies::from_ref(&policy, &popts)
    })
    .await
    .map_err(|e| anyhow!("policy set-up panicked: {e}"))?
    .map_err(BadInput::from)?;
    Ok(policy)
}

/// The run's protocol checked against its suite and policy before anything is planned: zero-shot
/// suites refuse a policy trained on their benchmark's data, and the perturbation-only options
/// apply to perturbation suites only.
fn check_protocol(config: &RunConfig, spec: &fomo_core::policy_spec::PolicySpec) -> Result<()> {
    let perturbed = config.suite.perturbations.is_some() || config.suite.members.iter().any(|m| m.benchmark.is_perturbed());
    if config.zero_shot {
        if !perturbed {
            bail!(BadInput(anyhow!(
                "--zero-shot applies to perturbation suites (libero-plus, libero-pro, fomo-plus), not {}",
                config.suite.name
            )));
        }
        // fomo-plus is measured against LIBERO-Plus-trained policies as LIBERO-Plus is.
        if config.suite.members.iter().any(|m| m.benchmark != Benchmark::Liberopro) {
            crate::perturb::check_zero_shot("LIBERO-Plus", &spec.name, &spec.training_data).map_err(BadInput::from)?;
        }
        if config.suite.members.iter().any(|m| m.benchmark == Benchmark::Liberopro) {
            crate::perturb::check_zero_shot("LIBERO-PRO", &spec.name, &spec.training_data).map_err(BadInput::from)?;
        }
    }
    if !perturbed && (config.families.is_some() || config.sample.is_some() || config.upstream_prompts) {
        bail!(BadInput(anyhow!(
            "--families, --sample and --upstream-prompts apply to perturbation suites (libero-plus, libero-pro, fomo-plus), not {}",
            config.suite.name
        )));
    }
    Ok(())
}

/// run.json of the run being resumed, checked against this session: the same configuration,
/// input files and plan (each refused naming what changed), its status running again.
fn resumed_manifest(
    config: &RunConfig,
    opts: &RunOptions,
    inputs: BTreeMap<String, inputs::InputFile>,
    full_plan: &str,
    planned: usize,
) -> Result<Manifest> {
    let mut m = Manifest::load(&opts.out)?;
    let changed = m.config.differences(config);
    if !changed.is_empty() {
        let keys: Vec<&str> = changed.iter().map(|(k, _, _)| k.as_str()).collect();
        bail!(BadInput(anyhow!("the configuration differs from the one stored in {}/run.json: {}", opts.out.display(), keys.join(", "))));
    }
    let changed = inputs::changed(&m.inputs, &inputs);
    // A run.json written before inputs were pinned has none to compare: they are pinned now.
    if !m.inputs.is_empty() && !changed.is_empty() {
        bail!(BadInput(anyhow!(
            "the input files of {} changed since the run started; restore them or start a new run:\n  {}",
            opts.out.display(),
            changed.join("\n  ")
        )));
    }
    m.inputs = inputs;
    let now = plan_digest(config, full_plan, planned);
    // A run.json written before plans were pinned has no digest: it is pinned now.
    if let Some(was) = m.plan.as_ref().filter(|was| was.full_sha256 != now.full_sha256) {
        bail!(BadInput(anyhow!(
            "the plan of {} changed since the run started (the suite's task catalogue differs on this machine: \
         plan digest {}, now {}); resume it where it was started, or start a new run",
            opts.out.display(),
            &was.full_sha256[..12],
            &now.full_sha256[..12]
        )));
    }
    m.plan = Some(now);
    m.status = RunStatus::Running;
    m.ended_at = None;
    Ok(m)
}

/// This session as run.json records it.
fn session(config: &RunConfig, opts: &RunOptions, workers: usize, retried: usize) -> Session {
    Session {
        started_at: manifest::now(),
        workers,
        workers_asked: Some(opts.workers),
        retried_errors: (retried > 0).then_some(retried),
        shard: config.shard.map(|s| s.index),
        device: opts.device.map(|d| d.to_string()),
        render_threads: std::env::var("LP_NUM_THREADS").unwrap_or_else(|_| render_threads(workers).to_string()),
        render_devices: (!opts.render_devices.is_empty()).then(|| opts.render_devices.clone()),
        ended_at: None,
        status: RunStatus::Running,
    }
}

/// What every episode of this run shares.
fn episode_settings(
    config: &RunConfig,
    opts: &RunOptions,
    spec: &fomo_core::policy_spec::PolicySpec,
    resize: crate::image::ResizeMethod,
    init_states: Option<Vec<Vec<f64>>>,
) -> EpisodeSettings {
    EpisodeSettings {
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
            .map(|c| crate::recording::Recording::new(c, &opts.out, config.replan_every.unwrap_or(spec.chunk_len))),
        policy_name: spec.name.clone(),
        demos: config.demos.as_ref().map(|d| d.parts_dir()),
        drawn_scenes: config.demos.as_ref().is_some_and(|d| d.scenes == fomo_core::outputs::Scenes::Drawn),
        reset_schedule: config.reset_schedule,
    }
}

/// A warning when `workers` workers need more memory than is `available` (GiB).
fn memory_warning(workers: usize, available: f64) -> Option<String> {
    let need = workers as f64 * WORKER_MEMORY_GIB;
    (need > available).then(|| {
        format!(
            "warning: {workers} workers need about {need:.0} GiB ({WORKER_MEMORY_GIB} GiB each) and {available:.1} GiB is available; \
             expect swapping or the OOM killer (--workers {} fits)",
            ((available / WORKER_MEMORY_GIB).floor() as usize).max(1)
        )
    })
}

/// What a reader of the log must know before the first episode: the manifest's warnings, what
/// cannot run here, what this session resumes or retries, what opening the journal found.
fn announce(
    reporter: &mut Reporter,
    manifest: &Manifest,
    unavailable: &[crate::plan::Unavailable],
    already: usize,
    planned: usize,
    retried: usize,
    journal: &Journal,
) {
    for w in manifest.warnings() {
        reporter.note(format!("WARNING: {w}"));
    }
    if let Some(line) = unavailable_line(unavailable) {
        reporter.note(line);
    }
    if already > 0 {
        reporter.note(format!("resuming: {already} of {planned} episodes already finished"));
    }
    if retried > 0 {
        reporter.note(format!("--retry-errors: running again {retried} episode(s) that ended in an error"));
    }
    if let Some(cut) = journal.cut() {
        reporter.note(format!("warning: {cut}"));
    }
    if let Some(conflicts) = journal.conflicts() {
        reporter.note(format!("warning: {conflicts}"));
    }
}

/// The episodes to hand out: all at once, or (`nightly` with `until_decided`) in rounds with the
/// check that looks after each. A resumed run has no check: it runs what is left, as any run.
fn queue(
    config: &RunConfig,
    opts: &RunOptions,
    remaining: VecDeque<EpisodePlan>,
    planned: usize,
    reporter: &mut Reporter,
) -> Result<(Dispatch, Option<check::Checker>)> {
    // A resumed run has no check: it runs what is left, as any run.
    let check = match (&opts.until_decided, opts.resume) {
        (Some(asked), false) => Some(check::Checker::new(asked.clone(), config.trials, planned).map_err(BadInput::from)?),
        _ => None,
    };
    let queue = match &check {
        Some(c) => {
            reporter.note(format!(
                "checking against the accepted baseline after each of {} rounds of trials; the run stops when the check has decided",
                c.planned_looks()
            ));
            Dispatch::in_rounds(remaining, |p| c.round(p))
        }
        None => Dispatch::new(remaining),
    };
    Ok((queue, check))
}

/// Starts one executor per worker and serves them until the plan is done, one fails, or the run is
/// interrupted. Aborting an executor drops its WorkerHandle, which kills its process
/// (kill_on_drop); in-flight episodes are simply not journaled and run again on --resume.
async fn dispatch(p: &mut Prepared, opts: &RunOptions, interrupt: impl std::future::Future<Output = ()>) -> Result<Stop> {
    if p.dispatcher.queue.is_empty() {
        return Ok(Stop::Drained);
    }
    let sock_dir = private_socket_dir(&p.socket_base)?;
    let launch = WorkerLaunch {
        paths: opts.paths.clone(),
        sock_dir: sock_dir.clone(),
        log_dir: opts.out.join("workers"),
        render_backend: opts.render_backend,
        render_devices: opts.render_devices.clone(),
        tcp: opts.tcp.clone(),
        startup_timeout: Duration::from_secs(180),
        render_threads: render_threads(p.workers),
    };
    let simulators = workers::Simulators { launch, episodes: p.settings.clone(), client: crate::policy::runtime::start(p.policy.clone()) };
    let stop = serve_executors(&mut p.dispatcher, simulators, p.workers, ExecutorSettings::new(opts.max_retries), interrupt).await;
    let _ = std::fs::remove_dir_all(&sock_dir);
    stop
}

/// One executor per worker, served by the dispatcher until the work is done, one fails, or
/// `interrupt` fires; then every executor is aborted (dropping a worker kills its process).
async fn serve_executors<W: workers::Workers>(
    dispatcher: &mut Dispatcher,
    workers: W,
    count: usize,
    settings: ExecutorSettings,
    interrupt: impl std::future::Future<Output = ()>,
) -> Result<Stop> {
    let workers = Arc::new(workers);
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let mut executors = JoinSet::new();
    for index in 0..count {
        let link = DispatcherLink::new(tx.clone(), dispatcher.nothing_left());
        executors.spawn(executor::executor(index, link, workers.clone(), settings.clone()));
    }
    // The executors hold the only senders (and the real workers' policy client): when they are all
    // gone, so is the channel and the policy's runtime.
    drop((tx, workers));
    let stop = dispatcher.serve(&mut rx, &mut executors, interrupt).await;
    executors.abort_all();
    while executors.join_next().await.is_some() {}
    stop
}

/// What this session runs: the planned episodes the journal does not hold (`done`, from which
/// `--retry-errors` first takes the `error` records), in plan order, and how many errors it took.
/// A journal holding an episode this plan lacks, or one run with another seed, is not this run's.
fn still_to_run(
    plan: &[EpisodePlan],
    done: &mut BTreeMap<String, EpisodeRecord>,
    retry_errors: bool,
    out: &Path,
) -> Result<(VecDeque<EpisodePlan>, usize)> {
    let retried = if retry_errors {
        let errors: Vec<String> = done.iter().filter(|(_, r)| r.outcome == Outcome::Error).map(|(k, _)| k.clone()).collect();
        errors.iter().for_each(|k| drop(done.remove(k)));
        errors.len()
    } else {
        0
    };
    // Each planned episode's seed, by id: a journal record must be of one of them, with its seed.
    let planned_seed: BTreeMap<String, u64> = plan.iter().map(|p| (p.id(), p.key.seed)).collect();
    if let Some(stray) = done.keys().find(|k| !planned_seed.contains_key(*k)) {
        bail!(BadInput(anyhow!("{} holds episode {stray}, which this run's plan does not contain", out.display())));
    }
    // A journal record of another seed (a journal copied from another run, say) is not this run's.
    if let Some((id, r)) = done.iter().find(|(id, r)| planned_seed.get(*id).is_some_and(|s| *s != r.seed)) {
        bail!(BadInput(anyhow!(
            "{}: episode {id} in the journal ran with seed {}, this run's plan has seed {}: the journal is not this run's",
            out.display(),
            r.seed,
            planned_seed[id]
        )));
    }
    let remaining: VecDeque<EpisodePlan> = plan.iter().filter(|p| !done.contains_key(&p.id())).cloned().collect();
    Ok((remaining, retried))
}

/// Writes results.json from the journal's records and the manifest's status, prints the table.
fn finalize(p: Prepared, stop: Result<Stop>, config: &RunConfig, opts: &RunOptions) -> Result<RunExit> {
    // The lock is released when this returns, after the last write.
    let Prepared { _lock, mut dispatcher, mut manifest, plan_len, unavailable, retried, .. } = p;
    if let (Some(c), Ok(Stop::Drained)) = (dispatcher.check.as_mut(), &stop) {
        // The last round's look, when no earlier one decided: every planned episode has run.
        if !c.decided() {
            let (line, _) = c.look(&dispatcher.records);
            dispatcher.reporter.note(line);
        }
        manifest.sequential = Some(c.outcome(dispatcher.records.len()));
    }
    dispatcher.reporter.finish();
    let ordered: Vec<&EpisodeRecord> = {
        let mut v: Vec<&EpisodeRecord> = dispatcher.records.values().collect();
        v.sort_by_key(|r| (member_rank(config, &r.suite), r.task_index, r.trial));
        v
    };
    let suite_order: Vec<String> = config.suite.members.iter().map(|m| m.suite.clone()).collect();
    let table = results::aggregate(ordered.iter().copied(), &suite_order, plan_len, &unavailable);
    // Every write is tried even when one fails (a full disk may still take a small file), and the
    // first failure is the one reported: that of the journal, if it was the journal.
    let (stop, mut failure) = match stop {
        Ok(s) => (s, None),
        Err(e) => (Stop::Drained, Some(e)),
    };
    if let Err(e) = manifest::write_json_atomic(&opts.out.join("results.json"), &table) {
        failure.get_or_insert(e);
    }
    if let Err(e) = manifest::write_json_atomic(&opts.out.join(results::CostFile::FILE), &results::CostFile::of(&table)) {
        failure.get_or_insert(e);
    }
    if manifest.simulator.is_null() {
        if let Some(v) = dispatcher.simulator.take() {
            manifest.simulator = v;
        }
    }
    // This session's check stopped it (a resume runs the rest of the plan without one, and ends
    // `completed`; run.json keeps the night's check).
    let stopped_early = dispatcher.check.is_some() && manifest.sequential.as_ref().is_some_and(|c| c.episodes_saved > 0);
    let status = match (&failure, &stop) {
        (Some(_), _) => RunStatus::Failed,
        (None, Stop::Drained) if stopped_early => RunStatus::Decided,
        (None, Stop::Drained) => RunStatus::Completed,
        (None, Stop::Interrupted) => RunStatus::Interrupted,
    };
    manifest.status = status;
    manifest.ended_at = Some(manifest::now());
    if let Some(s) = manifest.sessions.last_mut() {
        s.ended_at = manifest.ended_at.clone();
        s.status = status;
    }
    if let Err(e) = manifest.save(&opts.out) {
        failure.get_or_insert(e);
    }
    let errors = dispatcher.records.values().filter(|r| r.outcome == Outcome::Error).count();
    dispatcher.reporter.event(&RunEvent::RunFinished { status, finished: dispatcher.records.len(), planned: plan_len, errors });

    dispatcher.reporter.print(&results::render_table(&table));
    dispatcher.reporter.print(&under_the_table(&manifest));
    if retried > 0 {
        dispatcher.reporter.print(&format!("{retried} episode(s) that had ended in an error were run again (--retry-errors)\n"));
    }
    dispatcher.reporter.print(&format!("run directory: {}\n", opts.out.display()));
    if let Some(e) = failure {
        eprintln!(
            "the run stopped: finished episodes are in the journal; fix the cause below, then `fomo-eval run --resume {}`",
            opts.out.display()
        );
        return Err(e);
    }
    match stop {
        Stop::Interrupted => {
            eprintln!("interrupted: finished episodes are in the journal; continue with `fomo-eval run --resume {}`", opts.out.display());
            Ok(RunExit::Interrupted)
        }
        Stop::Drained => Ok(if errors > 0 { RunExit::CompletedWithErrors(errors) } else { RunExit::Completed }),
    }
}

/// The selected instances that cannot run here, announced before the run (the table shows them
/// too, at the end): how many, by family.
fn unavailable_line(unavailable: &[crate::plan::Unavailable]) -> Option<String> {
    if unavailable.is_empty() {
        return None;
    }
    let mut by_family: BTreeMap<&str, usize> = BTreeMap::new();
    for u in unavailable {
        *by_family.entry(u.family.map_or("-", |f| f.label())).or_default() += 1;
    }
    let parts: Vec<String> = by_family.iter().map(|(f, n)| format!("{n} {f}")).collect();
    Some(format!(
        "{} selected instance(s) cannot run here, their assets are not installed ({}): never run, never counted as failures; \
         listed with the missing files in run.json `unavailable`",
        unavailable.len(),
        parts.join(", ")
    ))
}

/// What the table does not say: the warnings a reader must see with its numbers, and the run's
/// deviations from the official protocol (a smoke run's table otherwise reads like an official one).
fn under_the_table(m: &Manifest) -> String {
    let mut s: String = m.warnings().iter().map(|w| format!("WARNING: {w}\n")).collect();
    if !m.deviations.is_empty() {
        s.push_str(&format!("deviations from the official protocol: {}\n", m.deviations.join("; ")));
    }
    s
}

/// Every member's task list, read concurrently (a LIBERO-Plus list takes a few seconds: it checks
/// every instance's assets), with LIBERO-Plus families and difficulty levels filled in; and the
/// classification file the levels came from.
async fn read_catalogs(config: &RunConfig, paths: &Paths) -> Result<(Vec<(Member, Vec<TaskEntry>)>, Option<PathBuf>)> {
    let mut jobs = JoinSet::new();
    for (i, member) in config.suite.members.iter().enumerate() {
        let (paths, member) = (paths.clone(), member.clone());
        jobs.spawn(async move { (i, crate::worker::catalog::suite_tasks(&paths, member.benchmark, &member.suite).await, member) });
    }
    let mut out: Vec<(usize, Member, catalog::Catalog)> = Vec::new();
    while let Some(done) = jobs.join_next().await {
        let (i, result, member) = done.map_err(|e| anyhow!("reading a task list panicked: {e}"))?;
        out.push((i, member, result?));
    }
    out.sort_by_key(|(i, _, _)| *i);
    let found = out.iter().find_map(|(_, _, c)| c.classification.clone());
    let used = config.classification.clone().or(found).filter(|_| out.iter().any(|(_, m, _)| m.benchmark == Benchmark::Liberoplus));
    let classification = match &used {
        Some(path) => Some(liberoplus::Classification::load(path).map_err(BadInput::from)?),
        None => None,
    };
    let mut catalogs = Vec::new();
    for (_, member, mut cat) in out {
        if let (Some(c), Benchmark::Liberoplus) = (&classification, member.benchmark) {
            c.annotate(&member.suite, &mut cat.tasks).map_err(BadInput::from)?;
        }
        if let Some(spec) = &config.suite.perturbations {
            cat.tasks = crate::perturb::native::expand(&member.suite, &cat.tasks, spec, config.seed);
        }
        catalogs.push((member, cat.tasks));
    }
    Ok((catalogs, used))
}

fn plan_digest(config: &RunConfig, full_plan: &str, episodes: usize) -> crate::shard::PlanDigest {
    crate::shard::PlanDigest {
        full_episodes: full_plan.lines().filter(|l| !l.starts_with('#')).count(),
        full_sha256: crate::shard::sha256_hex(full_plan.as_bytes()),
        config_sha256: crate::shard::config_digest(config),
        shard: config.shard,
        episodes,
    }
}

/// What a reader of the manifest must know about how the protocol was applied.
fn protocol_notes(config: &RunConfig, classification: Option<&Path>) -> Vec<String> {
    let mut notes = Vec::new();
    let has = |b: Benchmark| config.suite.members.iter().any(|m| m.benchmark == b);
    if config.zero_shot {
        let data = if has(Benchmark::Liberopro) { "LIBERO-PRO" } else { "LIBERO-Plus" };
        notes.push(format!("zero-shot: the policy is evaluated without any adaptation on perturbed ({data}) data"));
    }
    if has(Benchmark::Liberopro) {
        notes.push(if config.upstream_prompts {
            "prompts: upstream file-name instructions (--upstream-prompts; what LIBERO-PRO's scripts send: the base task's, whatever the folder changed)".into()
        } else {
            "prompts: each folder's BDDL instruction where it differs from the base task's (Semantic, Task), else the base task's LIBERO instruction".into()
        });
        notes.push(
            "files: BDDL and init states of each instance's own LIBERO-PRO folder, 50 trials over its 50 init states as LIBERO".into(),
        );
    }
    if config.suite.perturbations.is_some() {
        notes.push("fomo-plus: parameters drawn from (seed, suite, task, family, severity); noise and language applied by the harness (noise on each camera's image as rendered, seeded per instance, trial, camera and policy step: frame_stream), the rest by the worker; realised values in each episode's perturbation.applied".into());
    } else if has(Benchmark::Liberoplus) {
        notes.push(if config.upstream_prompts {
            "prompts: upstream file-name instructions, suffixes included (--upstream-prompts; reproduces the leaderboard scripts)".into()
        } else {
            "prompts: clean instructions (the base task's LIBERO instruction; the rewritten one for Language instances)".into()
        });
        notes.push("sensor noise: upstream's corruption functions on the agentview image as rendered, numpy's RNG seeded per (instance, seed, trial, policy step): frame_stream".into());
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

/// Creates (or checks) the run directory and takes its writer lock, so that two processes never
/// write one run: the emptiness check of a new run happens under the lock, not before it.
fn prepare_out_dir(out: &Path, resume: bool) -> Result<RunLock> {
    if out.exists() && !out.is_dir() {
        bail!(BadInput(anyhow!("--out {} is a file, not a directory", out.display())));
    }
    if resume {
        if !out.join("run.json").exists() {
            bail!(BadInput(anyhow!("{} is not a fomo-eval run directory (no run.json)", out.display())));
        }
    } else {
        // Checked before and again under the lock: a refused --out gets no lock file.
        if holds_other_files(out)? {
            bail!(not_empty(out));
        }
        std::fs::create_dir_all(out).map_err(|e| BadInput(anyhow!("cannot create the run directory {}: {e}", out.display())))?;
    }
    let lock = match RunLock::acquire(out) {
        Ok(lock) => lock,
        Err(LockError::Held { pid }) => bail!(BadInput(anyhow!(
            "{} is being written by {}; wait for it to finish or stop it, then --resume",
            out.display(),
            LockError::holder(pid)
        ))),
        Err(LockError::Io(e)) => bail!("cannot lock {}: {e}", out.join(RunLock::FILE).display()),
    };
    if !resume && holds_other_files(out)? {
        bail!(not_empty(out));
    }
    Ok(lock)
}

fn holds_other_files(dir: &Path) -> Result<bool> {
    if !dir.exists() {
        return Ok(false);
    }
    Ok(std::fs::read_dir(dir)?.filter_map(|e| e.ok()).any(|e| e.file_name() != RunLock::FILE))
}

fn not_empty(out: &Path) -> BadInput {
    BadInput(anyhow!(
        "{} already exists and is not empty; continue it with `--resume {}` or choose another --out",
        out.display(),
        out.display()
    ))
}

/// ipc socket paths are limited to ~107 bytes, so they live under the temp directory rather than
/// the run directory: `TMPDIR/fomo-eval-UID/PID-NANOS`. The per-user base must be a real directory
/// of this user with no group/other access (never a symlink another user planted); the per-run one
/// is created with mkdir 0700 and must not exist yet. Per-run directories of dead processes (a
/// SIGKILLed run) are removed here.
fn socket_base() -> Result<PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    let uid = unsafe { libc::getuid() };
    let base = std::env::temp_dir().join(format!("fomo-eval-{uid}"));
    match std::fs::DirBuilder::new().mode(0o700).create(&base) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => bail!("cannot create the socket directory {}: {e}", base.display()),
    }
    let meta = std::fs::symlink_metadata(&base)?;
    if meta.file_type().is_symlink() || !meta.is_dir() {
        bail!("refusing the socket directory {}: it is not a directory (a symlink or a file); remove it", base.display());
    }
    if meta.uid() != uid || meta.mode() & 0o077 != 0 {
        bail!(
            "refusing the socket directory {}: owned by uid {} with mode {:o}, it must be yours (uid {uid}) with mode 700; remove it",
            base.display(),
            meta.uid(),
            meta.mode() & 0o777
        );
    }
    remove_stale_socket_dirs(&base);
    Ok(base)
}

/// This run's socket directory under the checked base.
fn private_socket_dir(base: &Path) -> Result<PathBuf> {
    use std::os::unix::fs::DirBuilderExt;
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    let dir = base.join(format!("{}-{nanos}", std::process::id()));
    std::fs::DirBuilder::new().mode(0o700).create(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}

/// `PID-NANOS` directories whose process is gone.
fn remove_stale_socket_dirs(base: &Path) {
    let Ok(entries) = std::fs::read_dir(base) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name.split_once('-').and_then(|(p, _)| p.parse::<i32>().ok()) else { continue };
        // kill(pid, 0) fails with ESRCH only when no such process exists.
        let dead = unsafe { libc::kill(pid, 0) } != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH);
        if dead && pid != std::process::id() as i32 {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// A deviation when episodes start from scenes the policy was trained on (its `training_scenes`):
/// their success measures memory of those scenes, not the policy on the protocol's.
fn on_training_scenes(plan: &[EpisodePlan], spec: &fomo_core::policy_spec::PolicySpec) -> Option<String> {
    let seen = |p: &&EpisodePlan| spec.training_scenes.iter().any(|s| s.holds(&p.key.suite, &p.task.name, p.key.init_state_index));
    let n = plan.iter().filter(seen).count();
    (n > 0)
        .then(|| format!("{n} of {} episodes start from official init states the policy was trained on (its training_scenes)", plan.len()))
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

/// Refuses to resume a run whose remaining episodes this version would make another way than the
/// run's finished ones were made: sensor noise seeded otherwise (docs/perturbations.md), Robot
/// instances started otherwise (docs/liberoplus.md). A finished episode is never redone.
fn refuse_what_is_no_longer_computed(config: &RunConfig, remaining: &VecDeque<EpisodePlan>, out: &Path) -> Result<()> {
    let refuse = |what: &str, recorded: &str, doc: &str, p: &EpisodePlan| {
        Err(BadInput(anyhow!(
            "{} was started by an earlier fomo-eval that {what} another way (`{recorded}`, {doc}), which this version \
             no longer computes, and episode {} still to run is one of them: finish the run with the fomo-eval that \
             started it, or start a new run",
            out.display(),
            p.id()
        ))
        .into())
    };
    if config.sensor_noise != Seeding::FrameStream {
        let noisy = |p: &&EpisodePlan| SensorNoise::of(&p.key.suite, &p.task, p.key.seed, p.key.trial).is_some();
        if let Some(p) = remaining.iter().find(noisy) {
            return refuse("seeded sensor noise", config.sensor_noise.as_str(), "docs/perturbations.md", p);
        }
    }
    if config.robot_start != liberoplus::RobotStart::PublishedLoop {
        let robot = |p: &&EpisodePlan| p.task.family == Some(crate::perturb::Family::Robot) && liberoplus::robot_variant(&p.task.name) != 0;
        if let Some(p) = remaining.iter().find(robot) {
            return refuse("started LIBERO-Plus Robot instances", config.robot_start.as_str(), "docs/liberoplus.md", p);
        }
    }
    Ok(())
}
