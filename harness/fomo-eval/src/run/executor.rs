//! One executor per worker: asks the dispatcher for its next episode, keeps a worker process alive
//! for it (starting, replacing after a crash or hang), runs the episode and sends back what
//! happened. It owns nothing of the run: every record goes to the dispatcher as a message. It
//! reaches its worker only through [`Workers`], so its decisions are unit-tested against a fake.

use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, Result};
use serde_json::Value;
use tokio::sync::{mpsc, oneshot, watch};

use super::workers::Workers;
use crate::dispatch::Held;
use crate::journal::{EpisodeRecord, ErrorClass, Outcome};
use crate::plan::EpisodePlan;
use crate::reporter::{EventSink, RunEvent};
use crate::worker::WorkerError;

/// What an executor sends the dispatcher.
pub enum ToDispatcher {
    /// The executor is free: its next episode (None when nothing is left), preferring the task
    /// whose env it holds.
    Next {
        held: Option<Held>,
        reply: oneshot::Sender<Option<EpisodePlan>>,
    },
    /// A worker started; what it said about its simulator (versions, render backend).
    Hello {
        simulator: Value,
    },
    /// The executor retires: its worker cannot be started again (it holds no episode).
    Retire {
        why: String,
    },
    Event(RunEvent),
}

/// An executor's side of the channel to the dispatcher.
#[derive(Clone)]
pub struct DispatcherLink {
    tx: mpsc::UnboundedSender<ToDispatcher>,
    nothing_left: watch::Receiver<bool>,
}

impl DispatcherLink {
    pub fn new(tx: mpsc::UnboundedSender<ToDispatcher>, nothing_left: watch::Receiver<bool>) -> Self {
        DispatcherLink { tx, nothing_left }
    }

    /// A send fails only when the dispatcher has stopped (interrupt, failure): the executor is
    /// about to be aborted, so there is no one left to tell.
    fn send(&self, msg: ToDispatcher) {
        let _ = self.tx.send(msg);
    }

    /// Every episode has been handed out (the running ones are their executors' to finish).
    fn nothing_left(&self) -> bool {
        *self.nothing_left.borrow()
    }

    /// Waits `wait`; false when nothing was left to hand out by then (it stops waiting at once).
    async fn wait_unless_nothing_left(&self, wait: Duration) -> bool {
        let mut watch = self.nothing_left.clone();
        tokio::select! {
            _ = tokio::time::sleep(wait) => !self.nothing_left(),
            _ = watch.wait_for(|empty| *empty) => false,
        }
    }

    async fn next(&self, held: Option<Held>) -> Option<EpisodePlan> {
        let (reply, answer) = oneshot::channel();
        self.send(ToDispatcher::Next { held, reply });
        answer.await.ok().flatten()
    }

    fn finished(&self, record: EpisodeRecord) {
        self.send(ToDispatcher::Event(RunEvent::EpisodeFinished { record: Box::new(record) }));
    }
}

impl EventSink for DispatcherLink {
    fn event(&self, ev: RunEvent) {
        self.send(ToDispatcher::Event(ev));
    }
}

/// How every executor of a run works.
#[derive(Clone)]
pub struct ExecutorSettings {
    pub max_retries: u32,
    /// Set once any worker of this run has completed its handshake: from then on the environment
    /// is known to work, and a failed start is a flaky one.
    pub started: Arc<std::sync::atomic::AtomicBool>,
    /// The waits before each new try of a flaky start; when they are spent, the worker retires.
    pub start_waits: Vec<Duration>,
}

/// A flaky start is tried again after 2, 4, 8, 16, 30 s (then the worker retires): long enough for
/// a briefly overloaded machine to recover, short against a run.
const FLAKY_START_WAITS: [u64; 5] = [2, 4, 8, 16, 30];

impl ExecutorSettings {
    pub fn new(max_retries: u32) -> Self {
        ExecutorSettings {
            max_retries,
            started: Default::default(),
            start_waits: FLAKY_START_WAITS.iter().map(|&s| Duration::from_secs(s)).collect(),
        }
    }
}

