//! Terminal progress: one overall bar (ETA, running success rate) and one status line per worker.
//! On a non-terminal (CI logs) the bars are hidden and each finished episode prints one line.

use std::io::IsTerminal;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::journal::{EpisodeRecord, Outcome};

pub struct Progress {
    multi: MultiProgress,
    overall: ProgressBar,
    workers: Vec<ProgressBar>,
    tty: bool,
    successes: u64,
    evaluated: u64,
    errors: u64,
}

impl Progress {
    pub fn new(total: usize, already: usize, workers: usize) -> Self {
        let tty = std::io::stderr().is_terminal();
        let multi = MultiProgress::with_draw_target(if tty { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() });
        let overall = multi.add(ProgressBar::new(total as u64));
        overall.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} episodes  eta {eta}  {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        overall.set_position(already as u64);
        // The ETA is this invocation's: episodes of earlier sessions are not progress made now.
        overall.reset_eta();
        if tty {
            // The clock and the ETA move between episodes too (an episode takes tens of seconds).
            overall.enable_steady_tick(std::time::Duration::from_secs(1));
        }
        let workers = (0..workers)
            .map(|i| {
                let bar = multi.add(ProgressBar::new_spinner());
                bar.set_style(ProgressStyle::with_template("  {prefix} {msg}").expect("valid template"));
                bar.set_prefix(format!("w{i}"));
                bar.set_message("starting");
                bar
            })
            .collect();
        Progress { multi, overall, workers, tty, successes: 0, evaluated: 0, errors: 0 }
    }

    pub fn seed_counts<'a>(&mut self, done: impl IntoIterator<Item = &'a EpisodeRecord>) {
        for r in done {
            self.count(r.outcome);
        }
        self.refresh();
    }

    fn count(&mut self, o: Outcome) {
        match o {
            Outcome::Success => {
                self.successes += 1;
                self.evaluated += 1
            }
            Outcome::Failure => self.evaluated += 1,
            Outcome::Error => self.errors += 1,
        }
    }

    fn refresh(&self) {
        let rate = if self.evaluated == 0 { 0.0 } else { 100.0 * self.successes as f64 / self.evaluated as f64 };
        let errors = if self.errors > 0 { format!("  errors {}", self.errors) } else { String::new() };
        self.overall.set_message(format!("success {}/{} ({rate:.1}%){errors}", self.successes, self.evaluated));
    }

    pub fn worker(&self, index: usize, status: &str) {
        if let Some(bar) = self.workers.get(index) {
            bar.set_message(status.to_string());
        }
    }

    pub fn finished(&mut self, r: &EpisodeRecord) {
        self.count(r.outcome);
        self.overall.inc(1);
        self.refresh();
        let line = format!(
            "[{}/{}] {} task {}{} trial {}: {:?} in {} steps, {:.1}s ({}){}",
            self.overall.position(),
            self.overall.length().unwrap_or(0),
            r.suite,
            r.task_index,
            instance(r),
            r.trial,
            r.outcome,
            r.steps,
            r.wall_s,
            r.worker,
            r.error.as_deref().map(|e| format!(": {}", e.lines().next().unwrap_or(""))).unwrap_or_default()
        );
        self.note(&line);
    }

    pub fn note(&self, line: &str) {
        if self.tty {
            let _ = self.multi.println(line);
        } else {
            eprintln!("{line}");
        }
    }

    pub fn finish(&self) {
        for w in &self.workers {
            w.finish_and_clear();
        }
        // Left where it is: an interrupted or decided run did not do the rest (finish() would
        // fill the bar).
        self.overall.abandon();
    }
}

/// A perturbed instance's family and what sets it apart (the end of its name, where the
/// perturbation's parameters are), so `task 1293` says what it was.
fn instance(r: &EpisodeRecord) -> String {
    let Some(family) = r.family else { return String::new() };
    let name = &r.task_name;
    let tail: String = name.chars().rev().take(36).collect::<Vec<_>>().into_iter().rev().collect();
    let shown = if tail.len() < name.len() { format!("...{tail}") } else { tail };
    format!(" ({}: {shown})", family.label())
}
