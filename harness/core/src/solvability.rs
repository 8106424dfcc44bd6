//! `fomo-eval validate`: what the privileged expert solved, per task and per family, why it
//! failed (its phase when the episode ended), and which instances it could not solve at all.
//! Written as `solvability.json` and `solvability.md` beside the run's other files.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::journal::{EpisodeRecord, ErrorClass, Outcome};
use crate::perturb::Family;
use crate::stats::{wilson, Z95};

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Ceiling {
    pub solved: u64,
    /// Episodes the expert attempted (successes + failures); `expert_*` errors are counted apart.
    pub attempted: u64,
    pub ceiling: f64,
    pub ci95: [f64; 2],
    /// A goal predicate the expert has no skill for.
    pub unsupported: u64,
    /// No collision-free grasp.
    pub no_grasp: u64,
    /// Other errors (simulator, worker, infeasible perturbation).
    pub errors: u64,
    /// Failed episodes by the expert's phase at the end (e.g. `on:grasp`, `close:push`).
    pub failures_by_phase: BTreeMap<String, u64>,
}

impl Ceiling {
    fn add(&mut self, r: &EpisodeRecord) {
        match r.outcome {
            Outcome::Success => {
                self.solved += 1;
                self.attempted += 1;
            }
            Outcome::Failure => {
                self.attempted += 1;
                *self.failures_by_phase.entry(phase_class(r.expert_phase.as_deref())).or_default() += 1;
            }
            Outcome::Error => match r.error_class() {
                Some(ErrorClass::ExpertUnsupported) => self.unsupported += 1,
                Some(ErrorClass::ExpertNoGrasp) => self.no_grasp += 1,
                _ => self.errors += 1,
            },
        }
    }

    fn finish(&mut self) {
        let (lo, hi) = wilson(self.solved, self.attempted, Z95);
        self.ceiling = if self.attempted == 0 { 0.0 } else { self.solved as f64 / self.attempted as f64 };
        self.ci95 = [lo, hi];
    }
}

