//! What a run writes beside its journal, as stored in run.json and named on disk: which episodes
//! are recorded and where a recording goes (the recorders are `fomo_recording`), and the part files
//! of a demonstration dataset (`fomo-eval demos`).

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::{Deserialize, Serialize};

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
            n => RecordEpisodes::First(
                n.parse().map_err(|_| anyhow::anyhow!("--record-episodes takes all, failures or a number, not {n:?}"))?,
            ),
        })
    }
}

/// A recording format (`--record`): run.json stores its name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RecordFormat {
    /// Foxglove's well-known schemas, raw RGB frames.
    #[serde(rename = "mcap")]
    Mcap,
    /// The same with JPEG frames (`foxglove.CompressedImage`).
    #[serde(rename = "mcap:jpeg")]
    McapJpeg,
    /// A Rerun `.rrd` on a `step` timeline.
    #[serde(rename = "rerun")]
    Rerun,
    /// An MP4 (H.264) of the cameras side by side.
    #[serde(rename = "video")]
    Video,
}

impl RecordFormat {
    pub const ALL: [RecordFormat; 4] = [RecordFormat::Mcap, RecordFormat::McapJpeg, RecordFormat::Rerun, RecordFormat::Video];

    pub fn name(self) -> &'static str {
        match self {
            RecordFormat::Mcap => "mcap",
            RecordFormat::McapJpeg => "mcap:jpeg",
            RecordFormat::Rerun => "rerun",
            RecordFormat::Video => "video",
        }
    }

    /// The extension of its file (after [`episode_stem`]).
    pub fn extension(self) -> &'static str {
        match self {
            RecordFormat::Mcap | RecordFormat::McapJpeg => "mcap",
            RecordFormat::Rerun => "rrd",
            RecordFormat::Video => "mp4",
        }
    }
}

impl std::str::FromStr for RecordFormat {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        let names: Vec<&str> = RecordFormat::ALL.iter().map(|f| f.name()).collect();
        RecordFormat::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| anyhow::anyhow!("unknown recording format {s:?} ({})", names.join(", ")))
    }
}

/// `--record` and `--record-episodes`, as stored in run.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordConfig {
    pub formats: Vec<RecordFormat>,
    pub episodes: RecordEpisodes,
}

/// `RECORDINGS/SUITE/taskNN_trialNN` (add the format's extension): the one place that names a recording.
pub fn episode_stem(recordings: &Path, suite: &str, task_index: usize, trial: u32) -> PathBuf {
    recordings.join(suite).join(format!("task{task_index:02}_trial{trial:02}"))
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DemosConfig {
    /// The dataset directory (`--out`); the run itself lives in `DIR/run`.
    pub dir: PathBuf,
    /// Camera renders (height, width); LIBERO's released datasets use 128 x 128.
    pub image_size: [u32; 2],
    /// Which scenes the demonstrations start from (older recordings: the official init states).
    #[serde(default)]
    pub scenes: Scenes,
}

/// Where demonstrations start: LIBERO's fixed init states, or scenes the env's own reset draws
/// from the BDDL's placement regions, which no official init state holds (held out from every
/// evaluation on the official states).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Scenes {
    /// Trial k starts from official init state k (LIBERO's way of recording).
    #[default]
    Official,
    /// Trial k starts from the scene of the env's (k+1)-th reset after it was built with the
    /// run's seed (`--scene-seed`), no init state set.
    Drawn,
}

/// One task's entry of `OUT/demos.json` (`fomo-eval demos` writes it; `policy train` reads which
/// scenes a file's demonstrations started from).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TaskDemos {
    pub suite: String,
    pub task_index: usize,
    pub task_name: String,
    pub attempted: u64,
    pub saved: u64,
    /// Trials whose demonstrations are in the file, in order: demo_i = trials[i]. Official
    /// scenes: trial k = official init state k. Drawn scenes: the env's (k+1)-th reset after it
    /// was built with `seed`.
    pub trials: Vec<u32>,
    pub file: Option<PathBuf>,
    pub samples: u64,
    /// Absent from files written before drawn scenes existed: those are official.
    #[serde(default)]
    pub scenes: Scenes,
    /// The env seed the scenes were reached with (None in files written before it was recorded).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Drawn scenes: per saved demonstration (in `trials` order), the distance to the nearest
    /// official init state (largest absolute difference of the flattened sim state).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nearest_official: Vec<Option<f64>>,
}

impl DemosConfig {
    pub fn parts_dir(&self) -> PathBuf {
        self.dir.join(".parts")
    }
}

pub fn part_path(parts: &Path, suite: &str, task_name: &str, trial: u32) -> PathBuf {
    parts.join(suite).join(task_name).join(format!("trial{trial:03}.hdf5"))
}

pub fn part_key(trial: u32) -> String {
    format!("trial_{trial}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_format_reads_and_writes_as_its_name() {
        for f in RecordFormat::ALL {
            assert_eq!(f.name().parse::<RecordFormat>().unwrap(), f);
            assert_eq!(serde_json::to_string(&f).unwrap(), format!("\"{}\"", f.name()), "run.json keeps the names");
        }
        let e = "mp4".parse::<RecordFormat>().unwrap_err().to_string();
        assert_eq!(e, "unknown recording format \"mp4\" (mcap, mcap:jpeg, rerun, video)");
    }
}
