//! `report.md`: the runs, the overall and per-suite table, and one per-task table per suite.

use super::{
    cell_text, difficulty_lines, family_cell_text, family_lines, family_macro, has_families, layout, pct, pro_grids, suite_family_lines,
    suite_mean, FamilyLine, Flagged, RunData,
};
use crate::perturb::Family;
use crate::results::pro_column;

fn family_rows(lines: &[FamilyLine]) -> String {
    lines.iter().map(|l| format!("| {} | {} |\n", l.label, l.cells.iter().map(family_cell_text).collect::<Vec<_>>().join(" | "))).collect()
}

fn header(runs: &[RunData]) -> String {
    let cols: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    format!("| | {} |\n|---|{}\n", cols.join(" | "), "---|".repeat(cols.len()))
}

pub fn render(runs: &[RunData]) -> String {
    let mut s = String::from("# fomo-eval report\n\nSuccess rate in %, Wilson 95% interval, (successes/evaluated). Episodes that ended in an error are not evaluated and are counted separately (`err`).\n\n## Runs\n\n");
    s.push_str("| method | run directory | suite | policy | episodes | status | fomo-eval | deviations from the protocol |\n|---|---|---|---|---|---|---|---|\n");
    for r in runs {
        let m = &r.manifest;
        let dev = if m.deviations.is_empty() { "none".to_string() } else { m.deviations.join("; ") };
        s.push_str(&format!(
            "| {} | `{}` | {} | `{}` | {}/{} | {} | {} ({}) | {} |\n",
            r.label,
            r.dir.display(),
            m.config.suite.name,
            m.policy.name,
            r.records.len(),
            r.results.planned_episodes,
            m.status,
            m.fomo_eval_version,
            &m.git_revision[..m.git_revision.len().min(12)],
            dev
        ));
    }
    for r in runs {
        for w in r.manifest.warnings() {
            s.push_str(&format!("\n> **Warning ({}):** {w}\n", r.label));
        }
    }
    s.push_str("\n## Overall\n\n");
    s.push_str(&header(runs));
    for (suite, _) in layout(runs) {
        let cells: Vec<String> = runs.iter().map(|r| r.suite(&suite).map_or("-".into(), |row| cell_text(&row.cell))).collect();
        s.push_str(&format!("| {suite} | {} |\n", cells.join(" | ")));
    }
    let overall: Vec<String> = runs.iter().map(|r| cell_text(&r.results.overall)).collect();
    s.push_str(&format!("| **all episodes (micro)** | {} |\n", overall.join(" | ")));
    let means: Vec<String> = runs.iter().map(|r| suite_mean(r).map_or("-".into(), pct)).collect();
    s.push_str(&format!("| **mean of suites (macro)** | {} |\n", means.join(" | ")));
    s.push_str(&cost_section(runs));
    s.push_str(&failure_section(runs));
    if has_families(runs) {
        s.push_str("\n## Perturbation families\n\nEvaluated instances only; `+N unavailable`: selected instances whose assets are not installed (never run, never failures). Total (micro) is the official episode-weighted LIBERO-Plus Total; Total (macro) the mean of the family rates.\n\n");
        s.push_str(&header(runs));
        s.push_str(&family_rows(&family_lines(runs)));
        let macros: Vec<String> = runs.iter().map(|r| family_macro(r).map_or("-".into(), pct)).collect();
        s.push_str(&format!("| Total (macro, mean of families) | {} |\n", macros.join(" | ")));
        s.push_str(&pro_sections(runs));
        s.push_str("\n### Per suite and family\n\n");
        s.push_str(&header(runs));
        s.push_str(&family_rows(&suite_family_lines(runs)));
        s.push_str("\n### Per difficulty level\n\n");
        s.push_str(&header(runs));
        s.push_str(&family_rows(&difficulty_lines(runs)));
        s.push_str("\nPer-instance results: `results.csv`.\n");
        return s;
    }
    for (suite, tasks) in layout(runs) {
        s.push_str(&format!("\n## {suite}: per task\n\n"));
        s.push_str(&header(runs));
        for (idx, name) in tasks {
            let cells: Vec<String> = runs.iter().map(|r| r.task(&suite, idx).map_or("-".into(), |t| cell_text(&t.cell))).collect();
            s.push_str(&format!("| {idx}: {name} | {} |\n", cells.join(" | ")));
        }
    }
    s
}

