//! `results.csv`: one row per method x suite x task, plus one per suite (`ALL`).

use super::{difficulty_lines, family_lines, layout, suite_family_lines, RunData};
use crate::results::Cell;

fn field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The columns of a cell ([`COUNTS`]).
fn counts(c: &Cell) -> String {
    let f = &c.errors_as_failures;
    format!(
        "{},{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{}",
        c.n,
        c.successes,
        c.errors,
        c.success_rate,
        c.ci95[0],
        c.ci95[1],
        f.rate,
        f.ci95[0],
        f.ci95[1],
        c.error_rate.rate,
        c.failures.iter().map(|(class, n)| format!("{}={n}", class.as_str())).collect::<Vec<_>>().join(";")
    )
}

/// A cell's columns: the rate over evaluated episodes, then with errors counted as failures, the
/// error rate, and the failure classes (`never_reached=4;grasp_lost=1`, docs/reports.md).
const COUNTS: &str = "evaluated,successes,errors,success_rate,ci95_low,ci95_high,rate_errors_as_failures,errors_as_failures_ci95_low,errors_as_failures_ci95_high,error_rate,failures";

fn row(label: &str, suite: &str, task: &str, name: &str, c: &Cell) -> String {
    format!("{},{},{task},{},{}\n", field(label), field(suite), field(name), counts(c))
}

pub fn render(runs: &[RunData]) -> String {
    let mut s = format!("method,suite,task_index,task_name,{COUNTS}\n");
    for (suite, tasks) in layout(runs) {
        for r in runs {
            if let Some(row_) = r.suite(&suite) {
                s.push_str(&row(&r.label, &suite, "ALL", "ALL", &row_.cell));
            }
            for (idx, name) in &tasks {
                if let Some(t) = r.task(&suite, *idx) {
                    s.push_str(&row(&r.label, &suite, &idx.to_string(), name, &t.cell));
                }
            }
        }
    }
    s
}

/// `families.csv`: one row per method x family, suite x family and difficulty level, with the
/// unavailable counts; plus the macro Total.
pub fn render_families(runs: &[RunData]) -> String {
    let mut s = format!("method,group,key,{COUNTS},unavailable\n");
    for (group, lines) in
        [("family", family_lines(runs)), ("suite_family", suite_family_lines(runs)), ("difficulty", difficulty_lines(runs))]
    {
        for l in &lines {
            for (k, r) in runs.iter().enumerate() {
                if let Some((c, u)) = &l.cells[k] {
                    s.push_str(&format!("{},{group},{},{},{u}\n", field(&r.label), field(&l.label), counts(c)));
                }
            }
        }
    }
    for r in runs {
        if let Some(m) = super::family_macro(r) {
            s.push_str(&format!("{},total_macro,Total (macro),,,,{m:.6},,,,,,,,\n", field(&r.label)));
        }
    }
    // LIBERO-PRO: its leaderboard Total, and the clean suites' cells that give its "Ori" column.
    for g in super::pro_grids(runs) {
        let label = field(&g.run.label);
        if let Some(t) = g.table.total {
            s.push_str(&format!("{label},liberopro_total,Total (mean of {} cells),,,,{t:.6},,,,,,,,\n", g.table.total_cells));
        }
        for row in &g.table.suites {
            if let Some(c) = g.original(&row.suite) {
                s.push_str(&format!("{label},liberopro_original,{},{},0\n", field(&row.suite), counts(c)));
            }
        }
    }
    s
}
