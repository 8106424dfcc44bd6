//! `fomo-eval view RUN... --out DIR`: one self-contained page (`DIR/index.html`) to browse run
//! directories: the report's tables, then every episode with its outcome in each run side by side,
//! filtered by suite, task, family, outcome, failure class, instruction text, "recorded only" and
//! "the runs disagree", with each recorded episode's video inline. The episodes travel inside the
//! page as JSON and the filters run in the page's own script (view.js): no server is needed,
//! nothing is fetched but the recordings, linked relative to the page (`--serve` serves them over
//! HTTP for a browser that refuses `file://` video, or from another machine through a tunnel).

mod serve;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::report::html::{esc, link_from, recordings, tables, STYLE};
use crate::report::{layout, RunData};
use fomo_core::journal::{EpisodeRecord, Outcome};

pub use serve::{common_root, serve};

/// What the page's script is given: the runs (columns) and the episodes (rows).
#[derive(Debug, Serialize)]
struct ViewData {
    runs: Vec<RunColumn>,
    episodes: Vec<EpisodeRow>,
}

/// The page reads only the label (the run's name in the column header and the counts).
#[derive(Debug, Serialize)]
struct RunColumn {
    label: String,
}

/// One episode of the plan (suite, task, trial) and what each run made of it.
#[derive(Debug, Serialize, PartialEq)]
struct EpisodeRow {
    suite: String,
    task: usize,
    task_name: String,
    trial: u32,
    instruction: String,
    family: Option<&'static str>,
    difficulty: Option<u8>,
    /// One per run, in the runs' order; None where that run has no such episode.
    runs: Vec<Option<RunEpisode>>,
}

#[derive(Debug, Serialize, PartialEq)]
struct RunEpisode {
    outcome: Outcome,
    steps: usize,
    max_steps: u32,
    init_state: usize,
    failure: Option<&'static str>,
    error: Option<String>,
    /// The MP4 (relative to the page), played inline.
    video: Option<String>,
    /// Every recording of the episode: (file name, relative link).
    files: Vec<(String, String)>,
}

/// The episodes of every run, keyed by (suite, task, trial), in the suites' order of the first
/// run, then by task and trial.
fn rows(runs: &[RunData], page_dir: &Path) -> Vec<EpisodeRow> {
    let order: Vec<String> = layout(runs).into_iter().map(|(suite, _)| suite).collect();
    let rank = |suite: &str| order.iter().position(|s| s == suite).unwrap_or(order.len());
    type Key<'a> = (usize, &'a str, usize, u32);
    let index: Vec<BTreeMap<Key, &EpisodeRecord>> =
        runs.iter().map(|r| r.records.iter().map(|x| ((rank(&x.suite), x.suite.as_str(), x.task_index, x.trial), x)).collect()).collect();
    let keys: BTreeSet<Key> = index.iter().flat_map(|i| i.keys().copied()).collect();
    keys.into_iter()
        .map(|key| {
            let first = index.iter().find_map(|i| i.get(&key)).expect("every key comes from a record");
            EpisodeRow {
                suite: first.suite.clone(),
                task: first.task_index,
                task_name: first.task_name.clone(),
                trial: first.trial,
                instruction: first.instruction.clone(),
                family: first.family.map(|f| f.label()),
                difficulty: first.difficulty,
                runs: runs.iter().zip(&index).map(|(r, i)| i.get(&key).map(|rec| run_episode(r, rec, page_dir))).collect(),
            }
        })
        .collect()
}

fn run_episode(run: &RunData, rec: &EpisodeRecord, page_dir: &Path) -> RunEpisode {
    let recorded = recordings(run, rec);
    let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    RunEpisode {
        outcome: rec.outcome,
        steps: rec.steps,
        max_steps: rec.max_steps,
        init_state: rec.init_state_index,
        failure: rec.failure.map(|f| f.as_str()),
        error: rec.error.clone(),
        video: recorded.iter().find(|f| f.extension().is_some_and(|e| e == "mp4")).map(|f| link_from(page_dir, f)),
        files: recorded.iter().map(|f| (name(f), link_from(page_dir, f))).collect(),
    }
}

/// The page: the filters and the episode table (filled by view.js from the JSON beside it), then
/// the report's tables.
fn page(runs: &[RunData], page_dir: &Path) -> Result<String> {
    let data = ViewData { runs: runs.iter().map(|r| RunColumn { label: r.label.clone() }).collect(), episodes: rows(runs, page_dir) };
    // Inside <script>, "</" would end the element early; "<\/" is the same JSON string.
    let json = serde_json::to_string(&data)?.replace("</", "<\\/");
    let sources: Vec<String> = runs.iter().map(|r| format!("<code>{}</code>", esc(&r.dir.display().to_string()))).collect();
    Ok(format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>fomo-eval view</title><style>{STYLE}{VIEW_STYLE}</style></head><body>\n\
         <h1>fomo-eval view</h1>\n<p>{}</p>\n\
         <h2>Episodes</h2>\n<form id=\"filters\" onsubmit=\"return false\">{FILTERS}</form>\n\
         <p id=\"shown\"></p>\n<table id=\"episodes\"><thead></thead><tbody></tbody></table>\n\
         <p><button id=\"more\" type=\"button\" hidden>show more</button></p>\n\
         <details open><summary><b>Tables</b> (all episodes, not the filtered ones)</summary>\n{}</details>\n\
         <script type=\"application/json\" id=\"fomo-data\">{json}</script>\n<script>{VIEW_JS}</script>\n</body></html>\n",
        sources.join(", "),
        tables(runs, None),
    ))
}

