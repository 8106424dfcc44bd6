//! The runner (dispatcher + executors) against an in-memory fake of the worker processes: each
//! test scripts what the workers do (start, fail to start, fault on an episode, hang) and checks
//! what the run does about it, in milliseconds. The real processes are driven by tests/e2e.rs:
//! a killed, hung or unstartable process is classified into the faults scripted here there.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::dispatcher::{Dispatcher, Stop};
use super::executor::{DispatcherLink, ExecutorSettings};
use super::workers::Workers;
use super::{serve_executors, still_to_run};
use crate::catalog::TaskEntry;
use crate::dispatch::Dispatch;
use crate::episode::WorkerFault;
use crate::journal::{EpisodeRecord, Journal, Outcome};
use crate::plan::{EpisodeKey, EpisodePlan};
use crate::reporter::{MessageFormat, Reporter, RunEvent};
use crate::suite::{Benchmark, Member};
use crate::worker::WorkerError;

/// What a fake worker does with an episode.
#[derive(Clone, Copy)]
enum Act {
    Finish(Outcome),
    /// The worker fails during the episode after this many steps (a crash or a hang).
    Fault(usize),
    /// The episode takes this long, then succeeds.
    Take(Duration),
}

/// What starting a fake worker does.
#[derive(Clone, Copy)]
enum Start {
    Ok,
    /// Killed by a signal before its handshake: a flaky start.
    Killed,
    /// Exited with status 1 by itself: what a broken environment does.
    Exits,
    WrongProtocol,
}

type StartScript = Box<dyn Fn(usize, u32) -> Start + Send + Sync>;
type ActScript = Box<dyn Fn(&str, u32, usize) -> Act + Send + Sync>;

/// In-memory workers. `start(index, generation)` and `act(episode id, attempt, index)` script
/// them; `log` keeps what happened to them, in order.
struct Fake {
    start: StartScript,
    act: ActScript,
    log: Arc<Mutex<Vec<String>>>,
}

struct FakeWorker {
    index: usize,
    generation: u32,
}

impl Fake {
    fn new(start: impl Fn(usize, u32) -> Start + Send + Sync + 'static, act: impl Fn(&str, u32) -> Act + Send + Sync + 'static) -> Self {
        Fake::by_worker(start, move |id, attempt, _| act(id, attempt))
    }

    fn by_worker(
        start: impl Fn(usize, u32) -> Start + Send + Sync + 'static,
        act: impl Fn(&str, u32, usize) -> Act + Send + Sync + 'static,
    ) -> Self {
        Fake { start: Box::new(start), act: Box::new(act), log: Default::default() }
    }

    fn well() -> Self {
        Fake::new(|_, _| Start::Ok, |_, _| Act::Finish(Outcome::Success))
    }

    fn note(&self, line: String) {
        self.log.lock().unwrap().push(line);
    }
}

fn crashed(worker: String, exit_code: Option<i32>) -> WorkerError {
    WorkerError::Crashed { worker, request: "hello".into(), status: format!("{exit_code:?}"), tail: String::new(), exit_code }
}

impl Workers for Fake {
    type Worker = FakeWorker;

    async fn spawn(&self, index: usize, generation: u32, _notes: &DispatcherLink) -> Result<FakeWorker, WorkerError> {
        self.note(format!("spawn w{index}.{generation}"));
        let worker = format!("w{index}");
        match (self.start)(index, generation) {
            Start::Ok => Ok(FakeWorker { index, generation }),
            Start::Killed => Err(crashed(worker, None)),
            Start::Exits => Err(crashed(worker, Some(1))),
            Start::WrongProtocol => Err(WorkerError::VersionMismatch { worker, detail: "worker speaks 9, we speak 1".into() }),
        }
    }

    fn simulator(w: &FakeWorker) -> serde_json::Value {
        serde_json::json!({ "fake": w.index })
    }

