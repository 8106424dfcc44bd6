//! `run.json`: the resolved configuration plus everything needed to reproduce or question a number.

use std::path::Path;
use std::time::SystemTime;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::image::ResizeMethod;
use crate::plan::RunConfig;
use crate::policy_spec::PolicySpec;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub fomo_eval_version: String,
    pub git_revision: String,
    pub config: RunConfig,
    pub policy: PolicySpec,
    /// What the policy itself reports: a remote client's server, preset and server metadata.
    pub policy_details: Value,
    /// The resize filter the episodes used (`--resize`, else the policy's, else the suite's).
    pub resize: ResizeMethod,
    pub deviations: Vec<String>,
    pub render_backend: String,
    /// Versions the worker reported in its handshake (Python, MuJoCo, robosuite, LIBERO, numpy).
    pub simulator: Value,
    pub machine: Machine,
    pub started_at: String,
    pub ended_at: Option<String>,
    pub status: RunStatus,
    /// Each (re)start of the run: `--resume` appends one.
    pub sessions: Vec<Session>,
    /// How this run applied the protocol where a reader could not guess it (zero-shot, which
    /// prompts, how LIBERO-Plus perturbations were realised).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub protocol_notes: Vec<String>,
    /// Selected instances that could not run here (missing assets): never run, never failures.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unavailable: Vec<crate::plan::Unavailable>,
    /// The input files by content (`crate::inputs`); a resume refuses changed ones.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub inputs: std::collections::BTreeMap<String, crate::inputs::InputFile>,
    /// The full plan's digest, the protocol's digest and this run's shard (crate::shard); absent
    /// from run.json files written before shards existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<crate::shard::PlanDigest>,
    /// `fomo-eval merge`: the shards this run directory was put together from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged: Option<crate::shard::Merged>,
    /// SHA-256 of `config` as fomo-eval last wrote it ([`Manifest::save`]): a resume refuses a
    /// run.json whose config was edited since ([`Manifest::load_for_resume`]). Absent from run.json
    /// files written before it existed (those are not checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config_sha256: Option<String>,
    /// `nightly` with `until_decided`: the sequential check against the accepted baseline and
    /// how it ended (crate::sequential).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequential: Option<crate::sequential::Check>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Session {
    pub started_at: String,
    /// Workers started (at most one per remaining episode).
    pub workers: usize,
    /// `--workers` as asked (or inherited); a resume without `--workers` asks for it again.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub workers_asked: Option<usize>,
    /// `--device` of an in-process model this session ran on; a resume without `--device` keeps it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// `--retry-errors`: how many `error` episodes of the journal this session ran again.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub retried_errors: Option<usize>,
    /// The shard this session ran (a merged run lists every shard's sessions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<usize>,
    /// LP_NUM_THREADS each worker rendered with.
    pub render_threads: String,
    /// `--render-devices`: the EGL devices the workers rendered on, round-robin (worker i on
    /// device i mod N); absent: each on the backend's default device.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render_devices: Option<Vec<u32>>,
    pub ended_at: Option<String>,
    pub status: RunStatus,
}

/// Where a run (run.json `status`) or one of its sessions stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Being written, or its writer was killed (nothing else can tell: `status` reads the journal).
    Running,
    /// Every planned episode finished.
    Completed,
    /// A sequential check (`nightly` with `until_decided`) decided before the plan was run.
    Decided,
    /// Ctrl-C or SIGTERM; `--resume` continues it.
    Interrupted,
    /// A write failed or a worker could not start: the journal holds what finished.
    Failed,
    /// A merge of shards of which some are missing or not completed.
    Incomplete,
}

impl RunStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Running => "running",
            RunStatus::Completed => "completed",
            RunStatus::Decided => "decided",
            RunStatus::Interrupted => "interrupted",
            RunStatus::Failed => "failed",
            RunStatus::Incomplete => "incomplete",
        }
    }
}

impl std::fmt::Display for RunStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Machine {
    pub hostname: String,
    pub os: String,
    pub arch: String,
    pub cpus: usize,
    pub memory_gib: f64,
}

impl Machine {
    /// MemAvailable of /proc/meminfo, in GiB (None where there is no such file).
    pub fn memory_available_gib() -> Option<f64> {
        let text = std::fs::read_to_string("/proc/meminfo").ok()?;
        let kb: f64 = text.lines().find(|l| l.starts_with("MemAvailable:"))?.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb / 1024.0 / 1024.0)
    }

    pub fn detect() -> Self {
        let hostname = std::fs::read_to_string("/etc/hostname").unwrap_or_default().trim().to_string();
        let memory_gib = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|t| t.lines().find(|l| l.starts_with("MemTotal:")).map(str::to_string))
            .and_then(|l| l.split_whitespace().nth(1).and_then(|kb| kb.parse::<f64>().ok()))
            .map_or(0.0, |kb| (kb / 1024.0 / 1024.0 * 10.0).round() / 10.0);
        Machine {
            hostname,
            os: std::env::consts::OS.into(),
            arch: std::env::consts::ARCH.into(),
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            memory_gib,
        }
    }
}

pub fn now() -> String {
    humantime::format_rfc3339_seconds(SystemTime::now()).to_string()
}

