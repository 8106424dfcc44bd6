//! Everything a run shows goes through here: the events of a run (`RunEvent`), displayed for people
//! (`progress`: bars on a terminal, one line per finished episode in a log) and, with
//! `--message-format json`, streamed as one JSON object per line on stdout for CI systems and
//! dashboards (people's output then goes to stderr only).

mod progress;

use std::io::Write;

use serde::Serialize;

use crate::journal::EpisodeRecord;
use progress::Progress;

/// `--message-format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MessageFormat {
    /// Progress bars (or plain lines in a log) and the results table.
    Human,
    /// Human output on stderr, and one JSON event per line on stdout.
    Json,
}

/// What happened in a run, in the order the dispatcher saw it. The JSON stream's objects are these,
/// tagged by `event`.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum RunEvent {
    RunStarted {
        run_dir: String,
        planned: usize,
        already_finished: usize,
        workers: usize,
    },
    /// A worker's current activity (starting, which episode, done).
    WorkerStatus {
        worker: usize,
        status: String,
    },
    /// Something a reader of the log must see: a retried episode, a warning.
    Note {
        text: String,
    },
    /// An episode was journaled (the record is the journal's line).
    EpisodeFinished {
        record: Box<EpisodeRecord>,
    },
    /// The run ended (run.json's status: `completed`, `decided`, `interrupted` or `failed`).
    RunFinished {
        status: fomo_core::manifest::RunStatus,
        finished: usize,
        planned: usize,
        errors: usize,
    },
}

/// Where events raised away from the dispatcher go: an episode's warnings and step status leave
/// it through one of these (an executor's link to the dispatcher), so the episode loop knows
/// nothing of the runner.
pub trait EventSink: Send + Sync {
    fn event(&self, ev: RunEvent);

    fn note(&self, text: String) {
        self.event(RunEvent::Note { text });
    }

    fn status(&self, worker: usize, status: String) {
        self.event(RunEvent::WorkerStatus { worker, status });
    }
}

/// Something else that sees every event as it is shown (the runner's unit tests watch with one).
pub type Tap = Box<dyn FnMut(&RunEvent) + Send>;

pub struct Reporter {
    progress: Progress,
    format: MessageFormat,
    tap: Option<Tap>,
}

impl Reporter {
    pub fn new(format: MessageFormat, planned: usize, already: usize, workers: usize) -> Self {
        Reporter { progress: Progress::new(planned, already, workers), format, tap: None }
    }

    /// `tap` sees every event from now on, right after it is shown.
    #[cfg(test)]
    pub fn with_tap(mut self, tap: Tap) -> Self {
        self.tap = Some(tap);
        self
    }

    /// Counts episodes finished in earlier sessions into the running success rate.
    pub fn seed_counts<'a>(&mut self, done: impl IntoIterator<Item = &'a EpisodeRecord>) {
        self.progress.seed_counts(done);
    }

    pub fn event(&mut self, ev: &RunEvent) {
        if self.format == MessageFormat::Json {
            // A closed stdout (a consumer that went away) must not stop the run.
            let mut out = std::io::stdout().lock();
            let _ = serde_json::to_writer(&mut out, ev).map_err(std::io::Error::other).and_then(|_| writeln!(out));
        }
        match ev {
            RunEvent::WorkerStatus { worker, status } => self.progress.worker(*worker, status),
            RunEvent::Note { text } => self.progress.note(text),
            RunEvent::EpisodeFinished { record } => self.progress.finished(record),
            RunEvent::RunStarted { .. } | RunEvent::RunFinished { .. } => {}
        }
        if let Some(tap) = self.tap.as_mut() {
            tap(ev);
        }
    }

    pub fn note(&mut self, text: impl Into<String>) {
        self.event(&RunEvent::Note { text: text.into() });
    }

    /// Clears the bars; what follows is printed with [`Reporter::print`].
    pub fn finish(&self) {
        self.progress.finish();
    }

    /// Text for people after the run (the table): stdout, or stderr when stdout is the JSON stream.
    pub fn print(&self, text: &str) {
        match self.format {
            MessageFormat::Human => print!("{text}"),
            MessageFormat::Json => eprint!("{text}"),
        }
    }
}
