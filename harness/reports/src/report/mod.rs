//! `fomo-eval report RUN [RUN ...]`: tables for papers and pages for people, from run directories
//! alone (run.json + episodes.jsonl). Several runs make a comparison: one row (LaTeX) or one column
//! (Markdown, HTML) per run.

mod csv;
pub mod html;
mod latex;
mod markdown;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::results::Cell;

pub use fomo_core::rundir::RunData;

/// Suites in the first run's order, then any others; tasks per suite with their names.
pub fn layout(runs: &[RunData]) -> Vec<(String, Vec<(usize, String)>)> {
    let mut out: Vec<(String, Vec<(usize, String)>)> = Vec::new();
    for run in runs {
        for s in &run.results.suites {
            let pos = match out.iter().position(|(name, _)| name == &s.suite) {
                Some(p) => p,
                None => {
                    out.push((s.suite.clone(), Vec::new()));
                    out.len() - 1
                }
            };
            for t in &s.tasks {
                if !out[pos].1.iter().any(|(i, _)| *i == t.task_index) {
                    out[pos].1.push((t.task_index, t.task_name.clone()));
                }
            }
        }
    }
    for (_, tasks) in &mut out {
        tasks.sort();
    }
    out
}

/// The macro mean of the suites' rates (what LIBERO papers print as "Avg."); None without suites.
pub fn suite_mean(run: &RunData) -> Option<f64> {
    let rates: Vec<f64> = run.results.suites.iter().filter(|s| s.cell.n > 0).map(|s| s.cell.success_rate).collect();
    (!rates.is_empty()).then(|| rates.iter().sum::<f64>() / rates.len() as f64)
}

pub fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// One row of a family table across runs: a cell and its unavailable count per run (None: the run
/// has no such row).
pub struct FamilyLine {
    pub label: String,
    pub cells: Vec<Option<(Cell, u64)>>,
}

/// Whether any run is of a perturbation suite (it then has the paper's family table).
pub fn has_families(runs: &[RunData]) -> bool {
    runs.iter().any(|r| r.results.families.is_some())
}

/// Family rows in the paper's order, then the official micro Total.
pub fn family_lines(runs: &[RunData]) -> Vec<FamilyLine> {
    let mut out: Vec<FamilyLine> = crate::perturb::Family::ALL
        .iter()
        .filter(|f| runs.iter().any(|r| r.results.families.as_ref().is_some_and(|t| t.rows.iter().any(|x| x.family == **f))))
        .map(|f| FamilyLine {
            label: f.label().to_string(),
            cells: runs
                .iter()
                .map(|r| r.results.families.as_ref()?.rows.iter().find(|x| x.family == *f).map(|x| (x.cell.clone(), x.unavailable)))
                .collect(),
        })
        .collect();
    out.push(FamilyLine {
        label: "Total (micro, official)".into(),
        cells: runs.iter().map(|r| r.results.families.as_ref().map(|t| (t.total_micro.clone(), t.unavailable))).collect(),
    });
    out
}

/// Per suite x family rows, in the first run's order, then any others.
pub fn suite_family_lines(runs: &[RunData]) -> Vec<FamilyLine> {
    let mut keys: Vec<(String, crate::perturb::Family)> = Vec::new();
    for r in runs {
        for s in r.results.families.iter().flat_map(|t| &t.by_suite) {
            for x in &s.rows {
                if !keys.contains(&(s.suite.clone(), x.family)) {
                    keys.push((s.suite.clone(), x.family));
                }
            }
        }
    }
    keys.into_iter()
        .map(|(suite, f)| FamilyLine {
            label: format!("{suite} / {}", f.label()),
            cells: runs
                .iter()
                .map(|r| {
                    let s = r.results.families.as_ref()?.by_suite.iter().find(|s| s.suite == suite)?;
                    s.rows.iter().find(|x| x.family == f).map(|x| (x.cell.clone(), x.unavailable))
                })
                .collect(),
        })
        .collect()
}

