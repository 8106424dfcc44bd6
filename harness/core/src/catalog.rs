//! Task catalogues: what the simulator package says a suite holds (read through the worker Python by
//! `fomo_worker::catalog`, one short process).

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::perturb::{liberoplus, liberopro, Family};
use crate::suite::Benchmark;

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
    pub perturbation: Option<crate::perturb::Perturbation>,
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

impl TaskEntry {
    /// A plain task (tests and constructed catalogues).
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

impl Catalog {
    /// Reads the bridge's `catalog` output: the simulator may print banners; the catalogue is the
    /// last line that is a JSON object.
    pub fn from_bridge_stdout(benchmark: Benchmark, suite: &str, stdout: &str) -> Result<Self> {
        let line = stdout.lines().rev().find(|l| l.starts_with('{')).unwrap_or_default();
        let unreadable = || format!("unreadable task list for {suite}: {line:.200}");
        if benchmark == Benchmark::Liberoplus {
            let files: liberoplus::InstalledFiles = serde_json::from_str(line).with_context(unreadable)?;
            return Ok(Catalog { tasks: liberoplus::tasks_from_files(&files), classification: files.classification });
        }
        if benchmark == Benchmark::Liberopro {
            let files: liberopro::InstalledFiles = serde_json::from_str(line).with_context(unreadable)?;
            return Ok(Catalog { tasks: liberopro::tasks_from_files(&files), classification: None });
        }
        serde_json::from_str(line).with_context(unreadable)
    }
}
