//! One executor per worker: asks the dispatcher for its next episode, keeps a worker process alive
//! for it (starting, replacing after a crash or hang), runs the episode and sends back what
//! happened. It owns nothing of the run: every record goes to the dispatcher as a message.

use std::time::Duration;

use anyhow::{anyhow, Result};
use serde_json::Value;
use tokio::sync::{mpsc, oneshot};

use crate::dispatch::Held;
use crate::episode::{self, EpisodeSettings, WorkerSlot};
use crate::journal::{EpisodeRecord, ErrorClass, Outcome};
use crate::plan::EpisodePlan;
use crate::policy::runtime::PolicyClient;
use crate::reporter::RunEvent;
use crate::worker::{WorkerError, WorkerHandle, WorkerLaunch};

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
pub struct DispatcherLink(mpsc::UnboundedSender<ToDispatcher>);

impl DispatcherLink {
    pub fn new(tx: mpsc::UnboundedSender<ToDispatcher>) -> Self {
        DispatcherLink(tx)
    }

    /// A send fails only when the dispatcher has stopped (interrupt, failure): the executor is
    /// about to be aborted, so there is no one left to tell.
    fn send(&self, msg: ToDispatcher) {
        let _ = self.0.send(msg);
    }

    async fn next(&self, held: Option<Held>) -> Option<EpisodePlan> {
        let (reply, answer) = oneshot::channel();
        self.send(ToDispatcher::Next { held, reply });
        answer.await.ok().flatten()
    }

    pub fn status(&self, worker: usize, status: impl Into<String>) {
        self.send(ToDispatcher::Event(RunEvent::WorkerStatus { worker, status: status.into() }));
    }

    pub fn note(&self, text: impl Into<String>) {
        self.send(ToDispatcher::Event(RunEvent::Note { text: text.into() }));
    }

    fn finished(&self, record: EpisodeRecord) {
        self.send(ToDispatcher::Event(RunEvent::EpisodeFinished { record: Box::new(record) }));
    }
}

/// How every executor of a run works.
#[derive(Clone)]
pub struct ExecutorSettings {
    pub launch: WorkerLaunch,
    pub episodes: std::sync::Arc<EpisodeSettings>,
    pub max_retries: u32,
    /// Set once any worker of this run has completed its handshake: from then on the environment
    /// is known to work, and a failed start is a flaky one.
    pub started: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// A flaky start is tried again after 2, 4, 8, 16, 30 s (then the worker retires): long enough for
/// a briefly overloaded machine to recover, short against a run.
const FLAKY_START_WAITS: [u64; 5] = [2, 4, 8, 16, 30];

pub async fn executor(index: usize, link: DispatcherLink, client: PolicyClient, s: ExecutorSettings) -> Result<()> {
    let mut generation = 0u32;
    let mut slot: Option<WorkerSlot> = None;
    // The task whose env this worker holds (docs/evaluation.md: the next trial of it is cheapest).
    let mut held: Option<Held> = None;
    loop {
        // A worker first, then work: a worker that cannot be started retires holding no episode,
        // so no episode waits on it while the others finish.
        if slot.is_none() {
            match start(&s, index, &mut generation, &link).await? {
                Some(started) => slot = Some(started),
                None => {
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
                match start(&s, index, &mut generation, &link).await? {
                    Some(started) => slot = Some(started),
                    None => {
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
            let pid = current.handle.pid().unwrap_or(0);
            current.status =
                format!("pid {pid}: {} task {} trial {} (attempt {attempt})", plan.key.suite, plan.key.task_index, plan.key.trial);
            link.status(index, current.status.clone());
            match episode::run(current, &plan, &s.episodes, &client, attempt).await {
                Ok(rec) => break rec,
                Err(fault) => {
                    link.note(format!("worker w{index} failed on {} (attempt {attempt} of {}): {fault}", plan.id(), s.max_retries + 1));
                    if let Some(dead) = slot.take() {
                        dead.handle.kill().await;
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
    link.status(index, "done");
    if let Some(s) = slot {
        s.handle.shutdown(Duration::from_secs(5)).await;
    }
    Ok(())
}

/// A started worker in its slot, its simulator announced to the dispatcher; None: it retires.
async fn start(s: &ExecutorSettings, index: usize, generation: &mut u32, link: &DispatcherLink) -> Result<Option<WorkerSlot>> {
    link.status(index, "starting worker");
    let Some(handle) = spawn_with_retries(s, index, generation, link).await? else { return Ok(None) };
    let mut simulator = handle.hello.header.get("versions").cloned().unwrap_or(Value::Null);
    for key in ["render_backend", "gl"] {
        if let Some(v) = handle.hello.header.get(key) {
            simulator[key] = v.clone();
        }
    }
    link.send(ToDispatcher::Hello { simulator });
    Ok(Some(WorkerSlot::new(handle, link.clone(), index)))
}

fn retire(link: &DispatcherLink, index: usize) {
    link.status(index, "retired");
    link.send(ToDispatcher::Retire { why: format!("worker w{index} could not be started again; the run goes on with the other workers") });
}

/// Starting a worker. An environment that cannot start at all (the process exits with an error
/// before any worker of the run has started, or cannot be spawned, or speaks another protocol)
/// stops the run with the worker's own log tail. A flaky start (killed, hung, or any failure once
/// another worker has started) is tried again after a back-off; a worker that still cannot start
/// retires (None) and the run goes on with the others.
async fn spawn_with_retries(
    s: &ExecutorSettings,
    index: usize,
    generation: &mut u32,
    link: &DispatcherLink,
) -> Result<Option<WorkerHandle>> {
    use std::sync::atomic::Ordering;
    let mut tries = 0usize;
    loop {
        tries += 1;
        let result = WorkerHandle::spawn(&s.launch, index, *generation).await;
        *generation += 1;
        let e = match result {
            Ok(handle) => {
                s.started.store(true, Ordering::SeqCst);
                return Ok(Some(handle));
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
        let Some(&wait) = FLAKY_START_WAITS.get(tries - 1) else {
            link.note(format!("worker w{index} failed to start {tries} times, the last: {e}"));
            return Ok(None);
        };
        link.note(format!("worker w{index} failed to start (try {tries}; trying again in {wait} s): {e}"));
        tokio::time::sleep(Duration::from_secs(wait)).await;
    }
}