/// Per difficulty level rows (levels 1-5, then "unknown").
pub fn difficulty_lines(runs: &[RunData]) -> Vec<FamilyLine> {
    let mut levels: Vec<Option<u8>> =
        runs.iter().flat_map(|r| r.results.families.iter().flat_map(|t| t.by_difficulty.iter().map(|d| d.difficulty))).collect();
    levels.sort_by_key(|d| (d.is_none(), *d));
    levels.dedup();
    levels
        .into_iter()
        .map(|d| FamilyLine {
            label: d.map_or_else(|| "difficulty unknown".to_string(), |l| format!("difficulty {l}")),
            cells: runs
                .iter()
                .map(|r| {
                    r.results.families.as_ref()?.by_difficulty.iter().find(|x| x.difficulty == d).map(|x| (x.cell.clone(), x.unavailable))
                })
                .collect(),
        })
        .collect()
}

/// One run's LIBERO-PRO table, and the clean LIBERO run of the same policy in the report that gives
/// its "Ori" column (the leaderboard's original-suite numbers), if there is one.
pub struct ProGrid<'a> {
    pub run: &'a RunData,
    pub table: &'a crate::results::ProTable,
    pub original: Option<&'a RunData>,
}

impl ProGrid<'_> {
    /// The clean LIBERO rate of `suite` from the paired run.
    pub fn original(&self, suite: &str) -> Option<&Cell> {
        self.original?.suite(suite).map(|s| &s.cell)
    }
}

/// Every LIBERO-PRO run's grid, in report order. A run is the original of a LIBERO-PRO run when
/// it is a plain LIBERO run (no family table) of the same policy sharing at least one suite.
pub fn pro_grids(runs: &[RunData]) -> Vec<ProGrid<'_>> {
    runs.iter()
        .filter_map(|r| {
            let table = r.results.liberopro.as_ref()?;
            let original = runs.iter().find(|o| {
                o.results.families.is_none()
                    && o.manifest.policy.name == r.manifest.policy.name
                    && table.suites.iter().any(|s| o.suite(&s.suite).is_some())
            });
            Some(ProGrid { run: r, table, original })
        })
        .collect()
}

/// The mean of the family rates (macro Total) of a run, if it has a family table.
pub fn family_macro(run: &RunData) -> Option<f64> {
    run.results.families.as_ref()?.total_macro
}

/// `cell_text` plus the unavailable count.
pub fn family_cell_text(c: &Option<(Cell, u64)>) -> String {
    match c {
        None => "-".into(),
        Some((cell, u)) => {
            let base = if cell.n == 0 {
                format!("- (0/0{})", if cell.errors > 0 { format!(", {} err", cell.errors) } else { String::new() })
            } else {
                cell_text(cell)
            };
            if *u > 0 {
                format!("{base} +{u} unavailable")
            } else {
                base
            }
        }
    }
}

/// "80.0 [49.0, 94.3] (8/10)", with errors when there were any.
pub fn cell_text(c: &Cell) -> String {
    let errors = if c.errors > 0 { format!(", {} err; {} as failures", c.errors, pct(c.errors_as_failures.rate)) } else { String::new() };
    format!("{} [{}, {}] ({}/{}{errors})", pct(c.success_rate), pct(c.ci95[0]), pct(c.ci95[1]), c.successes, c.n)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Markdown,
    Html,
    Latex,
    Csv,
}

impl std::str::FromStr for Format {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s {
            "md" | "markdown" => Format::Markdown,
            "html" => Format::Html,
            "latex" | "tex" => Format::Latex,
            "csv" => Format::Csv,
            other => bail!("unknown report format {other:?} (md, html, latex, csv)"),
        })
    }
}

/// Beside the failure table of every format.
pub const FAILURE_NOTE: &str = "From the simulator's privileged state (never shown to the policy): the first class that holds of goal_undone, never_reached, wrong_object, never_grasped, not_lifted, grasp_lost, placed_short, timed_out_while_progressing, stalled; harness_error for episodes that were not evaluated (docs/reports.md).";

