//! `report.md`: the runs, the overall and per-suite table, and one per-task table per suite.

use super::{
    cell_text, difficulty_lines, family_cell_text, family_lines, family_macro, has_families, layout, pct, suite_family_lines, suite_mean,
    FamilyLine, Flagged, RunData,
};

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
    if has_families(runs) {
        s.push_str("\n## Perturbation families\n\nEvaluated instances only; `+N unavailable`: selected instances whose assets are not installed (never run, never failures). Total (micro) is the official episode-weighted LIBERO-Plus Total; Total (macro) the mean of the family rates.\n\n");
        s.push_str(&header(runs));
        s.push_str(&family_rows(&family_lines(runs)));
        let macros: Vec<String> = runs.iter().map(|r| family_macro(r).map_or("-".into(), pct)).collect();
        s.push_str(&format!("| Total (macro, mean of families) | {} |\n", macros.join(" | ")));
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

/// The instances the expert could not solve, with each run's outcome on each of them.
pub fn oracle_section(f: &Flagged) -> String {
    let mut s =
        format!("\n## Instances the expert could not solve ({} of {} episodes)\n\n{}\n\n", f.rows.len(), f.episodes, super::FLAGGED_NOTE);
    if f.rows.is_empty() {
        return s;
    }
    s.push_str(&format!("| instance | expert | {} |\n|---|---|{}\n", f.columns.join(" | "), "---|".repeat(f.columns.len())));
    for r in &f.rows {
        s.push_str(&format!("| {} | {} | {} |\n", r.instance, r.why, r.outcomes.join(" | ")));
    }
    s
}
