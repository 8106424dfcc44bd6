//! `fomo-eval status DIR`: how far a run or a sharded run is, from its files alone (run.json,
//! episodes.jsonl, plan.tsv), so it is safe while shards are writing (it takes no lock and
//! writes nothing) and works on any machine that sees the directory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use anyhow::anyhow;

use crate::journal::{self, Outcome};
use crate::manifest::{Manifest, RunStatus};
use crate::shard;
use crate::BadInput;

pub struct Row {
    /// None for an unsharded run.
    pub shard: Option<usize>,
    pub dir: Option<PathBuf>,
    pub status: RowStatus,
    pub finished: usize,
    pub errors: usize,
    pub planned: Option<usize>,
    /// When its journal was last written.
    pub last_write: Option<SystemTime>,
}

/// A row's state: its run.json's status, or what stands in for one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowStatus {
    Run(RunStatus),
    /// A shard whose run directory does not exist yet.
    NotStarted,
    /// A journal that cannot be read (`fomo-eval repair`).
    JournalDamaged,
}

impl std::fmt::Display for RowStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RowStatus::Run(s) => f.write_str(s.as_str()),
            RowStatus::NotStarted => f.write_str("not started"),
            RowStatus::JournalDamaged => f.write_str("journal damaged"),
        }
    }
}

pub struct Status {
    pub rows: Vec<Row>,
    pub shard_count: Option<usize>,
    pub planned: Option<usize>,
}

impl Status {
    pub fn finished(&self) -> usize {
        self.rows.iter().map(|r| r.finished).sum()
    }

    /// Every shard (or the run) completed with its whole share of the plan.
    pub fn done(&self) -> bool {
        self.rows.iter().all(|r| r.status == RowStatus::Run(RunStatus::Completed) && r.planned.is_none_or(|p| r.finished >= p))
            && self.planned.is_some_and(|p| self.finished() >= p)
    }
}

/// The run directories of DIR: DIR itself, DIR/shards/*, or DIR/*.
fn run_dirs(dir: &Path) -> Result<Vec<PathBuf>, BadInput> {
    if dir.join("run.json").is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let parent = if dir.join("shards").is_dir() { dir.join("shards") } else { dir.to_path_buf() };
    crate::rundir::runs_in(&parent).map_err(|e| BadInput(anyhow!("cannot read {}: {e}", parent.display())))
}

/// `expected_shards`: the shard count when known without any shard having started (a Slurm
/// submission records it).
pub fn read(dir: &Path, expected_shards: Option<usize>) -> Result<Status, BadInput> {
    let dirs = run_dirs(dir)?;
    if dirs.is_empty() && expected_shards.is_none() {
        return Err(BadInput(anyhow!("{} holds no fomo-eval run (no run.json in it, in shards/ or in its subfolders)", dir.display())));
    }
    let mut rows = Vec::new();
    let mut plan: Option<Vec<shard::PlannedEpisode>> = None;
    let mut shard_count = expected_shards;
    for d in &dirs {
        let m = Manifest::load(d).map_err(BadInput::from)?;
        if plan.is_none() {
            if let Some(digest) = &m.plan {
                plan = shard::read_plan(d, digest).ok();
            }
        }
        let journal = d.join("episodes.jsonl");
        let (status, records) = match journal::read_live(&journal) {
            Ok(r) => (RowStatus::Run(m.status), r),
            Err(_) if !journal.exists() => (RowStatus::Run(m.status), BTreeMap::new()),
            Err(_) => (RowStatus::JournalDamaged, BTreeMap::new()),
        };
        let shard = m.config.shard;
        if let Some(s) = shard {
            shard_count.get_or_insert(s.count);
        }
        rows.push(Row {
            shard: shard.map(|s| s.index),
            dir: Some(d.clone()),
            status,
            finished: records.len(),
            errors: records.values().filter(|r| r.outcome == Outcome::Error).count(),
            planned: m.plan.as_ref().map(|p| p.episodes),
            last_write: std::fs::metadata(&journal).and_then(|x| x.modified()).ok(),
        });
    }
    if let Some(n) = shard_count {
        for i in 0..n {
            if !rows.iter().any(|r| r.shard == Some(i)) {
                let planned = plan.as_ref().map(|p| p.iter().filter(|e| e.shard == i).count());
                rows.push(Row {
                    shard: Some(i),
                    dir: None,
                    status: RowStatus::NotStarted,
                    finished: 0,
                    errors: 0,
                    planned,
                    last_write: None,
                });
            }
        }
        rows.sort_by_key(|r| r.shard);
    }
    let planned = match (&plan, shard_count) {
        (Some(p), _) => Some(p.len()),
        (None, None) => rows.first().and_then(|r| r.planned),
        (None, Some(_)) => None,
    };
    Ok(Status { rows, shard_count, planned })
}

pub fn render(s: &Status, now: SystemTime) -> String {
    let mut out = format!("{:<8} {:<16} {:>10}  {:>6}  {:<14} {}\n", "shard", "status", "finished", "errors", "last episode", "directory");
    let n = s.shard_count.map_or(String::new(), |n| n.to_string());
    for r in &s.rows {
        let shard = r.shard.map_or("-".into(), |i| format!("{i}/{n}"));
        let planned = r.planned.map_or("?".into(), |p| p.to_string());
        let ago = r.last_write.and_then(|t| now.duration_since(t).ok()).map_or("-".into(), |d| format!("{} ago", short(d.as_secs())));
        let dir = r.dir.as_ref().map_or("-".into(), |d| d.display().to_string());
        out.push_str(&format!(
            "{shard:<8} {:<16} {:>10}  {:>6}  {ago:<14} {dir}\n",
            r.status.to_string(),
            format!("{}/{planned}", r.finished),
            r.errors
        ));
    }
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    s.rows.iter().for_each(|r| *counts.entry(r.status.to_string()).or_default() += 1);
    let by_status: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    let total = match s.planned {
        Some(p) if p > 0 => format!("{}/{p} episodes ({:.1}%)", s.finished(), 100.0 * s.finished() as f64 / p as f64),
        Some(p) => format!("{}/{p} episodes", s.finished()),
        None => format!("{} episodes finished (plan not known until a shard starts)", s.finished()),
    };
    let what = if s.shard_count.is_some() { "shards" } else { "run" };
    out.push_str(&format!("overall: {total}; {what}: {}\n", by_status.join(", ")));
    out
}

fn short(secs: u64) -> String {
    match secs {
        s if s < 120 => format!("{s} s"),
        s if s < 7200 => format!("{} min", s / 60),
        s => format!("{} h", s / 3600),
    }
}
