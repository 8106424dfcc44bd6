//! Aggregation of the journal into success-rate tables (`results.json` and the terminal table).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::failure::FailureClass;
use crate::journal::{EpisodeRecord, Outcome};
use crate::perturb::Family;
use crate::plan::Unavailable;
use crate::stats::{wilson, Z95};

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Cell {
    /// Episodes evaluated (successes + failures); errors are not in n.
    pub n: u64,
    pub successes: u64,
    pub errors: u64,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    /// The success rate with errors counted as failures, over every finished episode (the
    /// convention of the field's reference scripts, which have no error outcome): equal to
    /// `success_rate` when there was no error. `success_rate` keeps a flaky server from looking
    /// like a weak policy; this one is what a paper's table that counts every trial compares with.
    pub errors_as_failures: Rate,
    /// The share of finished episodes that ended in an error, with its own interval.
    pub error_rate: Rate,
    /// Why the episodes that were not successes failed (crate::failure), where the journal says.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub failures: BTreeMap<FailureClass, u64>,
}

/// A proportion with its Wilson 95% interval.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Rate {
    pub rate: f64,
    pub ci95: [f64; 2],
}

impl Rate {
    fn of(k: u64, n: u64) -> Self {
        let (lo, hi) = wilson(k, n, Z95);
        Rate { rate: if n == 0 { 0.0 } else { k as f64 / n as f64 }, ci95: [lo, hi] }
    }
}

impl Cell {
    /// "12 never_reached, 3 grasp_lost" (most frequent first); empty when nothing was classified.
    pub fn failure_summary(&self) -> String {
        crate::failure::summary(&self.failures)
    }

    fn from_counts(successes: u64, failures: u64, errors: u64) -> Self {
        let n = successes + failures;
        let evaluated = Rate::of(successes, n);
        Cell {
            n,
            successes,
            errors,
            success_rate: evaluated.rate,
            ci95: evaluated.ci95,
            errors_as_failures: Rate::of(successes, n + errors),
            error_rate: Rate::of(errors, n + errors),
            failures: BTreeMap::new(),
        }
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
    /// Measured, not a result: it goes to cost.json ([`CostFile`]), so that results.json stays the
    /// same for the same episodes (a merged sharded run's is byte-identical to an unsharded one's).
    #[serde(skip)]
    pub cost: Cost,
}

/// What a group of finished episodes cost, errors included (they cost too). Means per episode;
/// the CPU and policy means are over the episodes that recorded them (None: none did).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Cost {
    pub episodes: u64,
    /// Wall seconds per episode, in its worker, from its start to its record.
    pub wall_s_per_episode: f64,
    /// 3600 / `wall_s_per_episode`: what one worker finishes in an hour (a run with W workers
    /// and enough CPU cores for them finishes about W times as many).
    pub episodes_per_worker_hour: f64,
    /// CPU-core-seconds of the worker process per episode (every thread: physics, rendering,
    /// the expert): what an episode costs the machine's cores, beside its wall time.
    pub worker_cpu_s_per_episode: Option<f64>,
    /// Seconds per episode spent waiting for the policy's actions (inference and transport).
    pub policy_s_per_episode: Option<f64>,
}

/// cost.json: what a run's episodes cost, overall and per suite (its timings differ from run to
/// run, so they are kept out of results.json).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CostFile {
    pub overall: Cost,
    pub suites: BTreeMap<String, Cost>,
}

impl CostFile {
    pub const FILE: &'static str = "cost.json";

    pub fn of(r: &Results) -> Self {
        CostFile { overall: r.cost.clone(), suites: r.suites.iter().map(|s| (s.suite.clone(), s.cost.clone())).collect() }
    }
}

impl Cost {
    fn of(records: &[&EpisodeRecord]) -> Cost {
        let mean = |xs: Vec<f64>| (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64);
        let wall = mean(records.iter().map(|r| r.wall_s).collect()).unwrap_or(0.0);
        Cost {
            episodes: records.len() as u64,
            wall_s_per_episode: wall,
            episodes_per_worker_hour: if wall > 0.0 { 3600.0 / wall } else { 0.0 },
            worker_cpu_s_per_episode: mean(records.iter().filter_map(|r| r.worker_cpu_s).collect()),
            policy_s_per_episode: mean(records.iter().filter_map(|r| r.policy_s).collect()),
        }
    }

