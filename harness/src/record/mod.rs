//! Rollout recording (`--record mcap`): one MCAP file per recorded episode under
//! `RUN/recordings/SUITE/taskNN_trialNN.mcap`, with Foxglove's well-known `foxglove.RawImage`
//! (protobuf) for the images the policy saw, JSON-schema channels for actions, proprio state and
//! episode events, and the episode's metadata as an MCAP metadata record.
//!
//! A file is written as `.mcap.partial` and renamed when the episode ends, so a recording is
//! either complete or visibly partial; partial files of a killed run are deleted when it resumes.
//! Message times are simulation time: policy step x 50 ms (LIBERO's 20 Hz control).

mod protobuf;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::journal::EpisodeRecord;
use crate::plan::EpisodePlan;
use crate::policy::Observation;

const STEP_NS: u64 = 50_000_000;

/// Which episodes are recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordEpisodes {
    All,
    /// Kept only when the episode did not succeed.
    Failures,
    /// The first N trials of every task.
    First(u32),
}

impl std::str::FromStr for RecordEpisodes {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s {
            "all" => RecordEpisodes::All,
            "failures" => RecordEpisodes::Failures,
            n => RecordEpisodes::First(n.parse().map_err(|_| anyhow::anyhow!("--record-episodes takes all, failures or a number, not {n:?}"))?),
        })
    }
}

/// `--record` and `--record-episodes`, as stored in run.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordConfig {
    pub formats: Vec<String>,
    pub episodes: RecordEpisodes,
}

impl RecordConfig {
    pub fn parse(formats: &[String], episodes: Option<RecordEpisodes>) -> Result<Option<Self>> {
        if formats.is_empty() {
            if episodes.is_some() {
                bail!("--record-episodes needs --record FORMAT");
            }
            return Ok(None);
        }
        for f in formats {
            match f.as_str() {
                "mcap" => {}
                "rerun" | "video" => bail!("--record {f} is not available yet (only mcap is; see docs/recording.md)"),
                other => bail!("unknown recording format {other:?} (mcap)"),
            }
        }
        Ok(Some(RecordConfig { formats: formats.to_vec(), episodes: episodes.unwrap_or(RecordEpisodes::All) }))
    }
}

/// Where one run's recordings go.
#[derive(Debug, Clone)]
pub struct Recording {
    pub config: RecordConfig,
    pub dir: PathBuf,
}

impl Recording {
    pub fn new(config: RecordConfig, run_dir: &Path) -> Self {
        Recording { config, dir: run_dir.join("recordings") }
    }

    /// Deletes partial files a killed run left behind.
    pub fn clean_partials(&self) -> Result<usize> {
        let mut n = 0;
        if !self.dir.exists() {
            return Ok(0);
        }
        for suite in std::fs::read_dir(&self.dir)? {
            for f in std::fs::read_dir(suite?.path())? {
                let p = f?.path();
                if p.to_string_lossy().ends_with(".partial") {
                    std::fs::remove_file(&p)?;
                    n += 1;
                }
            }
        }
        Ok(n)
    }

    pub fn path(&self, plan: &EpisodePlan) -> PathBuf {
        self.dir.join(&plan.key.suite).join(format!("task{:02}_trial{:02}.mcap", plan.key.task_index, plan.key.trial))
    }

    /// A recorder for this episode, if it is to be recorded.
    pub fn start(&self, plan: &EpisodePlan) -> Result<Option<EpisodeRecorder>> {
        if let RecordEpisodes::First(n) = self.config.episodes {
            if plan.key.trial >= n {
                return Ok(None);
            }
        }
        EpisodeRecorder::create(self.path(plan), plan, self.config.episodes == RecordEpisodes::Failures).map(Some)
    }
}

pub struct EpisodeRecorder {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    partial: PathBuf,
    path: PathBuf,
    failures_only: bool,
    image_schema: u16,
    cameras: BTreeMap<String, u16>,
    action: u16,
    state: u16,
    event: u16,
    sequence: u32,
}

const ACTION_SCHEMA: &str = r#"{"title":"fomo.Action","type":"object","properties":{"step":{"type":"integer"},"action":{"type":"array","items":{"type":"number"}}}}"#;
const STATE_SCHEMA: &str = r#"{"title":"fomo.State","type":"object","properties":{"step":{"type":"integer"},"proprio":{"type":"object","additionalProperties":{"type":"array","items":{"type":"number"}}}}}"#;
const EVENT_SCHEMA: &str = r#"{"title":"fomo.EpisodeEvent","type":"object","properties":{"step":{"type":"integer"},"event":{"type":"string"},"text":{"type":"string"}}}"#;