    fn name(w: &FakeWorker) -> String {
        format!("fake w{}.{}", w.index, w.generation)
    }

    async fn run(&self, w: &mut FakeWorker, plan: &EpisodePlan, attempt: u32, _status: String) -> Result<EpisodeRecord, WorkerFault> {
        self.note(format!("run {} attempt {attempt} on w{}.{}", plan.id(), w.index, w.generation));
        let worker = format!("w{}", w.index);
        let outcome = match (self.act)(&plan.id(), attempt, w.index) {
            Act::Finish(o) => o,
            Act::Fault(steps) => return Err(WorkerFault { error: crashed(worker, None), steps, wall_s: 1.5 }),
            Act::Take(d) => {
                tokio::time::sleep(d).await;
                Outcome::Success
            }
        };
        Ok(EpisodeRecord { steps: 3, wall_s: 0.5, ..plan.record(outcome, attempt, worker) })
    }

    async fn kill(_w: FakeWorker) {}

    async fn shutdown(_w: FakeWorker, _grace: Duration) {}
}

/// `tasks` tasks of one suite, `trials` trials each, in plan order.
fn plan(tasks: usize, trials: u32) -> Vec<EpisodePlan> {
    let member = Member { benchmark: Benchmark::Libero, suite: "libero_goal".into(), max_steps: 300 };
    let mut out = Vec::new();
    for t in 0..tasks {
        for trial in 0..trials {
            out.push(EpisodePlan {
                key: EpisodeKey { suite: "libero_goal".into(), task_index: t, trial, init_state_index: trial as usize, seed: 7 },
                member: member.clone(),
                task: TaskEntry::new(t, &format!("task_{t}"), "do it", 50),
                max_steps: 300,
                prompt: "do it".into(),
            });
        }
    }
    out
}

/// A run of `plan` through the fake: what it returned, its dispatcher (records, journal), every
/// event the reporter showed, and the journal's lines.
struct Ran {
    stop: anyhow::Result<Stop>,
    dispatcher: Dispatcher,
    events: Vec<RunEvent>,
    journal: Vec<EpisodeRecord>,
    log: Vec<String>,
    _dir: tempfile::TempDir,
}

impl Ran {
    fn notes(&self) -> String {
        let notes = self.events.iter().filter_map(|e| match e {
            RunEvent::Note { text } => Some(text.as_str()),
            _ => None,
        });
        notes.collect::<Vec<_>>().join("\n")
    }

    fn record(&self, id: &str) -> &EpisodeRecord {
        &self.dispatcher.records[id]
    }
}

struct Setup {
    workers: usize,
    settings: ExecutorSettings,
    /// The run is interrupted this long after it starts.
    interrupt_after: Option<Duration>,
}

impl Default for Setup {
    fn default() -> Self {
        let mut settings = ExecutorSettings::new(2);
        settings.start_waits = vec![Duration::from_millis(1), Duration::from_millis(2)];
        Setup { workers: 2, settings, interrupt_after: None }
    }
}

