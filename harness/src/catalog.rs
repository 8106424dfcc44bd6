//! Task catalogues, read from the simulator package through the worker Python (one short process).

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::paths::Paths;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TaskEntry {
    pub index: usize,
    pub name: String,
    pub instruction: String,
    pub n_init_states: usize,
}

#[derive(Deserialize)]
struct CatalogReply {
    tasks: Vec<TaskEntry>,
}

pub async fn suite_tasks(paths: &Paths, suite: &str) -> Result<Vec<TaskEntry>> {
    paths.check_python()?;
    let out = paths
        .bridge_command(&["catalog", suite])
        .output()
        .await
        .with_context(|| format!("cannot run {}", paths.python.display()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last: Vec<&str> = stderr.lines().rev().take(6).collect();
        bail!(
            "reading the task list of {suite} failed ({}):\n{}\n  fix: run `fomo-eval doctor`",
            out.status,
            last.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    // The simulator may print banners; the catalogue is the last line.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().rev().find(|l| l.starts_with('{')).unwrap_or_default();
    let reply: CatalogReply =
        serde_json::from_str(line).with_context(|| format!("unreadable task list for {suite}: {line:.200}"))?;
    Ok(reply.tasks)
}