impl EpisodeRecorder {
    fn create(path: PathBuf, plan: &EpisodePlan, failures_only: bool) -> Result<Self> {
        let dir = path.parent().expect("recordings live in a suite directory");
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let partial = PathBuf::from(format!("{}.partial", path.display()));
        let file = File::create(&partial).with_context(|| format!("cannot create {}", partial.display()))?;
        let mut w = mcap::WriteOptions::new().compression(None).profile("").library(format!("fomo-eval {}", crate::VERSION)).create(BufWriter::new(file))?;
        let none = BTreeMap::new();
        let image_schema = w.add_schema("foxglove.RawImage", "protobuf", &protobuf::raw_image_descriptor_set())?;
        let mut json_channel = |schema: &str, text: &str, topic: &str| -> Result<u16> {
            let id = w.add_schema(schema, "jsonschema", text.as_bytes())?;
            Ok(w.add_channel(id, topic, "json", &none)?)
        };
        let action = json_channel("fomo.Action", ACTION_SCHEMA, "/action")?;
        let state = json_channel("fomo.State", STATE_SCHEMA, "/state")?;
        let event = json_channel("fomo.EpisodeEvent", EVENT_SCHEMA, "/episode")?;
        let mut r = EpisodeRecorder { writer: Some(w), partial, path, failures_only, image_schema, cameras: BTreeMap::new(), action, state, event, sequence: 0 };
        r.json(r.event, 0, &serde_json::json!({"step": 0, "event": "instruction", "text": plan.task.instruction}))?;
        Ok(r)
    }

    fn write(&mut self, channel: u16, step: usize, data: &[u8]) -> Result<()> {
        let t = step as u64 * STEP_NS;
        self.sequence += 1;
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: self.sequence, log_time: t, publish_time: t };
        self.writer.as_mut().expect("recorder is open").write_to_known_channel(&header, data)?;
        Ok(())
    }

    fn json(&mut self, channel: u16, step: usize, v: &serde_json::Value) -> Result<()> {
        self.write(channel, step, &serde_json::to_vec(v)?)
    }

    /// What the policy is about to see at `step`: its images and the proprio state.
    pub fn observation(&mut self, step: usize, obs: &Observation) -> Result<()> {
        for (cam, img) in &obs.images {
            let channel = match self.cameras.get(cam) {
                Some(&c) => c,
                None => {
                    let schema = self.image_schema;
                    let c = self.writer.as_mut().expect("recorder is open").add_channel(schema, &format!("/camera/{cam}"), "protobuf", &BTreeMap::new())?;
                    self.cameras.insert(cam.clone(), c);
                    c
                }
            };
            let msg = protobuf::raw_image(step as u64 * STEP_NS, cam, img.width as u32, img.height as u32, &img.data);
            self.write(channel, step, &msg)?;
        }
        self.json(self.state, step, &serde_json::json!({"step": step, "proprio": obs.proprio}))
    }

    /// The actions executed from `step` on.
    pub fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()> {
        for (k, a) in actions.iter().enumerate() {
            self.json(self.action, step + k, &serde_json::json!({"step": step + k, "action": a}))?;
        }
        Ok(())
    }

    /// Closes the file with the outcome and the episode's metadata and gives it its final name
    /// (or deletes it: `--record-episodes failures` and the episode succeeded).
    pub fn finish(mut self, rec: &EpisodeRecord, policy: &str) -> Result<Option<PathBuf>> {
        if self.failures_only && rec.success {
            return Ok(None); // Drop deletes the partial file.
        }
        let outcome = serde_json::to_value(rec.outcome)?.as_str().unwrap_or_default().to_string();
        self.json(self.event, rec.steps, &serde_json::json!({"step": rec.steps, "event": "outcome", "text": outcome}))?;
        let mut meta = BTreeMap::from([
            ("suite".to_string(), rec.suite.clone()),
            ("task_index".to_string(), rec.task_index.to_string()),
            ("task_name".to_string(), rec.task_name.clone()),
            ("instruction".to_string(), rec.instruction.clone()),
            ("trial".to_string(), rec.trial.to_string()),
            ("init_state_index".to_string(), rec.init_state_index.to_string()),
            ("seed".to_string(), rec.seed.to_string()),
            ("outcome".to_string(), outcome),
            ("steps".to_string(), rec.steps.to_string()),
            ("max_steps".to_string(), rec.max_steps.to_string()),
            ("policy".to_string(), policy.to_string()),
        ]);
        if let Some(e) = &rec.error {
            meta.insert("error".into(), e.clone());
        }
        let mut w = self.writer.take().expect("recorder is open");
        w.write_metadata(&mcap::records::Metadata { name: "episode".into(), metadata: meta })?;
        w.finish()?;
        drop(w);
        std::fs::rename(&self.partial, &self.path).with_context(|| format!("cannot rename {}", self.partial.display()))?;
        Ok(Some(self.path.clone()))
    }
}

impl Drop for EpisodeRecorder {
    /// An unfinished recording (a worker fault that retries the episode, a discarded success) is
    /// removed rather than left half-written.
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}