pub async fn executor<W: Workers>(index: usize, link: DispatcherLink, workers: Arc<W>, s: ExecutorSettings) -> Result<()> {
    let workers = &*workers;
    let mut generation = 0u32;
    let mut slot: Option<W::Worker> = None;
    // The task whose env this worker holds (docs/evaluation.md: the next trial of it is cheapest).
    let mut held: Option<Held> = None;
    loop {
        // A worker first, then work: a worker that cannot be started retires holding no episode,
        // so no episode waits on it while the others finish.
        if slot.is_none() {
            match start(workers, &s, index, &mut generation, &link, Need::ForWork).await? {
                Spawned::Worker(started) => slot = Some(started),
                Spawned::NotNeeded => break,
                Spawned::Retire => {
                    retire(&link, index);
                    return Ok(());
                }
            }
        }
        let Some(plan) = link.next(held.clone()).await else { break };
        held = Some(Held::after(&plan));
        let mut attempt = 0u32;
        let mut spent = 0.0;
        let mut cannot_restart = false;
        let record = loop {
            attempt += 1;
            if slot.is_none() {
                match start(workers, &s, index, &mut generation, &link, Need::ForEpisode).await? {
                    Spawned::Worker(started) => slot = Some(started),
                    Spawned::Retire | Spawned::NotNeeded => {
                        cannot_restart = true;
                        break EpisodeRecord {
                            error: Some(format!(
                                "{} after {} attempt(s): the worker could not be started again",
                                ErrorClass::WorkerFault.as_str(),
                                attempt - 1
                            )),
                            wall_s: spent,
                            ..plan.record(Outcome::Error, attempt - 1, format!("w{index}"))
                        };
                    }
                }
            }
            let current = slot.as_mut().expect("worker slot is filled above");
            let status = format!(
                "{}: {} task {} trial {} (attempt {attempt})",
                W::name(current),
                plan.key.suite,
                plan.key.task_index,
                plan.key.trial
            );
            link.status(index, status.clone());
            match workers.run(current, &plan, attempt, status).await {
                Ok(rec) => break rec,
                Err(fault) => {
                    link.note(format!("worker w{index} failed on {} (attempt {attempt} of {}): {fault}", plan.id(), s.max_retries + 1));
                    if let Some(dead) = slot.take() {
                        W::kill(dead).await;
                    }
                    spent += fault.wall_s;
                    if attempt > s.max_retries {
                        // The last attempt's steps, the wall time of all of them.
                        break EpisodeRecord {
                            error: Some(format!("{} after {attempt} attempts: {}", ErrorClass::WorkerFault.as_str(), fault.error)),
                            steps: fault.steps,
                            wall_s: spent,
                            ..plan.record(Outcome::Error, attempt, format!("w{index}"))
                        };
                    }
                }
            }
        };
        link.finished(record);
        if cannot_restart {
            retire(&link, index);
            return Ok(());
        }
    }
    link.status(index, "done".into());
    if let Some(w) = slot {
        W::shutdown(w, Duration::from_secs(5)).await;
    }
    Ok(())
}

/// Why a worker is being started.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Need {
    /// To take work: not needed any more once nothing is left to hand out.
    ForWork,
    /// For the episode this executor holds (a retry).
    ForEpisode,
}

/// How starting a worker ended.
enum Spawned<W> {
    Worker(W),
    /// It cannot be started: the executor retires.
    Retire,
    /// Nothing was left to hand out while it was trying ([`Need::ForWork`] only).
    NotNeeded,
}

fn retire(link: &DispatcherLink, index: usize) {
    link.status(index, "retired".into());
    link.send(ToDispatcher::Retire { why: format!("worker w{index} could not be started again; the run goes on with the other workers") });
}

/// Starts a worker and announces its simulator to the dispatcher. An environment that cannot start at all (the process exits with an error
/// before any worker of the run has started, or cannot be spawned, or speaks another protocol)
/// stops the run with the worker's own log tail. A flaky start (killed, hung, or any failure once
/// another worker has started) is tried again after a back-off; a worker that still cannot start
/// retires and the run goes on with the others. A worker wanted only to take work stops trying
/// as soon as nothing is left to hand out: it never holds up a run whose episodes are all taken.
async fn start<W: Workers>(
    workers: &W,
    s: &ExecutorSettings,
    index: usize,
    generation: &mut u32,
    link: &DispatcherLink,
    need: Need,
) -> Result<Spawned<W::Worker>> {
    use std::sync::atomic::Ordering;
    link.status(index, "starting worker".into());
    let mut tries = 0usize;
    loop {
        if need == Need::ForWork && link.nothing_left() {
            return Ok(Spawned::NotNeeded);
        }
        tries += 1;
        let result = workers.spawn(index, *generation, link).await;
        *generation += 1;
        let e = match result {
            Ok(worker) => {
                s.started.store(true, Ordering::SeqCst);
                link.send(ToDispatcher::Hello { simulator: W::simulator(&worker) });
                return Ok(Spawned::Worker(worker));
            }
            Err(e @ WorkerError::VersionMismatch { .. }) => return Err(anyhow!("{e}")),
            Err(e) if !e.is_worker_fault() => return Err(anyhow!("{e}\n  fix: run `fomo-eval doctor`")),
            Err(e) => e,
        };
        let proven = s.started.load(Ordering::SeqCst);
        if e.exited_by_itself() && !proven {
            // Nothing has started in this run and the process ended by itself: a broken
            // environment would fail the same way, so only a few quick tries.
            if tries as u32 > s.max_retries {
                return Err(anyhow!("{e}\n  no worker of this run could start; fix: run `fomo-eval doctor`"));
            }
            link.note(format!("worker w{index} failed to start (try {tries}): {e}"));
            continue;
        }
        let Some(&wait) = s.start_waits.get(tries - 1) else {
            link.note(format!("worker w{index} failed to start {tries} times, the last: {e}"));
            return Ok(Spawned::Retire);
        };
        link.note(format!("worker w{index} failed to start (try {tries}; trying again in {} s): {e}", wait.as_secs_f64()));
        match need {
            Need::ForWork if !link.wait_unless_nothing_left(wait).await => return Ok(Spawned::NotNeeded),
            Need::ForWork => {}
            Need::ForEpisode => tokio::time::sleep(wait).await,
        }
    }
}
