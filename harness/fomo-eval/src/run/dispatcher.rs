//! The dispatcher owns a run's state while it runs: the pending episodes (`Dispatch`), the
//! journal, the records, the reporter. Executors only send it messages; it answers their requests
//! for work, journals each finished episode before anyone else sees it, and stops on Ctrl-C /
//! SIGTERM or on the first executor that fails.

use std::collections::BTreeMap;

use anyhow::{anyhow, Result};
use serde_json::Value;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinSet;

use super::check::Checker;
use super::executor::ToDispatcher;
use crate::dispatch::{Dispatch, Held};
use crate::journal::{EpisodeRecord, Journal};
use crate::plan::EpisodePlan;
use crate::reporter::{Reporter, RunEvent};

pub struct Dispatcher {
    pub queue: Dispatch,
    pub journal: Journal,
    pub reporter: Reporter,
    /// Every journaled record by episode id, those of earlier sessions included; the first record
    /// of an episode wins, as when the journal is read back.
    pub records: BTreeMap<String, EpisodeRecord>,
    /// What the first worker said about its simulator (plus `gl_other`: renderers other workers
    /// reported, e.g. on other GPUs with --render-devices).
    pub simulator: Option<Value>,
    /// Executors whose worker could not be started again.
    pub retired: usize,
    /// `nightly` with `until_decided`: the check that looks after each round (the queue is then
    /// in rounds).
    pub check: Option<Checker>,
    /// Episodes handed out and not finished yet.
    in_flight: usize,
    /// Executors waiting for the next round (the open one is handed out, a look is due).
    parked: Vec<(Option<Held>, oneshot::Sender<Option<EpisodePlan>>)>,
    /// True once nothing is left to hand out: an executor still trying to start a worker then
    /// stops trying instead of holding up a run whose episodes are all running or done.
    nothing_left: watch::Sender<bool>,
}

/// How the executors' work ended.
pub enum Stop {
    /// Every executor finished: nothing is left to run.
    Drained,
    Interrupted,
}

impl Dispatcher {
    /// A dispatcher of `queue`; `records` are the journal's (earlier sessions').
    pub fn new(
        queue: Dispatch,
        journal: Journal,
        reporter: Reporter,
        records: BTreeMap<String, EpisodeRecord>,
        check: Option<Checker>,
    ) -> Self {
        let nothing_left = watch::Sender::new(queue.is_empty());
        Dispatcher { queue, journal, reporter, records, simulator: None, retired: 0, check, in_flight: 0, parked: Vec::new(), nothing_left }
    }

    /// What an executor watches to know that nothing is left to hand out.
    pub fn nothing_left(&self) -> watch::Receiver<bool> {
        self.nothing_left.subscribe()
    }
    /// Serves the executors until they have all finished, one fails, or `interrupt` fires (the
    /// run's: Ctrl-C or SIGTERM, [`interrupted`]).
    pub async fn serve(
        &mut self,
        events: &mut mpsc::UnboundedReceiver<ToDispatcher>,
        executors: &mut JoinSet<Result<()>>,
        interrupt: impl std::future::Future<Output = ()>,
    ) -> Result<Stop> {
        tokio::pin!(interrupt);
        let mut open = true;
        loop {
            tokio::select! {
                // Messages first: an executor's last record is in the channel before it returns.
                biased;
                msg = events.recv(), if open => match msg {
                    Some(msg) => self.handle(msg)?,
                    // Every executor has dropped its link; their results are still to be read.
                    None => open = false,
                },
                done = executors.join_next() => match done {
                    None => break,
                    Some(Ok(Ok(()))) => {}
                    Some(Ok(Err(e))) => return Err(e),
                    Some(Err(e)) => return Err(anyhow!("worker task failed: {e}")),
                },
                _ = &mut interrupt => return Ok(Stop::Interrupted),
            }
        }
        while let Ok(msg) = events.try_recv() {
            self.handle(msg)?;
        }
        if !self.queue.is_empty() {
            // Every executor retired with work left: no worker can be started any more.
            return Err(anyhow!(
                "every worker failed to start repeatedly ({} retired); {} episode(s) did not run: see the warnings above \
                 and workers/*.log, then --resume",
                self.retired,
                self.queue.len()
            ));
        }
        Ok(Stop::Drained)
    }