fn journal_lines(path: &std::path::Path) -> Vec<EpisodeRecord> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn run_fake(plan: Vec<EpisodePlan>, fake: Fake, setup: Setup) -> Ran {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episodes.jsonl");
    let (journal, records) = Journal::open(&path).unwrap();
    let events: Arc<Mutex<Vec<RunEvent>>> = Default::default();
    let seen = events.clone();
    let journal_path = path.clone();
    // Every finished episode must already be in the journal when anything shows it.
    let tap = Box::new(move |ev: &RunEvent| {
        if let RunEvent::EpisodeFinished { record } = ev {
            let journaled = journal_lines(&journal_path);
            assert!(journaled.iter().any(|r| r.key() == record.key()), "{} shown before it was journaled", record.key());
        }
        seen.lock().unwrap().push(ev.clone());
    });
    let queue = Dispatch::new(plan.iter().cloned().collect::<VecDeque<_>>());
    let reporter = Reporter::new(MessageFormat::Human, plan.len(), 0, setup.workers).with_tap(tap);
    let mut dispatcher = Dispatcher::new(queue, journal, reporter, records, None);
    let log = fake.log.clone();
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let interrupt = async move {
        match setup.interrupt_after {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    // A runner that hangs fails its test instead of hanging it.
    let serving = serve_executors(&mut dispatcher, fake, setup.workers, setup.settings, interrupt);
    let stop =
        runtime.block_on(async { tokio::time::timeout(Duration::from_secs(60), serving).await }).expect("the run did not end in 60 s");
    let events = std::mem::take(&mut *events.lock().unwrap());
    let log = std::mem::take(&mut *log.lock().unwrap());
    Ran { stop, dispatcher, events, journal: journal_lines(&path), log, _dir: dir }
}

/// The error a run that had to fail stopped with.
fn failed(ran: &Ran) -> String {
    format!("{:#}", ran.stop.as_ref().err().expect("the run must fail"))
}

fn drained(ran: &Ran) {
    match &ran.stop {
        Ok(Stop::Drained) => {}
        Ok(Stop::Interrupted) => panic!("interrupted; notes:\n{}", ran.notes()),
        Err(e) => panic!("{e:#}; notes:\n{}", ran.notes()),
    }
}

#[test]
fn every_episode_is_journaled_once_and_before_anything_shows_it() {
    let ran = run_fake(plan(3, 2), Fake::well(), Setup::default());
    drained(&ran);
    let mut ids: Vec<String> = ran.journal.iter().map(|r| r.key()).collect();
    ids.sort();
    let mut planned: Vec<String> = plan(3, 2).iter().map(|p| p.id()).collect();
    planned.sort();
    assert_eq!(ids, planned);
    assert_eq!(ran.dispatcher.records.len(), 6);
    // The tap checked the order for each of them; the events are the journal's records.
    let shown = ran.events.iter().filter(|e| matches!(e, RunEvent::EpisodeFinished { .. })).count();
    assert_eq!(shown, 6);
    assert!(ran.journal.iter().all(|r| r.attempts == 1 && r.outcome == Outcome::Success));
    // What the first worker to start said about its simulator is the run's.
    assert!(ran.dispatcher.simulator.as_ref().is_some_and(|s| s["fake"].is_u64()), "{:?}", ran.dispatcher.simulator);
    assert_eq!(ran.log.iter().filter(|l| l.starts_with("spawn")).count(), 2, "one start per worker: {:?}", ran.log);
}

#[test]
fn a_fault_is_retried_on_a_fresh_worker_and_only_that_episode_is() {
    let fake = Fake::new(
        |_, _| Start::Ok,
        |id, attempt| if id == "libero_goal/1/0" && attempt == 1 { Act::Fault(4) } else { Act::Finish(Outcome::Failure) },
    );
    let ran = run_fake(plan(2, 2), fake, Setup { workers: 1, ..Setup::default() });
    drained(&ran);
    let retried = ran.record("libero_goal/1/0");
    assert_eq!((retried.attempts, retried.outcome), (2, Outcome::Failure), "a crash is never the episode's outcome");
    assert!(ran.journal.iter().filter(|r| r.key() != "libero_goal/1/0").all(|r| r.attempts == 1));
    assert_eq!(ran.journal.len(), 4);
    let at = ran.log.iter().position(|l| l == "run libero_goal/1/0 attempt 1 on w0.0").unwrap();
    assert_eq!(ran.log[at + 1], "spawn w0.1", "the worker is replaced: {:?}", ran.log);
    assert_eq!(ran.log[at + 2], "run libero_goal/1/0 attempt 2 on w0.1");
    assert!(ran.notes().contains("worker w0 failed on libero_goal/1/0 (attempt 1 of 3)"), "{}", ran.notes());
}

#[test]
fn a_fault_past_the_retries_is_an_error_record_with_the_last_attempts_steps_and_all_the_time() {
    let fake = Fake::new(|_, _| Start::Ok, |id, _| if id == "libero_goal/0/1" { Act::Fault(7) } else { Act::Finish(Outcome::Success) });
    let ran = run_fake(plan(2, 2), fake, Setup::default());
    drained(&ran);
    let r = ran.record("libero_goal/0/1");
    assert_eq!((r.outcome, r.attempts, r.steps), (Outcome::Error, 3, 7));
    assert_eq!(r.wall_s, 4.5, "three attempts of 1.5 s");
    let error = r.error.as_deref().unwrap();
    assert!(error.starts_with("worker_fault after 3 attempts: worker w"), "{error}");
    assert_eq!(ran.journal.len(), 4, "the others ran: {:?}", ran.log);
}

#[test]
fn a_flaky_worker_retires_after_its_back_off_and_the_others_finish_the_run() {
    let fake = Fake::new(|index, _| if index == 1 { Start::Killed } else { Start::Ok }, |_, _| Act::Take(Duration::from_millis(50)));
    let ran = run_fake(plan(3, 2), fake, Setup::default());
    drained(&ran);
    assert_eq!(ran.dispatcher.retired, 1);
    assert!(ran.journal.len() == 6 && ran.journal.iter().all(|r| r.worker == "w0" && r.outcome == Outcome::Success));
    let notes = ran.notes();
    // Two waits configured: tries 1 and 2 wait, the third failure retires it.
    assert!(notes.contains("worker w1 failed to start (try 1; trying again in 0.001 s)"), "{notes}");
    assert!(notes.contains("worker w1 failed to start (try 2; trying again in 0.002 s)"), "{notes}");
    assert!(notes.contains("worker w1 failed to start 3 times"), "{notes}");
    assert!(notes.contains("worker w1 could not be started again; the run goes on with the other workers (1 retired so far)"), "{notes}");
    assert_eq!(ran.log.iter().filter(|l| l.starts_with("spawn w1")).count(), 3);
}

#[test]
fn a_worker_still_trying_to_start_does_not_hold_up_a_run_whose_episodes_are_all_taken() {
    // w1's next try would be in an hour; w0 runs both episodes meanwhile.
    let fake = Fake::new(|index, _| if index == 1 { Start::Killed } else { Start::Ok }, |_, _| Act::Take(Duration::from_millis(50)));
    let mut setup = Setup::default();
    setup.settings.start_waits = vec![Duration::from_secs(3600)];
    let ran = run_fake(plan(1, 2), fake, setup);
    drained(&ran);
    assert_eq!((ran.dispatcher.retired, ran.journal.len()), (0, 2), "{}", ran.notes());
    assert!(!ran.notes().contains("could not be started again"), "{}", ran.notes());
}

#[test]
fn a_broken_environment_stops_the_run_after_a_few_quick_tries() {
    let fake = Fake::new(|_, _| Start::Exits, |_, _| Act::Finish(Outcome::Success));
    let ran = run_fake(plan(2, 1), fake, Setup { workers: 1, ..Setup::default() });
    let e = failed(&ran);
    assert!(e.contains("no worker of this run could start; fix: run `fomo-eval doctor`"), "{e}");
    assert_eq!(ran.log.iter().filter(|l| l.starts_with("spawn")).count(), 3, "max_retries 2: three quick tries");
    assert!(ran.journal.is_empty());
}

#[test]
fn once_a_worker_has_started_an_exiting_start_is_a_flaky_one() {
    // w0 starts; w1 exits by itself at every start but, once w0 has proven the environment,
    // that is a flaky start: w1 retires and the run goes on.
    let fake = Fake::new(|index, _| if index == 1 { Start::Exits } else { Start::Ok }, |_, _| Act::Take(Duration::from_millis(50)));
    let setup = Setup::default();
    setup.settings.started.store(true, std::sync::atomic::Ordering::SeqCst);
    let ran = run_fake(plan(2, 2), fake, setup);
    drained(&ran);
    assert_eq!((ran.dispatcher.retired, ran.journal.len()), (1, 4));
}

#[test]
fn a_worker_speaking_another_protocol_stops_the_run_at_once() {
    let fake = Fake::new(|_, _| Start::WrongProtocol, |_, _| Act::Finish(Outcome::Success));
    let ran = run_fake(plan(1, 1), fake, Setup { workers: 1, ..Setup::default() });
    let e = failed(&ran);
    assert!(e.contains("protocol version mismatch"), "{e}");
    assert_eq!(ran.log, ["spawn w0.0"], "never tried again");
}

#[test]
fn a_worker_that_cannot_be_replaced_errors_its_episode_and_retires() {
    // w0's first process faults on its first episode and no second one starts; w1 is fine.
    let fake = Fake::by_worker(
        |index, generation| if index == 0 && generation > 0 { Start::Killed } else { Start::Ok },
        |_, _, index| if index == 0 { Act::Fault(2) } else { Act::Take(Duration::from_millis(5)) },
    );
    let ran = run_fake(plan(2, 2), fake, Setup::default());
    drained(&ran);
    let errors: Vec<&EpisodeRecord> = ran.journal.iter().filter(|r| r.outcome == Outcome::Error).collect();
    assert_eq!(errors.len(), 1, "{:?}", ran.log);
    let r = errors[0];
    assert_eq!((r.attempts, r.worker.as_str()), (1, "w0"));
    assert!(r.error.as_deref().unwrap().contains("after 1 attempt(s): the worker could not be started again"), "{:?}", r.error);
    assert_eq!(ran.dispatcher.retired, 1);
    assert_eq!(ran.journal.len(), 4);
    assert!(ran.journal.iter().filter(|x| x.key() != r.key()).all(|x| x.worker == "w1"));
}

#[test]
fn when_every_worker_retires_with_work_left_the_run_fails_and_says_what_did_not_run() {
    let fake = Fake::new(|_, generation| if generation > 0 { Start::Killed } else { Start::Ok }, |_, _| Act::Fault(1));
    let ran = run_fake(plan(3, 1), fake, Setup::default());
    let e = failed(&ran);
    assert!(e.contains("every worker failed to start repeatedly (2 retired); 1 episode(s) did not run"), "{e}");
    assert_eq!(ran.journal.len(), 2, "each worker's episode is an error record");
    assert!(ran.journal.iter().all(|r| r.outcome == Outcome::Error));
}

#[test]
fn an_interrupt_stops_the_run_and_episodes_in_flight_are_not_journaled() {
    let fake = Fake::new(
        |_, _| Start::Ok,
        |id, _| if id.starts_with("libero_goal/1/") { Act::Take(Duration::from_secs(3600)) } else { Act::Finish(Outcome::Success) },
    );
    let ran = run_fake(plan(2, 2), fake, Setup { interrupt_after: Some(Duration::from_millis(300)), ..Setup::default() });
    assert!(matches!(ran.stop, Ok(Stop::Interrupted)), "{}", ran.notes());
    let mut ids: Vec<String> = ran.journal.iter().map(|r| r.key()).collect();
    ids.sort();
    assert_eq!(ids, ["libero_goal/0/0", "libero_goal/0/1"], "what finished is journaled, what ran is not");
    assert_eq!(ran.dispatcher.records.len(), 2);
}

#[test]
fn a_resumed_run_runs_what_the_journal_does_not_hold_and_refuses_a_journal_of_another_run() {
    let plan = plan(2, 2);
    let out = std::path::Path::new("/runs/r");
    let journaled = |id: usize, outcome: Outcome| (plan[id].id(), plan[id].record(outcome, 1, "w0".into()));
    let mut done: BTreeMap<String, EpisodeRecord> = [journaled(0, Outcome::Success), journaled(2, Outcome::Error)].into_iter().collect();
    let (left, retried) = still_to_run(&plan, &mut done, false, out).unwrap();
    let left: Vec<String> = left.iter().map(|p| p.id()).collect();
    assert_eq!((left, retried), (vec!["libero_goal/0/1".to_string(), "libero_goal/1/1".into()], 0));

    // --retry-errors: the error runs again (and leaves the records this session starts from).
    let (left, retried) = still_to_run(&plan, &mut done, true, out).unwrap();
    assert_eq!((left.len(), retried, done.len()), (3, 1, 1));

    let mut stray = done.clone();
    let mut other = plan[0].record(Outcome::Success, 1, "w0".into());
    other.task_index = 9;
    stray.insert(other.key(), other);
    let e = still_to_run(&plan, &mut stray, false, out).unwrap_err().to_string();
    assert!(e.contains("/runs/r holds episode libero_goal/9/0, which this run's plan does not contain"), "{e}");

    let mut reseeded = done.clone();
    reseeded.get_mut("libero_goal/0/0").unwrap().seed = 8;
    let e = still_to_run(&plan, &mut reseeded, false, out).unwrap_err().to_string();
    assert!(e.contains("episode libero_goal/0/0 in the journal ran with seed 8, this run's plan has seed 7"), "{e}");
}

/// The protocol a `fomo-eval run ARGS` command line makes.
fn protocol_of(argv: &[&str]) -> crate::plan::RunConfig {
    use clap::Parser;
    let cli = crate::cli::Cli::try_parse_from(["fomo-eval", "run"].iter().chain(argv)).unwrap();
    let crate::cli::Command::Run(args) = cli.command else { unreachable!() };
    let suites = crate::suite::SuiteDir::load(&std::path::Path::new(crate::paths::BUILD_ROOT).join("suites")).unwrap();
    crate::cli::request::RunRequest::from_args(args, &suites, crate::paths::Paths::resolve(None, None)).unwrap().protocol
}

#[test]
fn the_protocol_is_checked_against_the_suite_and_the_policy_before_anything_is_planned() {
    use crate::policy::Policy;
    let mut spec = crate::policy::builtin::ZeroPolicy::new().spec().clone();
    let refused = |argv: &[&str], spec: &fomo_core::policy_spec::PolicySpec| {
        super::check_protocol(&protocol_of(argv), spec).expect_err("must be refused").to_string()
    };
    let e = refused(&["libero-goal", "--zero-shot"], &spec);
    assert!(e.contains("--zero-shot applies to perturbation suites (libero-plus, libero-pro, fomo-plus), not libero-goal"), "{e}");
    let e = refused(&["libero-goal", "--upstream-prompts"], &spec);
    assert!(e.contains("--families, --sample and --upstream-prompts apply to perturbation suites"), "{e}");
    assert!(super::check_protocol(&protocol_of(&["libero-plus", "--zero-shot"]), &spec).is_ok(), "no training data declared");

    spec.training_data = vec!["libero_plus_mixdata".into()];
    let e = refused(&["libero-plus", "--zero-shot"], &spec);
    assert!(e.contains("declares LIBERO-Plus training data"), "{e}");
    assert!(super::check_protocol(&protocol_of(&["libero-plus"]), &spec).is_ok(), "without --zero-shot, any policy runs");
}

#[test]
fn more_workers_than_memory_holds_are_warned_of_with_a_count_that_fits() {
    assert_eq!(super::memory_warning(2, 16.0), None);
    let w = super::memory_warning(8, 10.0).unwrap();
    assert!(w.contains("8 workers need about 21 GiB (2.6 GiB each) and 10.0 GiB is available") && w.contains("(--workers 3 fits)"), "{w}");
    assert!(super::memory_warning(4, 1.0).unwrap().contains("(--workers 1 fits)"));
}
