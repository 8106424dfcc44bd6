//! `report.html`: one self-contained page (inline CSS and SVG, no script, nothing fetched at view
//! time): the runs, per-suite and per-task success bars with Wilson whiskers, and the distribution
//! of episode lengths.

use super::{
    cell_text, difficulty_lines, family_lines, has_families, layout, pct, suite_family_lines, suite_mean, FamilyLine, Flagged, RunData,
};

/// LIBERO-PRO's leaderboard layout per LIBERO-PRO run: suites x dimensions (+ Ori), and Total.
fn pro_tables(runs: &[RunData]) -> String {
    let mut s = String::new();
    for g in super::pro_grids(runs) {
        s.push_str(&format!(
            "<h2>LIBERO-PRO: {}</h2>\n<p>Success rate in %, Wilson 95% interval, (successes/evaluated). Total: the mean of the evaluated cells, as LIBERO-PRO's leaderboard computes it.</p>\n<table><tr><th>suite</th>",
            esc(&g.run.label)
        ));
        for f in crate::perturb::Family::LIBERO_PRO {
            s.push_str(&format!("<th>{}</th>", crate::results::pro_column(f)));
        }
        if g.original.is_some() {
            s.push_str("<th>Ori</th>");
        }
        s.push_str("</tr>\n");
        for row in &g.table.suites {
            s.push_str(&format!("<tr><td>{}</td>", esc(&row.suite)));
            for r in &row.rows {
                s.push_str(&format!("<td>{}</td>", esc(&super::family_cell_text(&Some((r.cell.clone(), r.unavailable))))));
            }
            if g.original.is_some() {
                s.push_str(&format!("<td>{}</td>", esc(&g.original(&row.suite).map_or("-".into(), cell_text))));
            }
            s.push_str("</tr>\n");
        }
        s.push_str(&format!(
            "<tr><th>Total</th><td colspan=\"5\">{} (mean of {} cells); episode-weighted {}</td></tr></table>\n",
            g.table.total.map_or("-".into(), pct),
            g.table.total_cells,
            esc(&cell_text(&g.table.total_micro))
        ));
    }
    s
}

fn family_bars(lines: &[FamilyLine]) -> String {
    let rows: Vec<(String, Vec<Option<Cell>>)> = lines
        .iter()
        .map(|l| {
            let unavailable: u64 = l.cells.iter().flatten().map(|(_, u)| *u).max().unwrap_or(0);
            let label = if unavailable > 0 { format!("{} (+{unavailable} unavailable)", l.label) } else { l.label.clone() };
            (label, l.cells.iter().map(|c| c.as_ref().filter(|(c, _)| c.n > 0).map(|(c, _)| c.clone())).collect())
        })
        .collect();
    bars(&rows)
}
use crate::results::Cell;

const COLORS: [&str; 6] = ["#3b6ea8", "#d1793b", "#4f9a5b", "#a8478f", "#8c8c3b", "#5b5b5b"];

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Horizontal bars, one group per row label, one bar per run, each with its interval whisker.
fn bars(rows: &[(String, Vec<Option<Cell>>)]) -> String {
    let (left, width, bar, gap) = (260.0, 420.0, 12.0, 8.0);
    let runs = rows.first().map_or(0, |r| r.1.len()).max(1);
    let group = bar * runs as f64 + gap;
    let height = 30.0 + group * rows.len() as f64;
    let mut s = format!("<svg width=\"{}\" height=\"{height}\" role=\"img\">", left + width + 80.0);
    for tick in [0, 25, 50, 75, 100] {
        let x = left + width * tick as f64 / 100.0;
        s.push_str(&format!(
            "<line x1=\"{x}\" y1=\"18\" x2=\"{x}\" y2=\"{height}\" stroke=\"#ddd\"/><text x=\"{x}\" y=\"12\" font-size=\"10\" text-anchor=\"middle\">{tick}%</text>"
        ));
    }
    for (i, (label, cells)) in rows.iter().enumerate() {
        let y0 = 22.0 + group * i as f64;
        s.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" font-size=\"11\" text-anchor=\"end\">{}</text>",
            left - 6.0,
            y0 + bar * runs as f64 / 2.0 + 4.0,
            esc(label)
        ));
        for (k, c) in cells.iter().enumerate() {
            let Some(c) = c else { continue };
            let y = y0 + bar * k as f64;
            let w = width * c.success_rate;
            let (lo, hi) = (left + width * c.ci95[0], left + width * c.ci95[1]);
            let color = COLORS[k % COLORS.len()];
            s.push_str(&format!(
                "<rect x=\"{left}\" y=\"{y}\" width=\"{w:.1}\" height=\"{:.1}\" fill=\"{color}\"><title>{}</title></rect>",
                bar - 2.0,
                esc(&cell_text(c))
            ));
            let ym = y + (bar - 2.0) / 2.0;
            s.push_str(&format!(
                "<line x1=\"{lo:.1}\" y1=\"{ym}\" x2=\"{hi:.1}\" y2=\"{ym}\" stroke=\"#222\"/><line x1=\"{lo:.1}\" y1=\"{}\" x2=\"{lo:.1}\" y2=\"{}\" stroke=\"#222\"/><line x1=\"{hi:.1}\" y1=\"{}\" x2=\"{hi:.1}\" y2=\"{}\" stroke=\"#222\"/>",
                ym - 3.0,
                ym + 3.0,
                ym - 3.0,
                ym + 3.0
            ));
            s.push_str(&format!(
                "<text x=\"{:.1}\" y=\"{}\" font-size=\"10\">{}</text>",
                left + width + 6.0,
                ym + 3.0,
                pct(c.success_rate)
            ));
        }
    }
    s.push_str("</svg>");
    s
}