/// Why the episodes failed (rows: [`super::failure_rows`]); omitted when no run classified any.
fn failure_section(runs: &[RunData]) -> String {
    let Some(rows) = super::failure_rows(runs) else { return String::new() };
    let mut s = format!("\n## Why episodes failed\n\n{}\n\n", super::FAILURE_NOTE);
    s.push_str(&header(runs));
    for (label, cells) in rows {
        s.push_str(&format!("| {label} | {} |\n", cells.join(" | ")));
    }
    s
}

/// What the episodes cost, per suite (rows: [`super::cost_rows`]).
fn cost_section(runs: &[RunData]) -> String {
    let mut s = format!("\n## Cost\n\n{}\n\n", super::COST_NOTE);
    s.push_str(&header(runs));
    for (label, cells) in super::cost_rows(runs) {
        s.push_str(&format!("| {label} | {} |\n", cells.join(" | ")));
    }
    s
}

/// LIBERO-PRO's leaderboard layout, one table per LIBERO-PRO run: suites x dimensions, the clean
/// suite's rate beside them when the report has that run, and the leaderboard's Total.
fn pro_sections(runs: &[RunData]) -> String {
    let mut s = String::new();
    for g in pro_grids(runs) {
        s.push_str(&format!(
            "\n### LIBERO-PRO: {}\n\nEach cell: success rate in %, Wilson 95% interval, (successes/evaluated); `-`: nothing evaluated. Total: the mean of the evaluated cells, as LIBERO-PRO's leaderboard computes it.\n\n",
            g.run.label
        ));
        let heads: Vec<&str> = Family::LIBERO_PRO.iter().map(|f| pro_column(*f)).collect();
        let ori = g.original.is_some();
        s.push_str(&format!(
            "| suite | {}{} |\n|---|{}{}\n",
            heads.join(" | "),
            if ori { " | Ori" } else { "" },
            "---|".repeat(5),
            if ori { "---|" } else { "" }
        ));
        for row in &g.table.suites {
            let cells: Vec<String> = row.rows.iter().map(|r| family_cell_text(&Some((r.cell.clone(), r.unavailable)))).collect();
            let original = if ori { format!(" | {}", g.original(&row.suite).map_or("-".into(), cell_text)) } else { String::new() };
            s.push_str(&format!("| {} | {}{original} |\n", row.suite, cells.join(" | ")));
        }
        let total = g.table.total.map_or("-".into(), pct);
        s.push_str(&format!(
            "| **Total** | {total} (mean of {} cells); episode-weighted {} |\n",
            g.table.total_cells,
            cell_text(&g.table.total_micro)
        ));
        if let Some(o) = g.original {
            s.push_str(&format!("\nOri: run `{}` ({}).\n", o.dir.display(), o.label));
        }
    }
    s
}

/// The instances the expert could not solve, with each run's outcome on each of them; before them,
/// per task, each run's rate against the expert's ceiling.
pub fn oracle_section(f: &Flagged) -> String {
    let mut s = String::from("\n## Success against the expert's ceiling\n\nPer task: the run's success rate (%), of the expert's (the ceiling), and their ratio; where the expert solves none of the task's episodes, the task is marked: a zero there is no evidence against the policy.\n\n");
    s.push_str(&format!("| task | {} | expert |\n|---|{}---|\n", f.columns.join(" | "), "---|".repeat(f.columns.len())));
    for row in &f.ceilings {
        let cells: Vec<String> = (0..f.columns.len()).map(|k| row.text(k)).collect();
        let c = &row.ceiling;
        s.push_str(&format!("| {} | {} | {}/{} |\n", row.task, cells.join(" | "), c.solved, c.attempted));
    }
    s += &format!("\n## Instances the expert could not solve ({} of {} episodes)\n\n{}\n\n", f.rows.len(), f.episodes, super::FLAGGED_NOTE);
    if f.rows.is_empty() {
        return s;
    }
    s.push_str(&format!("| instance | expert | {} |\n|---|---|{}\n", f.columns.join(" | "), "---|".repeat(f.columns.len())));
    for r in &f.rows {
        s.push_str(&format!("| {} | {} | {} |\n", r.instance, r.why, r.outcomes.join(" | ")));
    }
    s
}