    /// "12.3 s/episode (293/worker-hour), worker 10.1 CPU-s, policy 1.2 s".
    pub fn summary(&self) -> String {
        let mut s = format!("{:.1} s/episode ({:.0}/worker-hour)", self.wall_s_per_episode, self.episodes_per_worker_hour);
        if let Some(c) = self.worker_cpu_s_per_episode {
            s.push_str(&format!(", worker {c:.1} CPU-s"));
        }
        if let Some(p) = self.policy_s_per_episode {
            s.push_str(&format!(", policy {p:.2} s"));
        }
        s
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Results {
    pub suites: Vec<SuiteRow>,
    /// Episode-weighted over all suites.
    pub overall: Cell,
    /// Every finished episode's cost (cost.json, as [`SuiteRow::cost`]).
    #[serde(skip)]
    pub cost: Cost,
    pub planned_episodes: usize,
    pub finished_episodes: usize,
    /// Perturbation suites (LIBERO-Plus): the paper's table.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub families: Option<FamilyTable>,
    /// LIBERO-PRO runs: its leaderboard's layout.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub liberopro: Option<ProTable>,
}

/// LIBERO-PRO's leaderboard layout (its README): per base suite one cell per dimension (Object,
/// Position, Semantic, Task, Environment), and a Total that is the mean of the cells with evaluated
/// episodes (the leaderboard leaves a dimension it could not run as "-" and out of its Total).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ProTable {
    pub suites: Vec<SuiteFamilies>,
    /// The mean of the evaluated cells' rates; None when no cell has an evaluated episode.
    pub total: Option<f64>,
    /// How many cells that mean is over.
    pub total_cells: usize,
    /// Episode-weighted over every evaluated LIBERO-PRO episode.
    pub total_micro: Cell,
}

impl ProTable {
    /// From the family table's suite x family rows, when any is a LIBERO-PRO dimension: every
    /// suite gets all five cells, in the leaderboard's order (n = 0 where nothing was selected).
    fn of(t: &FamilyTable) -> Option<ProTable> {
        let pro = |f: &Family| Family::LIBERO_PRO.contains(f);
        if !t.by_suite.iter().any(|s| s.rows.iter().any(|r| pro(&r.family))) {
            return None;
        }
        let suites: Vec<SuiteFamilies> = t
            .by_suite
            .iter()
            .filter(|s| s.rows.iter().any(|r| pro(&r.family)))
            .map(|s| SuiteFamilies {
                suite: s.suite.clone(),
                rows: Family::LIBERO_PRO
                    .iter()
                    .map(|f| {
                        s.rows.iter().find(|r| r.family == *f).cloned().unwrap_or(FamilyRow {
                            family: *f,
                            cell: Counts::default().cell(),
                            unavailable: 0,
                        })
                    })
                    .collect(),
            })
            .collect();
        let rates: Vec<f64> = suites.iter().flat_map(|s| &s.rows).filter(|r| r.cell.n > 0).map(|r| r.cell.success_rate).collect();
        let mut micro = Counts::default();
        for r in suites.iter().flat_map(|s| &s.rows) {
            micro.s += r.cell.successes;
            micro.f += r.cell.n - r.cell.successes;
            micro.e += r.cell.errors;
            for (class, n) in &r.cell.failures {
                *micro.failures.entry(*class).or_default() += n;
            }
        }
        Some(ProTable {
            total: (!rates.is_empty()).then(|| rates.iter().sum::<f64>() / rates.len() as f64),
            total_cells: rates.len(),
            total_micro: micro.cell(),
            suites,
        })
    }
}

/// A dimension's short column header, as LIBERO-PRO's leaderboard prints it.
pub fn pro_column(f: Family) -> &'static str {
    match f {
        Family::Object => "Obj",
        Family::Position => "Pos",
        Family::Semantic => "Sem",
        Family::Task => "Task",
        Family::Environment => "Env",
        other => other.label(),
    }
}