    fn handle(&mut self, msg: ToDispatcher) -> Result<()> {
        match msg {
            ToDispatcher::Next { held, reply } => self.next_for(held, reply),
            ToDispatcher::Hello { simulator } => self.hello(simulator),
            ToDispatcher::Retire { why } => {
                self.retired += 1;
                self.reporter.note(format!("warning: {why} ({} retired so far)", self.retired));
            }
            ToDispatcher::Event(ev) => self.event(ev)?,
        }
        let empty = self.queue.is_empty();
        self.nothing_left.send_if_modified(|was| std::mem::replace(was, empty) != empty);
        Ok(())
    }

    /// Answers an executor's request for work, or parks it until the open round has been looked at.
    fn next_for(&mut self, held: Option<Held>, reply: oneshot::Sender<Option<EpisodePlan>>) {
        match self.queue.next(held.as_ref()) {
            Some(plan) => {
                self.in_flight += 1;
                // An executor that was aborted meanwhile no longer listens: its episode stays
                // pending for nobody, which is fine, since the run is stopping.
                let _ = reply.send(Some(plan));
            }
            None if self.queue.round_drained() => {
                self.parked.push((held, reply));
                self.look_when_due();
            }
            None => {
                let _ = reply.send(None);
            }
        }
    }

    /// Once every episode of the open round has finished: the check looks; it either decides
    /// (what is not handed out yet is dropped) or the next round opens. Parked executors are
    /// answered either way.
    fn look_when_due(&mut self) {
        if self.in_flight > 0 || !self.queue.round_drained() {
            return;
        }
        match self.check.as_mut().map(|c| c.look(&self.records)) {
            Some((line, Some(_))) => {
                let saved = self.queue.drop_remaining();
                if let Some(c) = self.check.as_mut() {
                    c.saved(saved);
                }
                self.reporter.note(format!("{line}; {saved} episode(s) not run"));
            }
            Some((line, None)) => {
                self.reporter.note(line);
                self.queue.open_next_round();
            }
            None => {
                self.queue.open_next_round();
            }
        }
        for (held, reply) in std::mem::take(&mut self.parked) {
            self.next_for(held, reply);
        }
    }

    /// Keeps the first worker's simulator; a worker that renders with another OpenGL implementation
    /// is noted (its frames may differ from the others') and recorded under `gl_other`.
    fn hello(&mut self, simulator: Value) {
        let Some(first) = &mut self.simulator else {
            self.simulator = Some(simulator);
            return;
        };
        let (Some(gl), Some(fields)) = (simulator.get("gl"), first.as_object_mut()) else { return };
        if fields.get("gl") == Some(gl) {
            return;
        }
        let other = fields.entry("gl_other").or_insert_with(|| Value::Array(Vec::new()));
        if let Value::Array(list) = other {
            if !list.contains(gl) {
                list.push(gl.clone());
                self.reporter
                    .note(format!("warning: workers render with different OpenGL implementations ({gl}); their frames may differ"));
            }
        }
    }

    /// Journals a finished episode (a failed write stops the run: the journal is the truth), then
    /// shows the event.
    pub fn event(&mut self, ev: RunEvent) -> Result<()> {
        if let RunEvent::EpisodeFinished { record } = &ev {
            self.journal.append(record)?;
        }
        self.reporter.event(&ev);
        if let RunEvent::EpisodeFinished { record } = ev {
            self.records.entry(record.key()).or_insert(*record);
            self.in_flight = self.in_flight.saturating_sub(1);
            self.look_when_due();
        }
        Ok(())
    }
}

/// Ctrl-C or SIGTERM, listened for from the moment this is called (not from its first poll), so a
/// run that is interrupted while it prepares is seen as interrupted too.
pub fn interrupted() -> impl std::future::Future<Output = ()> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut int = signal(SignalKind::interrupt()).expect("SIGINT handler");
    let mut term = signal(SignalKind::terminate()).expect("SIGTERM handler");
    async move {
        tokio::select! {
            _ = int.recv() => {}
            _ = term.recv() => {}
        }
    }
}
