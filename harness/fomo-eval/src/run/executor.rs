//! One executor per worker: asks the dispatcher for its next episode, keeps a worker process alive
//! for it (starting, replacing after a crash or hang), runs the episode and sends back what
//! happened. It owns nothing of the run: every record goes to the dispatcher as a message.

use std::time::Duration;

use anyhow::{anyhow, Result};
use serde_json::Value;
use tokio::sync::{mpsc, oneshot};

use crate::dispatch::{self, TaskKey};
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
        held: Option<TaskKey>,
        reply: oneshot::Sender<Option<EpisodePlan>>,
    },
    /// A worker started; what it said about its simulator (versions, render backend).
    Hello {
        simulator: Value,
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

    async fn next(&self, held: Option<TaskKey>) -> Option<EpisodePlan> {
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
}

pub async fn executor(index: usize, link: DispatcherLink, client: PolicyClient, s: ExecutorSettings) -> Result<()> {
    let mut generation = 0u32;
    let mut slot: Option<WorkerSlot> = None;
    // The task whose env this worker holds (docs/evaluation.md: the next trial of it is cheapest).
    let mut held: Option<TaskKey> = None;
    while let Some(plan) = link.next(held.clone()).await {
        held = Some(dispatch::task_of(&plan));
        let mut attempt = 0u32;
        let mut spent = 0.0;
        let record = loop {
            attempt += 1;
            if slot.is_none() {
                link.status(index, "starting worker");
                let handle = spawn_with_retries(&s, index, &mut generation, &link).await?;
                let mut simulator = handle.hello.header.get("versions").cloned().unwrap_or(Value::Null);
                if let Some(b) = handle.hello.header.get("render_backend") {
                    simulator["render_backend"] = b.clone();
                }
                link.send(ToDispatcher::Hello { simulator });
                slot = Some(WorkerSlot::new(handle, link.clone()));
            }
            let current = slot.as_mut().expect("worker slot is filled above");
            let pid = current.handle.pid().unwrap_or(0);
            link.status(
                index,
                format!("pid {pid}: {} task {} trial {} (attempt {attempt})", plan.key.suite, plan.key.task_index, plan.key.trial),
            );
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
    }
    link.status(index, "done");
    if let Some(s) = slot {
        s.handle.shutdown(Duration::from_secs(5)).await;
    }
    Ok(())
}

/// A worker that dies or hangs while starting is started again (it may have been killed, or the
/// machine briefly overloaded); one that cannot start at all, or speaks another protocol, stops the run.
async fn spawn_with_retries(s: &ExecutorSettings, index: usize, generation: &mut u32, link: &DispatcherLink) -> Result<WorkerHandle> {
    let mut tries = 0;
    loop {
        tries += 1;
        let result = WorkerHandle::spawn(&s.launch, index, *generation).await;
        *generation += 1;
        match result {
            Ok(handle) => return Ok(handle),
            Err(e) if e.is_worker_fault() && tries <= s.max_retries => {
                link.note(format!("worker w{index} failed to start (try {tries}): {e}"));
            }
            Err(e @ WorkerError::VersionMismatch { .. }) => return Err(anyhow!("{e}")),
            Err(e) => return Err(anyhow!("{e}\n  fix: run `fomo-eval doctor`")),
        }
    }
}