/// Beside the cost table of every format.
pub const COST_NOTE: &str = "Per finished episode (errors included): wall seconds in its worker (episodes one worker finishes per hour), the worker process's CPU-core-seconds, seconds waiting for the policy (cost.json).";

/// The failure classes per suite (bold label) and task, or per family for perturbation suites:
/// one text per run ("12 never_reached, 3 grasp_lost", `-` where none). None when no run's
/// journal classified any episode.
pub fn failure_rows(runs: &[RunData]) -> Option<Vec<(String, Vec<String>)>> {
    if runs.iter().all(|r| r.results.overall.failures.is_empty()) {
        return None;
    }
    let text = |c: Option<&Cell>| c.map(Cell::failure_summary).filter(|t| !t.is_empty()).unwrap_or_else(|| "-".into());
    let mut rows = Vec::new();
    for (suite, tasks) in layout(runs) {
        rows.push((format!("**{suite}**"), runs.iter().map(|r| text(r.suite(&suite).map(|x| &x.cell))).collect()));
        if !has_families(runs) {
            for (idx, name) in tasks {
                rows.push((format!("{idx}: {name}"), runs.iter().map(|r| text(r.task(&suite, idx).map(|t| &t.cell))).collect()));
            }
        }
    }
    if has_families(runs) {
        for l in family_lines(runs) {
            rows.push((l.label.clone(), l.cells.iter().map(|c| text(c.as_ref().map(|(cell, _)| cell))).collect()));
        }
    }
    Some(rows)
}

/// The cost per suite and over all episodes, one text per run (`Cost::summary`).
pub fn cost_rows(runs: &[RunData]) -> Vec<(String, Vec<String>)> {
    let mut rows: Vec<(String, Vec<String>)> = layout(runs)
        .into_iter()
        .map(|(suite, _)| {
            let cells = runs.iter().map(|r| r.suite(&suite).map_or("-".into(), |row| row.cost.summary())).collect();
            (suite, cells)
        })
        .collect();
    rows.push(("**all episodes**".into(), runs.iter().map(|r| r.results.cost.summary()).collect()));
    rows
}

/// Beside every flagged list: why a failure there is no evidence against a policy.
pub const FLAGGED_NOTE: &str = "The oracle (expert) column is the privileged scripted expert's success rate on the same instances (fomo-eval validate, docs/expert.md): a ceiling, not a policy. A policy's failure on an instance below is not evidence against it.";

/// With `report --oracle`: the instances the expert could not solve and each run's outcome on
/// the very same instance (task, trial, init state, seed).
pub struct Flagged {
    /// Episodes the oracle ran.
    pub episodes: usize,
    /// The runs' labels.
    pub columns: Vec<String>,
    pub rows: Vec<FlaggedRow>,
    /// Per task the expert attempted: its ceiling and each run's rate against it.
    pub ceilings: Vec<CeilingRow>,
}

/// One task under `report --oracle`: the expert's ceiling there and each run's success rate
/// divided by it (None where the run has no evaluated episode of the task, or the ceiling is 0).
pub struct CeilingRow {
    pub task: String,
    pub ceiling: crate::solvability::Ceiling,
    pub rates: Vec<Option<(f64, Option<f64>)>>,
}

impl CeilingRow {
    /// "54.0 of 90.0 (0.60)", "10.0 (expert 0/10: cannot solve)", or "-".
    pub fn text(&self, k: usize) -> String {
        let c = &self.ceiling;
        match self.rates[k] {
            None => "-".into(),
            Some((rate, Some(ratio))) => format!("{} of {} ({ratio:.2})", pct(rate), pct(c.ceiling)),
            Some((rate, None)) => format!("{} (expert {}/{}: cannot solve)", pct(rate), c.solved, c.attempted),
        }
    }
}