const VIEW_STYLE: &str = "body{max-width:none}form label{margin-right:1em;font-size:13px;white-space:nowrap}\
    .success{color:#1d7a34;font-weight:bold}.failure{color:#a33;font-weight:bold}.error{color:#8a5a00;font-weight:bold}\
    video{display:block;margin:4px 0}td{vertical-align:top}select{max-width:28em}td.instruction{min-width:16em}";

/// The filter controls; view.js fills the choices from the data and hides what a run lacks.
const FILTERS: &str = "<label>suite <select id=\"f-suite\"><option value=\"\">all</option></select></label>\
    <label>task <select id=\"f-task\"><option value=\"\">all</option></select></label>\
    <label id=\"l-family\">family <select id=\"f-family\"><option value=\"\">all</option></select></label>\
    <label>outcome (in any run) <select id=\"f-outcome\"><option value=\"\">all</option><option>success</option><option>failure</option><option>error</option></select></label>\
    <label id=\"l-failure\">failure class <select id=\"f-failure\"><option value=\"\">all</option></select></label>\
    <label>instruction contains <input id=\"f-text\" type=\"search\" size=\"16\"></label>\
    <label><input id=\"f-recorded\" type=\"checkbox\"> recorded only</label>\
    <label id=\"l-disagree\"><input id=\"f-disagree\" type=\"checkbox\"> the runs disagree</label>";

const VIEW_JS: &str = include_str!("view.js");

/// Loads the runs and writes `out/index.html`; returns its path.
pub fn write(dirs: &[PathBuf], labels: &[String], out: &Path) -> Result<PathBuf> {
    let runs = crate::report::load_runs(dirs, labels)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let path = out.join("index.html");
    std::fs::write(&path, page(&runs, out)?).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::constructed_run;

    #[test]
    fn rows_pair_the_same_episode_across_runs_and_link_recordings_relatively() {
        let tmp = tempfile::tempdir().unwrap();
        let a = constructed_run(&tmp.path().join("a"), "zero", &[("libero_spatial", 0, 1, 1, 0), ("libero_spatial", 1, 0, 1, 0)]);
        let b = constructed_run(&tmp.path().join("b"), "random", &[("libero_spatial", 0, 0, 2, 1)]);
        let video = tmp.path().join("b/recordings/libero_spatial/task00_trial01.mp4");
        std::fs::create_dir_all(video.parent().unwrap()).unwrap();
        std::fs::write(&video, b"mp4").unwrap();
        let page_dir = tmp.path().join("view");
        let rows = rows(&[a, b], &page_dir);
        let keys: Vec<(usize, u32)> = rows.iter().map(|r| (r.task, r.trial)).collect();
        assert_eq!(keys, [(0, 0), (0, 1), (0, 2), (1, 0)]);
        let outcomes = |r: &EpisodeRow| r.runs.iter().map(|e| e.as_ref().map(|e| e.outcome)).collect::<Vec<_>>();
        assert_eq!(outcomes(&rows[0]), [Some(Outcome::Success), Some(Outcome::Failure)]);
        assert_eq!(outcomes(&rows[2]), [None, Some(Outcome::Error)], "run a has no trial 2 of task 0");
        assert_eq!(outcomes(&rows[3]), [Some(Outcome::Failure), None]);
        let recorded = rows[1].runs[1].as_ref().unwrap();
        assert_eq!(recorded.video.as_deref(), Some("../b/recordings/libero_spatial/task00_trial01.mp4"));
        assert_eq!(recorded.files, [("task00_trial01.mp4".to_string(), "../b/recordings/libero_spatial/task00_trial01.mp4".to_string())]);
        assert_eq!(rows[1].runs[0].as_ref().unwrap().video, None);
    }

    #[test]
    fn the_page_keeps_its_data_inside_its_script() {
        let tmp = tempfile::tempdir().unwrap();
        let mut a = constructed_run(&tmp.path().join("a"), "zero", &[("libero_spatial", 0, 1, 0, 0)]);
        a.records[0].instruction = "put </script><b>it</b> down".into();
        let html = page(&[a], tmp.path()).unwrap();
        assert_eq!(html.matches("</script>").count(), 2, "the JSON's own \"</\" is escaped");
        let json = html.split("id=\"fomo-data\">").nth(1).unwrap().split("</script>").next().unwrap();
        let data: serde_json::Value = serde_json::from_str(json).unwrap();
        assert_eq!(data["episodes"][0]["instruction"], "put </script><b>it</b> down");
        assert!(!html.contains("file://"));
    }
}