/// One family's cell, with the selected instances that could not run here.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FamilyRow {
    pub family: Family,
    #[serde(flatten)]
    pub cell: Cell,
    pub unavailable: u64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SuiteFamilies {
    pub suite: String,
    pub rows: Vec<FamilyRow>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DifficultyRow {
    /// None: the instance has no difficulty level (no classification file, or upstream gives none).
    pub difficulty: Option<u8>,
    #[serde(flatten)]
    pub cell: Cell,
    pub unavailable: u64,
}

/// Success per family (Camera ... Layout), per suite x family and per difficulty level.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FamilyTable {
    pub rows: Vec<FamilyRow>,
    /// The official LIBERO-Plus "Total": episode-weighted over every evaluated instance (micro).
    pub total_micro: Cell,
    /// The mean of the family rates over families with evaluated episodes (macro), as some
    /// third-party leaderboards print it; None when no family has any.
    pub total_macro: Option<f64>,
    pub macro_families: usize,
    pub unavailable: u64,
    pub by_suite: Vec<SuiteFamilies>,
    pub by_difficulty: Vec<DifficultyRow>,
}

/// Counts keyed by K, plus unavailable instances per key.
struct Tally<K: Ord> {
    counts: BTreeMap<K, Counts>,
    unavailable: BTreeMap<K, u64>,
}

impl<K: Ord + Clone> Tally<K> {
    fn new() -> Self {
        Tally { counts: BTreeMap::new(), unavailable: BTreeMap::new() }
    }
    fn keys(&self) -> Vec<K> {
        let mut k: Vec<K> = self.counts.keys().chain(self.unavailable.keys()).cloned().collect();
        k.sort();
        k.dedup();
        k
    }
    fn cell(&self, k: &K) -> (Cell, u64) {
        let c = self.counts.get(k).map_or_else(|| Counts::default().cell(), Counts::cell);
        (c, self.unavailable.get(k).copied().unwrap_or(0))
    }
}

fn family_table(records: &[&EpisodeRecord], unavailable: &[Unavailable], suite_order: &[String]) -> Option<FamilyTable> {
    if unavailable.is_empty() && records.iter().all(|r| r.family.is_none()) {
        return None;
    }
    let mut fam: Tally<Family> = Tally::new();
    let mut suite_fam: Tally<(usize, String, Family)> = Tally::new();
    let mut diff: Tally<(bool, u8)> = Tally::new(); // (missing?, level): levels first, "none" last
    let mut total = Counts::default();
    let rank = |s: &str| suite_order.iter().position(|x| x == s).unwrap_or(usize::MAX);
    let dkey = |d: Option<u8>| (d.is_none(), d.unwrap_or(0));
    for r in records {
        let Some(f) = r.family else { continue };
        fam.counts.entry(f).or_default().add(r);
        suite_fam.counts.entry((rank(&r.suite), r.suite.clone(), f)).or_default().add(r);
        diff.counts.entry(dkey(r.difficulty)).or_default().add(r);
        total.add(r);
    }
    for u in unavailable {
        let Some(f) = u.family else { continue };
        *fam.unavailable.entry(f).or_default() += 1;
        *suite_fam.unavailable.entry((rank(&u.suite), u.suite.clone(), f)).or_default() += 1;
        *diff.unavailable.entry(dkey(u.difficulty)).or_default() += 1;
    }
    let row = |f: Family, (cell, unavailable): (Cell, u64)| FamilyRow { family: f, cell, unavailable };
    let rows: Vec<FamilyRow> = fam.keys().into_iter().map(|f| row(f, fam.cell(&f))).collect();
    let rates: Vec<f64> = rows.iter().filter(|r| r.cell.n > 0).map(|r| r.cell.success_rate).collect();
    let mut by_suite: Vec<SuiteFamilies> = Vec::new();
    for key in suite_fam.keys() {
        let (_, suite, f) = &key;
        if by_suite.last().map(|s| &s.suite) != Some(suite) {
            by_suite.push(SuiteFamilies { suite: suite.clone(), rows: Vec::new() });
        }
        by_suite.last_mut().expect("pushed above").rows.push(row(*f, suite_fam.cell(&key)));
    }
    let by_difficulty = diff
        .keys()
        .into_iter()
        .map(|k| {
            let (cell, unavailable) = diff.cell(&k);
            DifficultyRow { difficulty: (!k.0).then_some(k.1), cell, unavailable }
        })
        .collect();
    Some(FamilyTable {
        total_micro: total.cell(),
        total_macro: (!rates.is_empty()).then(|| rates.iter().sum::<f64>() / rates.len() as f64),
        macro_families: rates.len(),
        unavailable: unavailable.len() as u64,
        rows,
        by_suite,
        by_difficulty,
    })
}

