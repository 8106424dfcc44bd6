//! Task catalogues, read from the simulator package through the worker Python (one short process).

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::paths::Paths;
use crate::perturb::{liberoplus, Family};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TaskEntry {
    pub index: usize,
    pub name: String,
    /// The instruction the policy gets (for LIBERO-Plus: the clean one, never the file name's).
    pub instruction: String,
    pub n_init_states: usize,
    /// LIBERO-Plus: what the upstream scripts send instead (file-name words, suffix included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upstream_instruction: Option<String>,
    /// Asset files this task needs that are not installed; such a task is "unavailable", never run.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub missing_assets: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<Family>,
    /// 1 (mild) to 5 (severe), where the classification says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub difficulty: Option<u8>,
    /// The exact perturbation, recorded with every episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbation: Option<serde_json::Value>,
    /// A perturbation that rewrites the instruction: what the policy gets instead.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prompt: Option<String>,
    /// Native perturbation instances: the simulator task they perturb.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<BaseTask>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BaseTask {
    pub index: usize,
    pub name: String,
}

impl TaskEntry {
    /// The index and name the simulator knows this task by.
    pub fn simulator_task(&self) -> (usize, &str) {
        self.base.as_ref().map_or((self.index, self.name.as_str()), |b| (b.index, b.name.as_str()))
    }
}

#[cfg(test)]
impl TaskEntry {
    pub fn new(index: usize, name: &str, instruction: &str, n_init_states: usize) -> Self {
        TaskEntry {
            index,
            name: name.into(),
            instruction: instruction.into(),
            n_init_states,
            upstream_instruction: None,
            missing_assets: Vec::new(),
            family: None,
            difficulty: None,
            perturbation: None,
            prompt: None,
            base: None,
        }
    }
}

#[derive(Deserialize)]
pub struct Catalog {
    pub tasks: Vec<TaskEntry>,
    /// LIBERO-Plus: an upstream classification file found inside the installed package, if any.
    #[serde(default)]
    pub classification: Option<std::path::PathBuf>,
}

pub async fn suite_tasks(paths: &Paths, benchmark: &str, suite: &str) -> Result<Catalog> {
    paths.check_python()?;
    let out = paths
        .bridge_command(&["catalog", suite, "--benchmark", benchmark])
        .output()
        .await
        .with_context(|| format!("cannot run {}", paths.python.display()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last: Vec<&str> = stderr.lines().rev().take(6).collect();
        bail!(
            "reading the task list of {benchmark} {suite} failed ({}):\n{}\n  fix: run `fomo-eval doctor`",
            out.status,
            last.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    // The simulator may print banners; the catalogue is the last line.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().rev().find(|l| l.starts_with('{')).unwrap_or_default();
    let mut reply: Catalog = serde_json::from_str(line).with_context(|| format!("unreadable task list for {suite}: {line:.200}"))?;
    if benchmark == "liberoplus" {
        liberoplus::annotate_names(&mut reply.tasks);
    }
    Ok(reply)
}