/// Histogram of episode lengths (policy steps), successes and failures stacked, per run.
fn lengths(run: &RunData) -> String {
    let max = run.records.iter().map(|r| r.max_steps as usize).max().unwrap_or(1).max(1);
    let bins = 20usize;
    let mut succ = vec![0u32; bins];
    let mut fail = vec![0u32; bins];
    for r in &run.records {
        let b = (r.steps * bins / (max + 1)).min(bins - 1);
        if r.success {
            succ[b] += 1
        } else {
            fail[b] += 1
        }
    }
    let top = (0..bins).map(|b| succ[b] + fail[b]).max().unwrap_or(1).max(1) as f64;
    let (w, h, bw) = (420.0, 120.0, 420.0 / bins as f64);
    let mut s = format!("<svg width=\"{}\" height=\"{}\" role=\"img\">", w + 40.0, h + 30.0);
    for b in 0..bins {
        let x = 20.0 + bw * b as f64;
        let hs = h * succ[b] as f64 / top;
        let hf = h * fail[b] as f64 / top;
        s.push_str(&format!(
            "<rect x=\"{x:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{hf:.1}\" fill=\"#c9c9c9\"><title>{} failures</title></rect>",
            h - hf - hs,
            bw - 1.0,
            fail[b]
        ));
        s.push_str(&format!(
            "<rect x=\"{x:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{hs:.1}\" fill=\"#4f9a5b\"><title>{} successes</title></rect>",
            h - hs,
            bw - 1.0,
            succ[b]
        ));
    }
    s.push_str(&format!(
        "<text x=\"20\" y=\"{}\" font-size=\"10\">0</text><text x=\"{}\" y=\"{}\" font-size=\"10\" text-anchor=\"end\">{max} steps</text></svg>",
        h + 14.0,
        20.0 + w,
        h + 14.0
    ));
    s
}

/// `target` as a link from a page in `page_dir`: relative (the report folder can be moved or
/// served with its runs), `file://` only where no relative path exists.
pub(crate) fn link_from(page_dir: &std::path::Path, target: &std::path::Path) -> String {
    use std::path::Component;
    let abs = |p: &std::path::Path| std::fs::canonicalize(p).or_else(|_| std::path::absolute(p)).unwrap_or_else(|_| p.to_path_buf());
    let (base, to) = (abs(page_dir), abs(target));
    let (b, t): (Vec<Component>, Vec<Component>) = (base.components().collect(), to.components().collect());
    let common = b.iter().zip(&t).take_while(|(x, y)| x == y).count();
    if common == 0 {
        return format!("file://{}", to.display());
    }
    let ups = std::iter::repeat_n("..".to_string(), b.len() - common);
    let downs = t[common..].iter().map(|c| c.as_os_str().to_string_lossy().into_owned());
    ups.chain(downs).collect::<Vec<_>>().join("/")
}

