//! `results.csv`: one row per method x suite x task, plus one per suite (`ALL`).

use super::{layout, RunData};
use crate::results::Cell;

fn field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn row(label: &str, suite: &str, task: &str, name: &str, c: &Cell) -> String {
    format!(
        "{},{},{},{},{},{},{},{:.6},{:.6},{:.6}\n",
        field(label),
        field(suite),
        task,
        field(name),
        c.n,
        c.successes,
        c.errors,
        c.success_rate,
        c.ci95[0],
        c.ci95[1]
    )
}

pub fn render(runs: &[RunData]) -> String {
    let mut s = String::from("method,suite,task_index,task_name,evaluated,successes,errors,success_rate,ci95_low,ci95_high\n");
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