pub struct FlaggedRow {
    pub instance: String,
    /// The expert's failure phase or error class.
    pub why: String,
    /// Per run: its outcome on the instance, `-` where it did not run it.
    pub outcomes: Vec<String>,
}

pub fn flagged_instances(runs: &[RunData], oracle: &crate::solvability::Solvability) -> Flagged {
    let o = &oracle.overall;
    let rows = oracle
        .unsolved
        .iter()
        .map(|u| FlaggedRow {
            instance: format!("{} task {} trial {}", u.suite, u.task_index, u.trial),
            why: u.why.clone(),
            outcomes: runs
                .iter()
                .map(|r| {
                    r.records
                        .iter()
                        .find(|e| {
                            e.suite == u.suite
                                && e.task_index == u.task_index
                                && e.trial == u.trial
                                && e.init_state_index == u.init_state_index
                                && e.seed == u.seed
                        })
                        .map_or("-".to_string(), |e| format!("{:?}", e.outcome).to_lowercase())
                })
                .collect(),
        })
        .collect();
    let ceilings = oracle
        .tasks
        .iter()
        .filter(|t| t.ceiling.attempted > 0)
        .map(|t| CeilingRow {
            task: format!("{} {}: {}", t.suite, t.task_index, t.task_name),
            ceiling: t.ceiling.clone(),
            rates: runs
                .iter()
                .map(|r| {
                    let cell = &r.task(&t.suite, t.task_index)?.cell;
                    (cell.n > 0).then(|| (cell.success_rate, (t.ceiling.solved > 0).then(|| cell.success_rate / t.ceiling.ceiling)))
                })
                .collect(),
        })
        .collect();
    Flagged {
        episodes: (o.attempted + o.unsupported + o.no_grasp + o.errors) as usize,
        columns: runs.iter().map(|r| r.label.clone()).collect(),
        rows,
        ceilings,
    }
}

/// The run directories, each with its label (`labels`, one per run, else the policy spec); a
/// partial run (a merge made with --allow-missing) says so in its label, so that every table of
/// every format, LaTeX and CSV included, shows it wherever the run's name appears.
pub fn load_runs(dirs: &[PathBuf], labels: &[String]) -> Result<Vec<RunData>> {
    if dirs.is_empty() {
        bail!("give at least one run directory");
    }
    if !labels.is_empty() && labels.len() != dirs.len() {
        bail!("{} labels for {} runs", labels.len(), dirs.len());
    }
    let mut runs = Vec::with_capacity(dirs.len());
    for (i, d) in dirs.iter().enumerate() {
        let mut run = RunData::load(d).with_context(|| format!("run {}", d.display()))?;
        if let Some(l) = labels.get(i) {
            run.label = l.clone();
        }
        let r = &run.results;
        if r.finished_episodes < r.planned_episodes {
            run.label = format!("{} (incomplete: {}/{} episodes)", run.label, r.finished_episodes, r.planned_episodes);
        }
        runs.push(run);
    }
    Ok(runs)
}