/// The recordings of one episode of `run` that exist (one file per format; MCAP's two flavours
/// share one file).
pub(crate) fn recordings(run: &RunData, rec: &fomo_core::journal::EpisodeRecord) -> Vec<std::path::PathBuf> {
    let stem = fomo_core::outputs::episode_stem(&run.dir.join("recordings"), &rec.suite, rec.task_index, rec.trial);
    let mut files: Vec<std::path::PathBuf> =
        fomo_core::outputs::RecordFormat::ALL.iter().map(|f| stem.with_extension(f.extension())).filter(|f| f.exists()).collect();
    files.dedup();
    files
}

/// One successful and one failed recorded episode per task, where recordings exist: every
/// recording of it linked (MCAP for Foxglove, .rrd for Rerun, MP4), the video inline.
fn recorded_episodes(runs: &[RunData], page_dir: &std::path::Path) -> String {
    let mut rows = String::new();
    for r in runs {
        let mut seen = std::collections::BTreeSet::new();
        for rec in &r.records {
            let kind = if rec.success { "success" } else { "failure" };
            if seen.contains(&(rec.suite.clone(), rec.task_index, kind)) {
                continue;
            }
            let files = recordings(r, rec);
            if files.is_empty() {
                continue;
            }
            seen.insert((rec.suite.clone(), rec.task_index, kind));
            let mut cell = String::new();
            for f in &files {
                let href = esc(&link_from(page_dir, f));
                let name = esc(&f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
                if f.extension().is_some_and(|e| e == "mp4") {
                    cell.push_str(&format!("<video controls preload=\"metadata\" width=\"256\" src=\"{href}\"></video><br>"));
                }
                cell.push_str(&format!("<a href=\"{href}\">{name}</a> "));
            }
            rows.push_str(&format!(
                "<tr><td>{}</td><td>{}/{}: {}</td><td>{kind}</td><td>trial {} ({} steps)</td><td>{}</td></tr>\n",
                esc(&r.label),
                esc(&rec.suite),
                rec.task_index,
                esc(&rec.task_name),
                rec.trial,
                rec.steps,
                cell.trim_end()
            ));
        }
    }
    if rows.is_empty() {
        return String::new();
    }
    format!(
        "<h2>Recorded episodes</h2>\n<p>One success and one failure per task where recorded (MCAP: open in Foxglove; .rrd: in Rerun; MP4 plays here). Links are relative to this page.</p>\n\
         <table><tr><th>method</th><th>task</th><th>outcome</th><th>episode</th><th>recording</th></tr>\n{rows}</table>\n"
    )
}

/// Per task, each run's rate against the expert's ceiling; then the instances the expert could
/// not solve, with each run's outcome on each of them.
fn oracle_section(f: &Flagged) -> String {
    let mut s = String::from("<h2>Success against the expert's ceiling</h2>\n<p>Per task: the run's success rate (%), of the expert's, and their ratio; a task the expert never solves is marked.</p>\n<table><tr><th>task</th>");
    for c in &f.columns {
        s.push_str(&format!("<th>{}</th>", esc(c)));
    }
    s.push_str("<th>expert</th></tr>\n");
    for row in &f.ceilings {
        s.push_str(&format!("<tr><td>{}</td>", esc(&row.task)));
        for k in 0..f.columns.len() {
            s.push_str(&format!("<td>{}</td>", esc(&row.text(k))));
        }
        s.push_str(&format!("<td>{}/{}</td></tr>\n", row.ceiling.solved, row.ceiling.attempted));
    }
    s.push_str("</table>\n");
    s += &format!(
        "<h2>Instances the expert could not solve ({} of {} episodes)</h2>\n<p>{}</p>\n",
        f.rows.len(),
        f.episodes,
        esc(super::FLAGGED_NOTE)
    );
    if f.rows.is_empty() {
        return s;
    }
    s.push_str("<table><tr><th>instance</th><th>expert</th>");
    for c in &f.columns {
        s.push_str(&format!("<th>{}</th>", esc(c)));
    }
    s.push_str("</tr>\n");
    for r in &f.rows {
        s.push_str(&format!("<tr><td>{}</td><td>{}</td>", esc(&r.instance), esc(&r.why)));
        for o in &r.outcomes {
            s.push_str(&format!("<td>{}</td>", esc(o)));
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</table>\n");
    s
}

/// One row per label, one text cell per run (a `**bold**` label is a group's own row).
fn text_table(runs: &[RunData], rows: &[(String, Vec<String>)]) -> String {
    let mut s = String::from("<table><tr><th></th>");
    for r in runs {
        s.push_str(&format!("<th>{}</th>", esc(&r.label)));
    }
    s.push_str("</tr>\n");
    for (label, cells) in rows {
        let label = match label.strip_prefix("**").and_then(|l| l.strip_suffix("**")) {
            Some(group) => format!("<b>{}</b>", esc(group)),
            None => esc(label),
        };
        s.push_str(&format!("<tr><td>{label}</td>"));
        for c in cells {
            s.push_str(&format!("<td>{}</td>", esc(c)));
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</table>\n");
    s
}

/// `flagged`: with `report --oracle`, the instances the expert could not solve.
/// The page, to be written into `page_dir` (recordings are linked relative to it).
pub fn render(runs: &[RunData], flagged: Option<&Flagged>, page_dir: &std::path::Path) -> String {
    let mut s = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>fomo-eval report</title><style>{STYLE}</style></head><body>\n<h1>fomo-eval report</h1>\n"
    );
    s.push_str(&tables(runs, flagged));
    s.push_str(&recorded_episodes(runs, page_dir));
    s.push_str("<h2>Episode lengths</h2>\n<p>Policy steps per episode (green: successes, grey: failures and errors).</p>\n");
    for r in runs {
        s.push_str(&format!("<h3>{}</h3>\n{}\n", esc(&r.label), lengths(r)));
    }
    s.push_str("</body></html>\n");
    s
}

/// The pages' shared style sheet (the report's and `fomo-eval view`'s).
pub(crate) const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}\
    table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;font-size:13px;text-align:left}\
    th{background:#f3f3f3}.key span{display:inline-block;width:12px;height:12px;margin:0 4px 0 12px;vertical-align:middle}";

/// The report's tables and charts, from the runs alone: runs, suites, families, tasks, failure
/// classes, cost and, with `flagged`, the expert's ceiling.
pub(crate) fn tables(runs: &[RunData], flagged: Option<&Flagged>) -> String {
    let mut s = String::from(
        "<p>Success rate in %, whiskers: Wilson 95% intervals. Episodes that ended in an error are not evaluated.</p>\n<p class=\"key\">",
    );
    for (k, r) in runs.iter().enumerate() {
        s.push_str(&format!("<span style=\"background:{}\"></span>{}", COLORS[k % COLORS.len()], esc(&r.label)));
    }
    s.push_str("</p>\n<h2>Runs</h2>\n<table><tr><th>method</th><th>suite</th><th>policy</th><th>episodes</th><th>all episodes</th><th>mean of suites</th><th>status</th><th>deviations</th></tr>\n");
    for r in runs {
        let m = &r.manifest;
        s.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td><code>{}</code></td><td>{}/{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            esc(&r.label),
            esc(&m.config.suite.name),
            esc(&m.policy.name),
            r.records.len(),
            r.results.planned_episodes,
            esc(&cell_text(&r.results.overall)),
            suite_mean(r).map_or("-".into(), pct),
            esc(m.status.as_str()),
            if m.deviations.is_empty() { "none".into() } else { esc(&m.deviations.join("; ")) }
        ));
    }
    s.push_str("</table>\n");
    for r in runs {
        for w in r.manifest.warnings() {
            s.push_str(&format!("<p style=\"color:#a00\"><b>Warning ({}):</b> {}</p>\n", esc(&r.label), esc(&w)));
        }
    }
    let suites = layout(runs);
    let rows: Vec<(String, Vec<Option<Cell>>)> =
        suites.iter().map(|(suite, _)| (suite.clone(), runs.iter().map(|r| r.suite(suite).map(|x| x.cell.clone())).collect())).collect();
    s.push_str("<h2>Per suite</h2>\n");
    s.push_str(&bars(&rows));
    if has_families(runs) {
        s.push_str("<h2>Per perturbation family</h2>\n<p>Evaluated instances only; unavailable ones (assets not installed) are counted beside the label. Total: episode-weighted (official).</p>\n");
        s.push_str(&family_bars(&family_lines(runs)));
        s.push_str(&pro_tables(runs));
        s.push_str("<h2>Per suite and family</h2>\n");
        s.push_str(&family_bars(&suite_family_lines(runs)));
        s.push_str("<h2>Per difficulty level</h2>\n");
        s.push_str(&family_bars(&difficulty_lines(runs)));
    }
    // Perturbation suites have thousands of instances: their per-task view is results.csv.
    let per_task: &[(String, Vec<(usize, String)>)] = if has_families(runs) { &[] } else { &suites };
    for (suite, tasks) in per_task {
        s.push_str(&format!("<h2>{}: per task</h2>\n", esc(suite)));
        let rows: Vec<(String, Vec<Option<Cell>>)> = tasks
            .iter()
            .map(|(idx, name)| (format!("{idx}: {name}"), runs.iter().map(|r| r.task(suite, *idx).map(|t| t.cell.clone())).collect()))
            .collect();
        s.push_str(&bars(&rows));
    }
    if let Some(rows) = super::failure_rows(runs) {
        s.push_str(&format!("<h2>Why episodes failed</h2>\n<p>{}</p>\n{}", esc(super::FAILURE_NOTE), text_table(runs, &rows)));
    }
    s.push_str(&format!("<h2>Cost</h2>\n<p>{}</p>\n{}", esc(super::COST_NOTE), text_table(runs, &super::cost_rows(runs))));
    if let Some(f) = flagged {
        s.push_str(&oracle_section(f));
    }
    s
}

/// The run history as one self-contained page: per suite, the rate of every registered run in
/// order with its Wilson band; accepted runs are filled dots.
pub fn trend_page(points: &[crate::history::TrendPoint]) -> String {
    let mut s = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>fomo-eval history</title><style>\
         body{font-family:system-ui,sans-serif;margin:2em;color:#222}</style></head><body>\n<h1>fomo-eval run history</h1>\n\
         <p>Success rate per run, oldest first; band: Wilson 95% interval; filled dots: accepted baselines.</p>\n",
    );
    let mut suites: Vec<&str> = points.iter().map(|p| p.suite.as_str()).collect();
    suites.dedup();
    for suite in suites {
        let pts: Vec<&crate::history::TrendPoint> = points.iter().filter(|p| p.suite == suite).collect();
        let (w, h, left, top) = (640.0, 200.0, 40.0, 10.0);
        let x = |i: usize| left + if pts.len() > 1 { w * i as f64 / (pts.len() - 1) as f64 } else { w / 2.0 };
        let y = |v: f64| top + h * (1.0 - v);
        let mut svg = format!("<svg width=\"{}\" height=\"{}\" role=\"img\">", w + 2.0 * left, h + 40.0);
        for tick in [0.0, 0.25, 0.5, 0.75, 1.0] {
            svg.push_str(&format!(
                "<line x1=\"{left}\" y1=\"{0:.1}\" x2=\"{1}\" y2=\"{0:.1}\" stroke=\"#ddd\"/><text x=\"4\" y=\"{2:.1}\" font-size=\"10\">{3}%</text>",
                y(tick),
                left + w,
                y(tick) + 3.0,
                (tick * 100.0) as u32
            ));
        }
        let upper: Vec<String> = pts.iter().enumerate().map(|(i, p)| format!("{:.1},{:.1}", x(i), y(p.ci95[1]))).collect();
        let lower: Vec<String> = pts.iter().enumerate().rev().map(|(i, p)| format!("{:.1},{:.1}", x(i), y(p.ci95[0]))).collect();
        svg.push_str(&format!("<polygon points=\"{} {}\" fill=\"#3b6ea8\" fill-opacity=\"0.15\"/>", upper.join(" "), lower.join(" ")));
        let line: Vec<String> = pts.iter().enumerate().map(|(i, p)| format!("{:.1},{:.1}", x(i), y(p.rate))).collect();
        svg.push_str(&format!("<polyline points=\"{}\" fill=\"none\" stroke=\"#3b6ea8\"/>", line.join(" ")));
        for (i, p) in pts.iter().enumerate() {
            svg.push_str(&format!(
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"4\" fill=\"{}\" stroke=\"#3b6ea8\"><title>{} {}: {}/{} = {}%</title></circle>",
                x(i),
                y(p.rate),
                if p.accepted { "#3b6ea8" } else { "#fff" },
                esc(&p.started_at),
                esc(&p.label),
                p.successes,
                p.evaluated,
                pct(p.rate)
            ));
        }
        svg.push_str("</svg>");
        s.push_str(&format!("<h2>{}</h2>\n{svg}\n", esc(suite)));
    }
    s.push_str("</body></html>\n");
    s
}