#[derive(Default)]
struct Counts {
    s: u64,
    f: u64,
    e: u64,
    failures: BTreeMap<FailureClass, u64>,
}

impl Counts {
    fn add(&mut self, r: &EpisodeRecord) {
        match r.outcome {
            Outcome::Success => self.s += 1,
            Outcome::Failure => self.f += 1,
            Outcome::Error => self.e += 1,
        }
        if let Some(c) = r.failure {
            *self.failures.entry(c).or_default() += 1;
        }
    }
    fn cell(&self) -> Cell {
        Cell { failures: self.failures.clone(), ..Cell::from_counts(self.s, self.f, self.e) }
    }
}

/// `suite_order` fixes the row order (the suite definition's member order); `unavailable` are the
/// selected instances that could not run (they appear in the family table only).
pub fn aggregate<'a>(
    records: impl IntoIterator<Item = &'a EpisodeRecord>,
    suite_order: &[String],
    planned: usize,
    unavailable: &[Unavailable],
) -> Results {
    let records: Vec<&EpisodeRecord> = records.into_iter().collect();
    let mut per_task: BTreeMap<(String, usize), (String, Counts)> = BTreeMap::new();
    let mut per_suite: BTreeMap<String, Counts> = BTreeMap::new();
    let mut overall = Counts::default();
    let mut finished = 0;
    for r in &records {
        finished += 1;
        per_task.entry((r.suite.clone(), r.task_index)).or_insert_with(|| (r.task_name.clone(), Counts::default())).1.add(r);
        per_suite.entry(r.suite.clone()).or_default().add(r);
        overall.add(r);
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
            let mine: Vec<&EpisodeRecord> = records.iter().copied().filter(|r| &r.suite == s).collect();
            Some(SuiteRow { suite: s.clone(), cell: counts.cell(), tasks, cost: Cost::of(&mine) })
        })
        .collect();
    let families = family_table(&records, unavailable, suite_order);
    let liberopro = families.as_ref().and_then(ProTable::of);
    let cost = Cost::of(&records);
    Results { suites, overall: overall.cell(), cost, planned_episodes: planned, finished_episodes: finished, families, liberopro }
}

fn pct(x: f64) -> String {
    format!("{:5.1}", 100.0 * x)
}

fn row(label: &str, c: &Cell) -> String {
    let errors = if c.errors > 0 {
        let f = &c.errors_as_failures;
        format!(
            "  ({} errors not counted; {}% [{}, {}] as failures)",
            c.errors,
            pct(f.rate).trim(),
            pct(f.ci95[0]).trim(),
            pct(f.ci95[1]).trim()
        )
    } else {
        String::new()
    };
    if c.n == 0 {
        return format!("{label:<58} {:>4}/{:<4} {:>6}{errors}", 0, 0, "-");
    }
    format!(
        "{label:<58} {:>4}/{:<4} {}%  [{}, {}]{errors}",
        c.successes,
        c.n,
        pct(c.success_rate),
        pct(c.ci95[0]).trim(),
        pct(c.ci95[1]).trim()
    )
}

fn unavailable_note(n: u64) -> String {
    if n > 0 {
        format!("  + {n} unavailable")
    } else {
        String::new()
    }
}

