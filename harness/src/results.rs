//! Aggregation of the journal into success-rate tables (`results.json` and the terminal table).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::journal::{EpisodeRecord, Outcome};
use crate::stats::{wilson, Z95};

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Cell {
    /// Episodes evaluated (successes + failures); errors are not in n.
    pub n: u64,
    pub successes: u64,
    pub errors: u64,
    pub success_rate: f64,
    pub ci95: [f64; 2],
}

impl Cell {
    fn from_counts(successes: u64, failures: u64, errors: u64) -> Self {
        let n = successes + failures;
        let (lo, hi) = wilson(successes, n, Z95);
        Cell { n, successes, errors, success_rate: if n == 0 { 0.0 } else { successes as f64 / n as f64 }, ci95: [lo, hi] }
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TaskRow {
    pub task_index: usize,
    pub task_name: String,
    #[serde(flatten)]
    pub cell: Cell,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SuiteRow {
    pub suite: String,
    #[serde(flatten)]
    pub cell: Cell,
    pub tasks: Vec<TaskRow>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Results {
    pub suites: Vec<SuiteRow>,
    /// Episode-weighted over all suites.
    pub overall: Cell,
    pub planned_episodes: usize,
    pub finished_episodes: usize,
}

#[derive(Default)]
struct Counts {
    s: u64,
    f: u64,
    e: u64,
}

impl Counts {
    fn add(&mut self, o: Outcome) {
        match o {
            Outcome::Success => self.s += 1,
            Outcome::Failure => self.f += 1,
            Outcome::Error => self.e += 1,
        }
    }
    fn cell(&self) -> Cell {
        Cell::from_counts(self.s, self.f, self.e)
    }
}

/// `suite_order` fixes the row order (the suite definition's member order).
pub fn aggregate<'a>(records: impl IntoIterator<Item = &'a EpisodeRecord>, suite_order: &[String], planned: usize) -> Results {
    let mut per_task: BTreeMap<(String, usize), (String, Counts)> = BTreeMap::new();
    let mut per_suite: BTreeMap<String, Counts> = BTreeMap::new();
    let mut overall = Counts::default();
    let mut finished = 0;
    for r in records {
        finished += 1;
        per_task.entry((r.suite.clone(), r.task_index)).or_insert_with(|| (r.task_name.clone(), Counts::default())).1.add(r.outcome);
        per_suite.entry(r.suite.clone()).or_default().add(r.outcome);
        overall.add(r.outcome);
    }
    let suites = suite_order
        .iter()
        .filter_map(|s| {
            let counts = per_suite.get(s)?;
            let tasks = per_task
                .iter()
                .filter(|((suite, _), _)| suite == s)
                .map(|((_, idx), (name, c))| TaskRow { task_index: *idx, task_name: name.clone(), cell: c.cell() })
                .collect();
            Some(SuiteRow { suite: s.clone(), cell: counts.cell(), tasks })
        })
        .collect();
    Results { suites, overall: overall.cell(), planned_episodes: planned, finished_episodes: finished }
}

fn pct(x: f64) -> String {
    format!("{:5.1}", 100.0 * x)
}

fn row(label: &str, c: &Cell) -> String {
    let errors = if c.errors > 0 { format!("  ({} errors not counted)", c.errors) } else { String::new() };
    format!(
        "{label:<58} {:>4}/{:<4} {}%  [{}, {}]{errors}",
        c.successes,
        c.n,
        pct(c.success_rate),
        pct(c.ci95[0]).trim(),
        pct(c.ci95[1]).trim()
    )
}

/// The table printed at the end of a run.
pub fn render_table(r: &Results) -> String {
    let mut out = String::new();
    out.push_str(&format!("{:<58} {:>9}  {:>6}  {}\n", "suite / task", "succ/n", "rate", "Wilson 95% CI"));
    for s in &r.suites {
        for t in &s.tasks {
            let mut name = format!("  {:>2} {}", t.task_index, t.task_name);
            if name.len() > 58 {
                name.truncate(55);
                name.push_str("...");
            }
            out.push_str(&row(&name, &t.cell));
            out.push('\n');
        }
        out.push_str(&row(&s.suite, &s.cell));
        out.push('\n');
    }
    out.push_str(&row("overall", &r.overall));
    out.push('\n');
    if r.finished_episodes < r.planned_episodes {
        out.push_str(&format!("incomplete: {} of {} planned episodes finished\n", r.finished_episodes, r.planned_episodes));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::journal::EpisodeRecord;

    fn rec(suite: &str, task: usize, trial: u32, outcome: Outcome) -> EpisodeRecord {
        let json = serde_json::json!({
            "suite": suite, "task_index": task, "task_name": format!("t{task}"), "instruction": "",
            "trial": trial, "init_state_index": trial, "seed": 7, "outcome": outcome,
            "success": outcome == Outcome::Success, "steps": 1, "max_steps": 5, "wall_s": 0.0,
            "frames_sha256": "", "final_state_sha256": "", "attempts": 1, "worker": "w0"
        });
        serde_json::from_value(json).unwrap()
    }

    #[test]
    fn counts_rates_and_errors() {
        let recs = vec![
            rec("libero_goal", 0, 0, Outcome::Success),
            rec("libero_goal", 0, 1, Outcome::Failure),
            rec("libero_goal", 1, 0, Outcome::Error),
            rec("libero_10", 2, 0, Outcome::Success),
        ];
        let r = aggregate(&recs, &["libero_goal".into(), "libero_10".into()], 5);
        assert_eq!(r.suites[0].suite, "libero_goal");
        assert_eq!(r.suites[0].cell.n, 2);
        assert_eq!(r.suites[0].cell.errors, 1);
        assert_eq!(r.suites[0].tasks[0].cell.success_rate, 0.5);
        assert_eq!(r.suites[0].tasks[1].cell.n, 0);
        assert_eq!(r.overall.successes, 2);
        assert_eq!(r.overall.n, 3);
        let table = render_table(&r);
        assert!(table.contains("1 errors not counted"), "{table}");
        assert!(table.contains("incomplete: 4 of 5"), "{table}");
    }
}
