//! `fomo-eval demos`: successful expert rollouts as demonstrations in LIBERO's HDF5 layout
//! (bridge_py/fomo_bridge/demos.py documents the layout). The run is an ordinary expert run
//! (`OUT/run`, resumable); each worker writes the episodes it solved to part files, and at the end
//! the parts of each task are merged, in trial order, into `OUT/SUITE/TASK_demo.hdf5`, LIBERO's
//! file naming.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use serde::Deserialize;
use tokio::io::AsyncWriteExt;

use crate::journal::{EpisodeRecord, Outcome};
use crate::paths::Paths;

pub use fomo_core::outputs::{part_key, part_path, DemosConfig, Scenes, TaskDemos};

#[derive(Deserialize)]
struct Merged {
    files: Vec<MergedFile>,
}

#[derive(Deserialize)]
struct MergedFile {
    out: PathBuf,
    total: u64,
}

/// Merges the part files of every successful episode into one file per task and removes the
/// parts; returns what each task file holds (also written to `DIR/demos.json`).
pub async fn finish(paths: &Paths, cfg: &DemosConfig, records: &[EpisodeRecord]) -> Result<Vec<TaskDemos>> {
    let mut tasks: BTreeMap<(String, usize), TaskDemos> = BTreeMap::new();
    for r in records {
        let t = tasks.entry((r.suite.clone(), r.task_index)).or_insert_with(|| TaskDemos {
            suite: r.suite.clone(),
            task_index: r.task_index,
            task_name: r.task_name.clone(),
            attempted: 0,
            saved: 0,
            trials: Vec::new(),
            file: None,
            samples: 0,
            scenes: cfg.scenes,
            seed: Some(r.seed),
            nearest_official: Vec::new(),
        });
        if r.outcome != Outcome::Error {
            t.attempted += 1;
        }
        if r.outcome == Outcome::Success && part_path(&cfg.parts_dir(), &r.suite, &r.task_name, r.trial).exists() {
            t.trials.push(r.trial);
        }
    }
    let mut files = Vec::new();
    for t in tasks.values_mut() {
        t.trials.sort_unstable();
        if t.scenes == Scenes::Drawn {
            let of = |k: u32| records.iter().rfind(|r| r.suite == t.suite && r.task_index == t.task_index && r.trial == k);
            t.nearest_official =
                t.trials.iter().map(|&k| of(k).and_then(|r| r.drawn_scene.as_ref()).and_then(|d| d.nearest_official)).collect();
        }
        if t.trials.is_empty() {
            continue;
        }
        let out = cfg.dir.join(&t.suite).join(format!("{}_demo.hdf5", t.task_name));
        let parts: Vec<(PathBuf, String)> =
            t.trials.iter().map(|&k| (part_path(&cfg.parts_dir(), &t.suite, &t.task_name, k), part_key(k))).collect();
        files.push(serde_json::json!({"out": out, "parts": parts}));
        t.saved = t.trials.len() as u64;
        t.file = Some(out);
    }
    if !files.is_empty() {
        let mut child = tokio::process::Command::from(paths.bridge_command(&["merge-demos"]))
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .context("starting the demonstration merge")?;
        let spec = serde_json::to_vec(&serde_json::json!({ "files": files }))?;
        child.stdin.take().expect("piped").write_all(&spec).await?;
        let out = child.wait_with_output().await?;
        if !out.status.success() {
            bail!("merging the demonstrations failed: {}", String::from_utf8_lossy(&out.stderr));
        }
        let merged: Merged = serde_json::from_slice(&out.stdout).context("reading the merge result")?;
        for m in merged.files {
            if let Some(t) = tasks.values_mut().find(|t| t.file.as_deref() == Some(m.out.as_path())) {
                t.samples = m.total;
            }
        }
    }
    let list: Vec<TaskDemos> = tasks.into_values().collect();
    std::fs::write(cfg.dir.join("demos.json"), serde_json::to_string_pretty(&list)? + "\n").context("writing demos.json")?;
    // Parts are only a hand-over between workers and the merge; the merged files are complete.
    let _ = std::fs::remove_dir_all(cfg.parts_dir());
    Ok(list)
}