/// The paper's LIBERO-Plus table: one row per family, then both totals, then per suite x family
/// and per difficulty level.
pub fn render_family_table(t: &FamilyTable) -> String {
    let mut out = String::new();
    out.push_str(&format!("{:<58} {:>9}  {:>6}  {}\n", "family", "succ/n", "rate", "Wilson 95% CI"));
    for r in &t.rows {
        out.push_str(&format!("{}{}\n", row(r.family.label(), &r.cell), unavailable_note(r.unavailable)));
    }
    out.push_str(&format!("{}{}\n", row("Total (micro: episode-weighted, official)", &t.total_micro), unavailable_note(t.unavailable)));
    match t.total_macro {
        Some(m) => out.push_str(&format!(
            "{:<58} {:>9}  {}%  (mean of {} families)\n",
            "Total (macro: mean of families)",
            "",
            pct(m),
            t.macro_families
        )),
        None => out.push_str("Total (macro: mean of families)                            no family evaluated\n"),
    }
    for s in &t.by_suite {
        for r in &s.rows {
            out.push_str(&format!(
                "{}{}\n",
                row(&format!("  {} / {}", s.suite, r.family.label()), &r.cell),
                unavailable_note(r.unavailable)
            ));
        }
    }
    if t.by_difficulty.iter().all(|d| d.difficulty.is_none()) {
        // No level known: a row "difficulty unknown" holding everything would only puzzle.
        out.push_str("  difficulty levels: none known (add --classification FILE: docs/liberoplus.md, \"Families\")\n");
        return out;
    }
    for d in &t.by_difficulty {
        let label = d.difficulty.map_or_else(|| "  difficulty unknown (not classified)".to_string(), |l| format!("  difficulty {l}"));
        out.push_str(&format!("{}{}\n", row(&label, &d.cell), unavailable_note(d.unavailable)));
    }
    out
}

/// LIBERO-PRO's layout: one line per suite, one column per dimension (rate, successes/n), Total.
pub fn render_pro_table(t: &ProTable) -> String {
    let mut out = format!("{:<16}", "LIBERO-PRO");
    for f in Family::LIBERO_PRO {
        out.push_str(&format!(" {:>16}", pro_column(f)));
    }
    out.push('\n');
    for s in &t.suites {
        out.push_str(&format!("{:<16}", s.suite));
        for r in &s.rows {
            let text = match (r.cell.n, r.unavailable) {
                (0, 0) => "-".to_string(),
                (0, u) => format!("- (+{u} unav.)"),
                (n, _) => format!("{}% {}/{n}", pct(r.cell.success_rate).trim(), r.cell.successes),
            };
            out.push_str(&format!(" {text:>16}"));
        }
        out.push('\n');
    }
    match t.total {
        Some(m) => out.push_str(&format!(
            "Total (mean of {} evaluated cells, as the leaderboard): {}%; episode-weighted: {}\n",
            t.total_cells,
            pct(m).trim(),
            row("", &t.total_micro).trim()
        )),
        None => out.push_str("Total: no cell evaluated\n"),
    }
    out
}