impl Manifest {
    /// What a reader of this run's numbers must be told before any of them (the terminal under
    /// the table, every report): a policy with random weights.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        if self.policy_details.get("random_weights") == Some(&Value::Bool(true)) {
            w.push(
                "the policy's checkpoint has RANDOM weights (fomo-eval policy init-demo): its success rates say nothing about \
                 a trained model"
                    .to_string(),
            );
        }
        w
    }

    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("run.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{} is not a fomo-eval run manifest", path.display()))
    }

    /// Written to a temporary file and renamed, so run.json is never half-written; with the digest
    /// of its config.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let mut m = self.clone();
        m.config_sha256 = Some(config_digest(&self.config));
        write_json_atomic(&dir.join("run.json"), &m)
    }

    /// The run.json of a run to resume: refused when its config is not the one fomo-eval wrote
    /// (an edit of `seed`, `policy` or `max_steps` between an interruption and the resume would
    /// otherwise give one journal of two configurations).
    pub fn load_for_resume(dir: &Path) -> Result<Self> {
        let m = Self::load(dir)?;
        if let Some(written) = &m.config_sha256 {
            let now = config_digest(&m.config);
            if &now != written {
                anyhow::bail!(
                    "{}/run.json was edited since fomo-eval wrote it: its `config` no longer has the digest recorded with it \
                     (config_sha256 {written}, now {now}); put the file back as it was, or start a new run",
                    dir.display()
                );
            }
        }
        Ok(m)
    }
}

/// SHA-256 of a config's JSON (its fields in declaration order, as fomo-eval writes them).
fn config_digest(config: &RunConfig) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(serde_json::to_vec(config).unwrap_or_default()))
}

/// Replaces `path` with `value` as pretty JSON, atomically and durably: written to a temporary
/// file of its own name (pid and a counter, so two writers never share one), fsynced, renamed over
/// `path`, and the directory fsynced so the rename survives a power cut.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Replaces `path` with `bytes`, atomically and durably (as [`write_json_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.{}.{}.tmp", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed)));
    let written = std::fs::File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    if let Err(e) = written.and_then(|_| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(anyhow::Error::new(e).context(format!("cannot write {}", path.display())));
    }
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::File::open(dir).and_then(|d| d.sync_all()).with_context(|| format!("cannot sync {}", dir.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_run_status_reads_and_writes_as_its_name_and_an_unknown_one_is_refused() {
        use RunStatus::*;
        for s in [Running, Completed, Decided, Interrupted, Failed, Incomplete] {
            let json = serde_json::to_string(&s).unwrap();
            assert_eq!(json, format!("\"{s}\""));
            assert_eq!(serde_json::from_str::<RunStatus>(&json).unwrap(), s);
        }
        let e = serde_json::from_str::<RunStatus>("\"done\"").unwrap_err().to_string();
        assert!(e.contains("unknown variant `done`, expected one of `running`, `completed`"), "{e}");
    }

    use super::*;

    #[test]
    fn atomic_writes_replace_the_file_and_leave_no_temporary_behind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("results.json");
        write_json_atomic(&path, &serde_json::json!({"n": 1})).unwrap();
        write_json_atomic(&path, &serde_json::json!({"n": 2})).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "{\n  \"n\": 2\n}\n");
        let names: Vec<String> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
        assert_eq!(names, vec!["results.json".to_string()]);
        // A directory in the way: the error names the file, and no temporary is left.
        let blocked = dir.path().join("blocked.json");
        std::fs::create_dir(blocked.join("x").parent().unwrap()).ok();
        std::fs::create_dir_all(blocked.join("x")).unwrap();
        let e = write_json_atomic(&blocked, &1).unwrap_err();
        assert!(format!("{e:#}").contains("blocked.json"), "{e:#}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }
}

#[cfg(test)]
mod resume_tests {
    use super::*;

    #[test]
    fn a_config_edited_since_it_was_written_is_refused_on_resume() {
        let tmp = tempfile::tempdir().unwrap();
        let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/run_manifest.json");
        let m: Manifest = serde_json::from_str(&std::fs::read_to_string(fixture).unwrap()).unwrap();
        m.save(tmp.path()).unwrap();
        assert!(Manifest::load_for_resume(tmp.path()).is_ok(), "as written");
        let path = tmp.path().join("run.json");
        let written: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        for (key, value) in [("seed", Value::from(8)), ("policy", Value::from("random:9")), ("max_steps", Value::from(5))] {
            let mut edited = written.clone();
            edited["config"][key] = value;
            std::fs::write(&path, serde_json::to_string_pretty(&edited).unwrap()).unwrap();
            let e = format!("{:#}", Manifest::load_for_resume(tmp.path()).unwrap_err());
            assert!(e.contains("was edited since fomo-eval wrote it"), "{key}: {e}");
        }
        // Reformatted but the same config: accepted. A run.json without a digest: not checked.
        std::fs::write(&path, serde_json::to_string(&written).unwrap()).unwrap();
        assert!(Manifest::load_for_resume(tmp.path()).is_ok());
        let mut old = written.clone();
        old.as_object_mut().unwrap().remove("config_sha256");
        old["config"]["seed"] = Value::from(8);
        std::fs::write(&path, old.to_string()).unwrap();
        assert!(Manifest::load_for_resume(tmp.path()).is_ok());
    }
}
