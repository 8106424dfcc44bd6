//! Reading a run directory back (run.json + episodes.jsonl), for everything that reads finished or
//! running runs without writing them: report, compare, history, nightly, status.

use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::journal::{self, EpisodeRecord};
use crate::manifest::Manifest;
use crate::results::{self, Results};

/// One run directory, read back.
pub struct RunData {
    pub dir: PathBuf,
    /// The method's name in tables (`--labels`, else the policy spec).
    pub label: String,
    pub manifest: Manifest,
    pub records: Vec<EpisodeRecord>,
    pub results: Results,
}

impl RunData {
    pub fn load(dir: &Path) -> Result<Self> {
        let manifest = Manifest::load(dir)?;
        let journal = dir.join("episodes.jsonl");
        let records: Vec<EpisodeRecord> = if journal.exists() { journal::read(&journal)?.into_values().collect() } else { Vec::new() };
        let order: Vec<String> = manifest.config.suite.members.iter().map(|m| m.suite.clone()).collect();
        let results = results::aggregate(&records, &order, records.len(), &manifest.unavailable);
        Ok(RunData { dir: dir.to_path_buf(), label: manifest.policy.name.clone(), manifest, records, results })
    }

    pub fn suite(&self, suite: &str) -> Option<&results::SuiteRow> {
        self.results.suites.iter().find(|s| s.suite == suite)
    }

    pub fn task(&self, suite: &str, task: usize) -> Option<&results::TaskRow> {
        self.suite(suite)?.tasks.iter().find(|t| t.task_index == task)
    }
}