/// The table printed at the end of a run.
pub fn render_table(r: &Results) -> String {
    let mut out = String::new();
    out.push_str(&format!("{:<58} {:>9}  {:>6}  {}\n", "suite / task", "succ/n", "rate", "Wilson 95% CI"));
    for s in &r.suites {
        // Perturbation suites have thousands of instances: their breakdown is the family table.
        let tasks: &[TaskRow] = if r.families.is_some() { &[] } else { &s.tasks };
        for t in tasks {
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
    if let Some(f) = &r.families {
        out.push('\n');
        out.push_str(&render_family_table(f));
    }
    if let Some(p) = &r.liberopro {
        out.push('\n');
        out.push_str(&render_pro_table(p));
    }
    if !r.overall.failures.is_empty() {
        out.push_str(&format!("failures: {}\n", r.overall.failure_summary()));
    }
    if r.cost.episodes > 0 {
        out.push_str(&format!("cost: {}\n", r.cost.summary()));
    }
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
    fn cost_is_the_mean_per_episode_errors_included() {
        let mut recs = vec![
            rec("libero_goal", 0, 0, Outcome::Success),
            rec("libero_goal", 0, 1, Outcome::Error),
            rec("libero_10", 2, 0, Outcome::Failure),
        ];
        for (r, (wall, cpu, policy)) in
            recs.iter_mut().zip([(10.0, Some(14.0), Some(2.0)), (30.0, Some(40.0), None), (6.0, None, Some(1.0))])
        {
            (r.wall_s, r.worker_cpu_s, r.policy_s) = (wall, cpu, policy);
        }
        let r = aggregate(&recs, &["libero_goal".into(), "libero_10".into()], 3, &[]);
        let goal = &r.suites[0].cost;
        assert_eq!((goal.episodes, goal.wall_s_per_episode, goal.episodes_per_worker_hour), (2, 20.0, 180.0), "the error's 30 s count");
        assert_eq!(
            (goal.worker_cpu_s_per_episode, goal.policy_s_per_episode),
            (Some(27.0), Some(2.0)),
            "means over the episodes that recorded them"
        );
        assert_eq!(r.suites[1].cost.worker_cpu_s_per_episode, None, "no episode recorded it");
        assert_eq!((r.cost.episodes, r.cost.wall_s_per_episode), (3, 46.0 / 3.0));
        assert!(
            render_table(&r).contains("cost: 15.3 s/episode (235/worker-hour), worker 27.0 CPU-s, policy 1.50 s"),
            "{}",
            render_table(&r)
        );
    }

    #[test]
    fn difficulty_rows_are_shown_only_when_some_level_is_known() {
        let mut recs = vec![rec("libero_goal", 0, 0, Outcome::Success), rec("libero_goal", 1, 0, Outcome::Failure)];
        recs.iter_mut().for_each(|r| r.family = Some(Family::Camera));
        let table = render_table(&aggregate(&recs, &["libero_goal".into()], 2, &[]));
        assert!(
            table.contains("difficulty levels: none known (add --classification FILE") && !table.contains("difficulty unknown"),
            "{table}"
        );
        recs[0].difficulty = Some(2);
        let table = render_table(&aggregate(&recs, &["libero_goal".into()], 2, &[]));
        assert!(table.contains("  difficulty 2 ") && table.contains("difficulty unknown (not classified)"), "{table}");
    }

    #[test]
    fn counts_rates_and_errors() {
        let recs = vec![
            rec("libero_goal", 0, 0, Outcome::Success),
            rec("libero_goal", 0, 1, Outcome::Failure),
            rec("libero_goal", 1, 0, Outcome::Error),
            rec("libero_10", 2, 0, Outcome::Success),
        ];
        let r = aggregate(&recs, &["libero_goal".into(), "libero_10".into()], 5, &[]);
        assert_eq!(r.suites[0].suite, "libero_goal");
        assert_eq!(r.suites[0].cell.n, 2);
        assert_eq!(r.suites[0].cell.errors, 1);
        assert_eq!(r.suites[0].tasks[0].cell.success_rate, 0.5);
        assert_eq!(r.suites[0].tasks[1].cell.n, 0);
        assert_eq!(r.overall.successes, 2);
        assert_eq!(r.overall.n, 3);
        // Both ways: 1/2 over evaluated episodes of libero_goal, 1/3 with its error as a failure.
        let goal = &r.suites[0].cell;
        assert_eq!(goal.errors_as_failures.rate, 1.0 / 3.0);
        assert_eq!(goal.errors_as_failures.ci95, {
            let (lo, hi) = wilson(1, 3, Z95);
            [lo, hi]
        });
        assert_eq!((goal.error_rate.rate, r.suites[0].tasks[1].cell.error_rate.rate), (1.0 / 3.0, 1.0));
        assert_eq!(r.suites[1].cell.errors_as_failures.rate, r.suites[1].cell.success_rate, "no error: the same rate");
        assert_eq!(r.overall.errors_as_failures.rate, 0.5);
        let table = render_table(&r);
        assert!(table.contains("1 errors not counted; 33.3% [6.1, 79.2] as failures"), "{table}");
        assert_eq!((r.cost.episodes, r.cost.worker_cpu_s_per_episode, r.cost.policy_s_per_episode), (4, None, None));
        assert!(table.contains("incomplete: 4 of 5"), "{table}");
    }
}