/// `on:grasp: moka_pot_1 slipped twice` -> `on:grasp`: the predicate and phase, not the details.
fn phase_class(phase: Option<&str>) -> String {
    let p = phase.unwrap_or("unknown");
    let mut parts = p.splitn(3, ':');
    match (parts.next(), parts.next()) {
        (Some(a), Some(b)) => format!("{a}:{}", b.split_whitespace().next().unwrap_or(b)),
        (Some(a), None) => a.split_whitespace().next().unwrap_or(a).to_string(),
        _ => p.to_string(),
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TaskCeiling {
    pub suite: String,
    pub task_index: usize,
    pub task_name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<Family>,
    #[serde(flatten)]
    pub ceiling: Ceiling,
}

/// One episode the expert did not solve: the exact instance, so a policy's result on it can be
/// flagged.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Unsolved {
    pub suite: String,
    pub task_index: usize,
    /// The task's name (for LIBERO-PRO `folder:task`, which says the perturbed suite).
    #[serde(default)]
    pub task_name: String,
    pub trial: u32,
    pub init_state_index: usize,
    pub seed: u64,
    /// `failure` or `error`.
    pub outcome: Outcome,
    /// The phase (failures) or the error class (errors).
    pub why: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Solvability {
    pub overall: Ceiling,
    #[serde(default)]
    pub suites: BTreeMap<String, Ceiling>,
    pub tasks: Vec<TaskCeiling>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub families: BTreeMap<String, Ceiling>,
    /// Per (suite, family), keyed `suite / Family`: for LIBERO-PRO one row per perturbed suite
    /// (`libero_goal / Position` is the package's `libero_goal_swap`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub suite_families: BTreeMap<String, Ceiling>,
    pub unsolved: Vec<Unsolved>,
}

pub fn from_records(records: &[EpisodeRecord]) -> Solvability {
    let mut overall = Ceiling::default();
    let mut tasks: BTreeMap<(String, usize), TaskCeiling> = BTreeMap::new();
    let mut families: BTreeMap<String, Ceiling> = BTreeMap::new();
    let mut suites: BTreeMap<String, Ceiling> = BTreeMap::new();
    let mut suite_families: BTreeMap<String, Ceiling> = BTreeMap::new();
    let mut unsolved = Vec::new();
    for r in records {
        overall.add(r);
        suites.entry(r.suite.clone()).or_default().add(r);
        tasks
            .entry((r.suite.clone(), r.task_index))
            .or_insert_with(|| TaskCeiling {
                suite: r.suite.clone(),
                task_index: r.task_index,
                task_name: r.task_name.clone(),
                family: r.family,
                ceiling: Ceiling::default(),
            })
            .ceiling
            .add(r);
        if let Some(f) = r.family {
            families.entry(f.label().to_string()).or_default().add(r);
            suite_families.entry(format!("{} / {}", r.suite, f.label())).or_default().add(r);
        }
        if r.outcome != Outcome::Success {
            let why = match r.outcome {
                Outcome::Error => r.error.as_deref().unwrap_or("error").split(':').next().unwrap_or("error").to_string(),
                _ => phase_class(r.expert_phase.as_deref()),
            };
            unsolved.push(Unsolved {
                suite: r.suite.clone(),
                task_index: r.task_index,
                task_name: r.task_name.clone(),
                trial: r.trial,
                init_state_index: r.init_state_index,
                seed: r.seed,
                outcome: r.outcome,
                why,
            });
        }
    }
    overall.finish();
    let mut tasks: Vec<TaskCeiling> = tasks.into_values().collect();
    tasks.iter_mut().for_each(|t| t.ceiling.finish());
    families.values_mut().for_each(Ceiling::finish);
    suites.values_mut().for_each(Ceiling::finish);
    suite_families.values_mut().for_each(Ceiling::finish);
    unsolved.sort_by(|a, b| (&a.suite, a.task_index, a.trial).cmp(&(&b.suite, b.task_index, b.trial)));
    Solvability { overall, suites, tasks, families, suite_families, unsolved }
}

fn phases_text(c: &Ceiling) -> String {
    if c.failures_by_phase.is_empty() {
        return "-".into();
    }
    c.failures_by_phase.iter().map(|(p, n)| format!("{p} {n}")).collect::<Vec<_>>().join(", ")
}

fn row(label: &str, c: &Ceiling) -> String {
    format!(
        "| {label} | {}/{} | {:.1} [{:.1}, {:.1}] | {} | {} | {} | {} |\n",
        c.solved,
        c.attempted,
        100.0 * c.ceiling,
        100.0 * c.ci95[0],
        100.0 * c.ci95[1],
        c.unsupported,
        c.no_grasp,
        c.errors,
        phases_text(c)
    )
}

pub fn render_markdown(s: &Solvability, suite: &str) -> String {
    let head =
        "| | solved | ceiling % [Wilson 95%] | unsupported | no grasp | errors | failures by phase |\n|---|---|---|---|---|---|---|\n";
    let mut out = format!(
        "# Solvability of {suite} (privileged scripted expert)\n\nThe expert reads the simulator's state (docs/expert.md); its success rate is a ceiling that a policy \
         can be measured against, and an instance it cannot solve is flagged in reports (`fomo-eval report RUN --oracle THIS_RUN`).\n\n## Overall\n\n{head}"
    );
    out.push_str(&row("all episodes", &s.overall));
    if s.suites.len() > 1 {
        for (name, c) in &s.suites {
            out.push_str(&row(name, c));
        }
    }
    if !s.families.is_empty() {
        out.push_str(&format!("\n## Per family\n\n{head}"));
        for (f, c) in &s.families {
            out.push_str(&row(f, c));
        }
    }
    // One suite's families are its family rows already; the cross table pays with several suites.
    if s.suites.len() > 1 && !s.suite_families.is_empty() {
        out.push_str(&format!("\n## Per suite and family\n\n{head}"));
        for (k, c) in &s.suite_families {
            out.push_str(&row(k, c));
        }
    }
    out.push_str(&format!("\n## Per task\n\n{head}"));
    for t in &s.tasks {
        out.push_str(&row(&format!("{} {}: {}", t.suite, t.task_index, t.task_name), &t.ceiling));
    }
    out.push_str(&format!("\n## Unsolved instances ({})\n\n", s.unsolved.len()));
    if !s.unsolved.is_empty() {
        out.push_str("| suite | task | trial | init state | seed | outcome | why |\n|---|---|---|---|---|---|---|\n");
        for u in &s.unsolved {
            let task = if u.task_name.is_empty() { u.task_index.to_string() } else { format!("{}: {}", u.task_index, u.task_name) };
            out.push_str(&format!(
                "| {} | {task} | {} | {} | {} | {:?} | {} |\n",
                u.suite, u.trial, u.init_state_index, u.seed, u.outcome, u.why
            ));
        }
    }
    out
}

pub fn write(dir: &Path, s: &Solvability, suite: &str) -> Result<()> {
    std::fs::write(dir.join("solvability.json"), serde_json::to_string_pretty(s)? + "\n").context("writing solvability.json")?;
    std::fs::write(dir.join("solvability.md"), render_markdown(s, suite)).context("writing solvability.md")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(task: usize, trial: u32, outcome: Outcome, phase: Option<&str>, error: Option<&str>) -> EpisodeRecord {
        let mut r = crate::journal::tests::record(task, trial, outcome);
        r.expert_phase = phase.map(str::to_string);
        r.error = error.map(str::to_string);
        r
    }

    #[test]
    fn counts_ceilings_phases_and_expert_errors_apart() {
        let recs = vec![
            rec(0, 0, Outcome::Success, Some("in:lower"), None),
            rec(0, 1, Outcome::Failure, Some("in:grasp: cream_cheese_1 slipped twice"), None),
            rec(0, 2, Outcome::Failure, Some("in:grasp: cream_cheese_1 slipped twice"), None),
            rec(1, 0, Outcome::Error, None, Some("expert_no_grasp: no collision-free grasp of plate_1")),
            rec(1, 1, Outcome::Error, None, Some("expert_unsupported: goal predicate 'stack'")),
            rec(1, 2, Outcome::Failure, Some("close:push (goal (close x) still false)"), None),
        ];
        let s = from_records(&recs);
        assert_eq!((s.overall.solved, s.overall.attempted, s.overall.unsupported, s.overall.no_grasp), (1, 4, 1, 1));
        assert_eq!(s.tasks[0].ceiling.failures_by_phase.get("in:grasp"), Some(&2));
        assert_eq!(s.tasks[1].ceiling.failures_by_phase.get("close:push"), Some(&1));
        assert_eq!(s.tasks[1].ceiling.attempted, 1);
        assert!((s.tasks[0].ceiling.ceiling - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.unsolved.len(), 5);
        assert_eq!(s.suites["libero_goal"].attempted, 4);
        assert_eq!(s.unsolved[2].why, "expert_no_grasp");
        let md = render_markdown(&s, "libero-object");
        assert!(md.contains("in:grasp 2") && md.contains("| 1/4 |"), "{md}");
        assert!(!md.contains("Per suite and family"), "one suite, no family: no cross table");
    }

    /// LIBERO-PRO's view: one row per (suite, dimension), i.e. per perturbed suite of the package.
    #[test]
    fn per_suite_and_family_when_several_suites_carry_families() {
        let pro = |suite: &str, family: Family, task: usize, outcome: Outcome| {
            let mut r = rec(task, 0, outcome, Some("on:grasp"), None);
            r.suite = suite.into();
            r.family = Some(family);
            r.task_name = format!("{suite}_swap:t{task}");
            r
        };
        let recs = vec![
            pro("libero_goal", Family::Position, 10, Outcome::Success),
            pro("libero_goal", Family::Position, 11, Outcome::Failure),
            pro("libero_goal", Family::Object, 0, Outcome::Success),
            pro("libero_10", Family::Position, 10, Outcome::Failure),
        ];
        let s = from_records(&recs);
        let cell = |k: &str| (s.suite_families[k].solved, s.suite_families[k].attempted);
        assert_eq!(cell("libero_goal / Position"), (1, 2));
        assert_eq!(cell("libero_goal / Object"), (1, 1));
        assert_eq!(cell("libero_10 / Position"), (0, 1));
        assert_eq!(s.suite_families.len(), 3);
        let md = render_markdown(&s, "libero-pro");
        assert!(md.contains("## Per suite and family") && md.contains("| libero_10 / Position | 0/1 |"), "{md}");
        assert!(md.contains("| libero_goal | 11: libero_goal_swap:t11 |"), "unsolved rows name the task: {md}");
    }
}