/// Writes the requested formats into `out`; returns the files written.
/// `oracle`: a `fomo-eval validate` run of the same suite; it becomes the last column (the
/// expert's ceiling) and the Markdown and HTML reports flag the instances it could not solve.
pub fn write(dirs: &[PathBuf], labels: &[String], formats: &[Format], out: &Path, oracle: Option<&Path>) -> Result<Vec<PathBuf>> {
    let mut runs = load_runs(dirs, labels)?;
    let mut flagged = None;
    if let Some(dir) = oracle {
        let mut o = RunData::load(dir).with_context(|| format!("oracle run {}", dir.display()))?;
        if o.manifest.policy.name != "expert" {
            bail!("--oracle {} is not a `fomo-eval validate` run (its policy is {})", dir.display(), o.manifest.policy.name);
        }
        let (theirs, ours) = (&o.manifest.config.suite.name, &runs[0].manifest.config.suite.name);
        if theirs != ours {
            bail!("--oracle {} validated suite {theirs}, the report's first run is of suite {ours}", dir.display());
        }
        o.label = "oracle (expert)".into();
        flagged = Some(flagged_instances(&runs, &crate::solvability::from_records(&o.records)));
        runs.push(o);
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::new();
    for f in formats {
        let (name, text) = match f {
            Format::Markdown => {
                ("report.md", markdown::render(&runs) + &flagged.as_ref().map(markdown::oracle_section).unwrap_or_default())
            }
            Format::Html => ("report.html", html::render(&runs, flagged.as_ref(), out)),
            Format::Latex => ("table.tex", latex::render(&runs)),
            Format::Csv => ("results.csv", csv::render(&runs)),
        };
        if *f == Format::Csv && has_families(&runs) {
            let path = out.join("families.csv");
            std::fs::write(&path, csv::render_families(&runs)).with_context(|| format!("cannot write {}", path.display()))?;
            written.push(path);
        }
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use fomo_core::journal::{EpisodeRecord, Outcome};

    /// A run directory with a real manifest (the test fixture's) and a constructed journal:
    /// `counts[(suite, task)] = (successes, failures, errors)`.
    pub fn constructed_run(dir: &Path, policy: &str, counts: &[(&str, usize, u32, u32, u32)]) -> RunData {
        constructed_family_run(dir, policy, counts, &|_| None, &[])
    }

    /// As [`constructed_run`], with a family and difficulty per task and unavailable instances
    /// (suite, task, family, difficulty) in the manifest.
    pub fn constructed_family_run(
        dir: &Path,
        policy: &str,
        counts: &[(&str, usize, u32, u32, u32)],
        family: &dyn Fn(usize) -> Option<(crate::perturb::Family, Option<u8>)>,
        unavailable: &[(&str, usize, crate::perturb::Family, Option<u8>)],
    ) -> RunData {
        std::fs::create_dir_all(dir).unwrap();
        let mut m: serde_json::Value = serde_json::from_str(include_str!("../../../../tests/fixtures/run_manifest.json")).unwrap();
        m["policy"]["name"] = policy.into();
        let missing: Vec<crate::plan::Unavailable> = unavailable
            .iter()
            .map(|&(suite, task, f, d)| crate::plan::Unavailable {
                suite: suite.into(),
                task_index: task,
                task_name: format!("task_{task}"),
                family: Some(f),
                difficulty: d,
                missing_assets: vec!["scenes/x.xml".into()],
            })
            .collect();
        m["unavailable"] = serde_json::to_value(missing).unwrap();
        std::fs::write(dir.join("run.json"), serde_json::to_string(&m).unwrap()).unwrap();
        let mut lines = String::new();
        for &(suite, task, s, f, e) in counts {
            let outcomes = std::iter::repeat_n(Outcome::Success, s as usize)
                .chain(std::iter::repeat_n(Outcome::Failure, f as usize))
                .chain(std::iter::repeat_n(Outcome::Error, e as usize));
            for (trial, o) in outcomes.enumerate() {
                let rec = EpisodeRecord {
                    suite: suite.into(),
                    task_index: task,
                    task_name: format!("task_{task}"),
                    instruction: "do it".into(),
                    trial: trial as u32,
                    init_state_index: trial,
                    seed: 7,
                    outcome: o,
                    success: o == Outcome::Success,
                    steps: 50 + 10 * trial,
                    max_steps: 220,
                    wall_s: 1.0,
                    error: (o == Outcome::Error).then(|| "worker crashed".into()),
                    frames_sha256: "00".into(),
                    final_state_sha256: "00".into(),
                    attempts: 1,
                    worker: "w0".into(),
                    family: family(task).map(|x| x.0),
                    difficulty: family(task).and_then(|x| x.1),
                    perturbation: None,
                    expert_phase: None,
                    env_built: None,
                    drawn_scene: None,
                    start_state_sha256: None,
                    worker_cpu_s: None,
                    policy_s: None,
                    goal: None,
                    failure: None,
                };
                lines.push_str(&serde_json::to_string(&rec).unwrap());
                lines.push('\n');
            }
        }
        std::fs::write(dir.join("episodes.jsonl"), lines).unwrap();
        RunData::load(dir).unwrap()
    }

    #[test]
    fn tables_carry_the_right_numbers() {
        let tmp = tempfile::tempdir().unwrap();
        let a = constructed_run(&tmp.path().join("a"), "method-a", &[("libero_spatial", 0, 8, 2, 0), ("libero_spatial", 1, 0, 10, 1)]);
        let b = constructed_run(&tmp.path().join("b"), "method-b", &[("libero_spatial", 0, 10, 0, 0), ("libero_spatial", 1, 5, 5, 0)]);
        assert_eq!(a.results.overall.n, 20, "errors are not evaluated episodes");
        let runs = vec![a, b];
        let md = markdown::render(&runs);
        assert!(md.contains("80.0 [49.0, 94.3] (8/10)"), "{md}");
        assert!(md.contains("0.0 [0.0, 27.8] (0/10, 1 err; 0.0 as failures)"), "{md}");
        assert!(md.contains("40.0 [21.9, 61.3] (8/20, 1 err; 38.1 as failures)"), "{md}");
        let tex = latex::render(&runs);
        assert!(tex.contains("\\toprule") && tex.contains("method-a & 40.0 {\\scriptsize [21.9, 61.3]} & 40.0 \\\\"), "{tex}");
        assert!(tex.contains("method-b & 75.0 {\\scriptsize [53.1, 88.8]} & 75.0 \\\\"), "{tex}");
        let csv = csv::render(&runs);
        // Task 1 of method-a: 0/10 and 1 error, so 0/11 with it as a failure and 1/11 errors.
        assert!(
            csv.lines()
                .any(|l| l == "method-a,libero_spatial,1,task_1,10,0,1,0.000000,0.000000,0.277533,0.000000,0.000000,0.258833,0.090909,"),
            "{csv}"
        );
        assert!(
            csv.lines()
                .any(|l| l == "method-a,libero_spatial,0,task_0,10,8,0,0.800000,0.490162,0.943318,0.800000,0.490162,0.943318,0.000000,"),
            "{csv}"
        );
        assert!(
            csv.lines()
                .any(|l| l == "method-b,libero_spatial,ALL,ALL,20,15,0,0.750000,0.531299,0.888138,0.750000,0.531299,0.888138,0.000000,"),
            "{csv}"
        );
        let html = html::render(&runs, None, tmp.path());
        assert!(
            html.starts_with("<!DOCTYPE html>") && html.contains("<svg") && !html.contains("http://") && !html.contains("https://"),
            "self-contained"
        );
        assert!(html.contains("method-b") && html.contains("75.0"));
    }

    /// `report --oracle`: the instances the expert failed, with each run's outcome on exactly
    /// that instance, in the Markdown and the HTML report alike.
    #[test]
    fn instances_the_expert_failed_are_flagged_in_markdown_and_html() {
        let tmp = tempfile::tempdir().unwrap();
        // Expert: task 0 trials 0-1 solved, trial 2 failed; task 1 trial 0 an error; task 2 never solved.
        let oracle = constructed_run(
            &tmp.path().join("o"),
            "expert",
            &[("libero_spatial", 0, 2, 1, 0), ("libero_spatial", 1, 0, 0, 1), ("libero_spatial", 2, 0, 2, 0)],
        );
        let a = constructed_run(
            &tmp.path().join("a"),
            "method-a",
            &[("libero_spatial", 0, 3, 0, 0), ("libero_spatial", 1, 0, 1, 0), ("libero_spatial", 2, 1, 1, 0)],
        );
        let f = flagged_instances(std::slice::from_ref(&a), &crate::solvability::from_records(&oracle.records));
        assert_eq!(f.episodes, 6);
        let rows: Vec<(&str, &str)> = f.rows.iter().map(|r| (r.instance.as_str(), r.outcomes[0].as_str())).collect();
        assert_eq!(
            rows,
            [
                ("libero_spatial task 0 trial 2", "success"),
                ("libero_spatial task 1 trial 0", "failure"),
                ("libero_spatial task 2 trial 0", "success"),
                ("libero_spatial task 2 trial 1", "failure")
            ]
        );
        // Against the ceiling: task 0's 3/3 of the expert's 2/3; task 1 (only an expert error) has
        // no ceiling; task 2 the expert never solves, so it is marked instead of divided by zero.
        let ceilings: Vec<(&str, String)> = f.ceilings.iter().map(|c| (c.task.as_str(), c.text(0))).collect();
        assert_eq!(
            ceilings,
            [
                ("libero_spatial 0: task_0", "100.0 of 66.7 (1.50)".to_string()),
                ("libero_spatial 2: task_2", "50.0 (expert 0/2: cannot solve)".to_string())
            ]
        );
        let md = markdown::oracle_section(&f);
        assert!(md.contains("(4 of 6 episodes)") && md.contains("| libero_spatial task 0 trial 2 |"), "{md}");
        assert!(md.contains("| libero_spatial 2: task_2 | 50.0 (expert 0/2: cannot solve) | 0/2 |"), "{md}");
        let html = html::render(&[a], Some(&f), tmp.path());
        assert!(html.contains("<h2>Instances the expert could not solve (4 of 6 episodes)</h2>"), "{html}");
        assert!(html.contains("<h2>Success against the expert's ceiling</h2>") && html.contains("<td>100.0 of 66.7 (1.50)</td>"), "{html}");
        assert!(html.contains("<tr><td>libero_spatial task 1 trial 0</td>") && html.contains("<td>failure</td>"), "{html}");
    }

    #[test]
    fn a_random_weight_checkpoint_is_named_in_every_report() {
        let tmp = tempfile::tempdir().unwrap();
        let mut a = constructed_run(&tmp.path().join("a"), "demo", &[("libero_spatial", 0, 0, 3, 0)]);
        assert!(a.manifest.warnings().is_empty());
        a.manifest.policy_details = serde_json::json!({"checkpoint": "runs/demo-fomovla", "random_weights": true});
        let runs = vec![a];
        let md = markdown::render(&runs);
        assert!(md.contains("> **Warning (demo):** the policy's checkpoint has RANDOM weights"), "{md}");
        let html = html::render(&runs, None, tmp.path());
        assert!(
            html.contains("<b>Warning (demo):</b> the policy&#39;s checkpoint has RANDOM weights")
                || html.contains("<b>Warning (demo):</b> the policy's checkpoint has RANDOM weights"),
            "{html}"
        );
    }

    #[test]
    fn failure_classes_and_costs_reach_every_format() {
        use fomo_core::failure::FailureClass;
        let tmp = tempfile::tempdir().unwrap();
        let mut a = constructed_run(&tmp.path().join("a"), "method-a", &[("libero_spatial", 0, 1, 2, 0)]);
        for r in a.records.iter_mut().filter(|r| !r.success) {
            (r.failure, r.worker_cpu_s) = (Some(FailureClass::NeverReached), Some(3.0));
        }
        a.results = crate::results::aggregate(&a.records, &["libero_spatial".into()], 3, &[]);
        let runs = vec![a];
        let csv = csv::render(&runs);
        assert!(csv.lines().any(|l| l.starts_with("method-a,libero_spatial,0,task_0,3,1,0,") && l.ends_with(",never_reached=2")), "{csv}");
        let md = markdown::render(&runs);
        assert!(md.contains("## Why episodes failed") && md.contains("| 0: task_0 | 2 never_reached |"), "{md}");
        assert!(md.contains("## Cost") && md.contains("worker 3.0 CPU-s"), "{md}");
        let html = html::render(&runs, None, tmp.path());
        assert!(html.contains("<h2>Why episodes failed</h2>") && html.contains("<td>0: task_0</td><td>2 never_reached</td>"), "{html}");
        assert!(html.contains("<h2>Cost</h2>") && html.contains("<td><b>all episodes</b></td>"), "{html}");
        let tex = latex::render(&runs);
        assert!(tex.contains("Method & never\\_reached \\\\") && tex.contains("method-a & 2 (100\\%) \\\\"), "{tex}");
    }

    #[test]
    fn family_tables_carry_the_right_numbers() {
        use crate::perturb::Family;
        let tmp = tempfile::tempdir().unwrap();
        let fam = |t: usize| Some(if t == 0 { (Family::Camera, Some(1)) } else { (Family::Noise, Some(3)) });
        let run = constructed_family_run(
            &tmp.path().join("a"),
            "m",
            &[("libero_spatial", 0, 8, 2, 0), ("libero_goal", 1, 3, 1, 1)],
            &fam,
            &[("libero_goal", 2, Family::Light, Some(5)), ("libero_goal", 3, Family::Light, Some(5))],
        );
        let t = run.results.families.as_ref().expect("a family table");
        assert_eq!((t.total_micro.successes, t.total_micro.n, t.unavailable), (11, 14, 2));
        assert!((t.total_macro.unwrap() - 0.775).abs() < 1e-12, "mean of 80% and 75%; Light has nothing evaluated");
        let runs = vec![run];
        let md = markdown::render(&runs);
        assert!(md.contains("| Camera | 80.0 [49.0, 94.3] (8/10) |"), "{md}");
        assert!(md.contains("| Noise | 75.0 [30.1, 95.4] (3/4, 1 err; 60.0 as failures) |"), "{md}");
        assert!(md.contains("| Light | - (0/0) +2 unavailable |"), "{md}");
        assert!(md.contains("| Total (micro, official) | 78.6 [52.4, 92.4] (11/14, 1 err; 73.3 as failures) +2 unavailable |"), "{md}");
        assert!(md.contains("| Total (macro, mean of families) | 77.5 |"), "{md}");
        assert!(md.contains("| libero_goal / Light | - (0/0) +2 unavailable |"), "{md}");
        assert!(md.contains("| difficulty 5 | - (0/0) +2 unavailable |"), "{md}");
        assert!(!md.contains(": per task"), "10,030 instances are not listed one table row each: {md}");
        let tex = latex::render(&runs);
        assert!(tex.contains("Method & Camera & Light & Noise & Total \\\\"), "{tex}");
        assert!(
            tex.contains(
                "m & 80.0 {\\scriptsize [49.0, 94.3]} & -- & 75.0 {\\scriptsize [30.1, 95.4]} & 78.6 {\\scriptsize [52.4, 92.4]} \\\\"
            ),
            "{tex}"
        );
        let fcsv = csv::render_families(&runs);
        assert!(
            fcsv.lines().any(|l| l == "m,family,Camera,10,8,0,0.800000,0.490162,0.943318,0.800000,0.490162,0.943318,0.000000,,0"),
            "{fcsv}"
        );
        assert!(fcsv.lines().any(|l| l.starts_with("m,family,Light,0,0,0,") && l.ends_with(",2")), "{fcsv}");
        let header_fields = fcsv.lines().next().unwrap().split(',').count();
        assert!(fcsv.lines().all(|l| l.matches(',').count() + 1 >= header_fields), "every row has every column: {fcsv}");
        assert!(fcsv.lines().any(|l| l == "m,total_macro,Total (macro),,,,0.775000,,,,,,,,"), "{fcsv}");
        let html = html::render(&runs, None, tmp.path());
        assert!(html.contains("Per perturbation family") && html.contains("Light (+2 unavailable)"), "{html}");
    }
}
