//! Rollout recording (`--record mcap,rerun,video`): one file per format and recorded episode under
//! `RUN/recordings/SUITE/taskNN_trialNN.{mcap,rrd,mp4}`. MCAP: Foxglove's well-known
//! `foxglove.RawImage` (protobuf) for the images the policy saw (`mcap:jpeg`: `foxglove.CompressedImage`
//! with JPEG frames instead), JSON-schema channels for actions,
//! proprio state and episode events, and the episode's metadata as an MCAP metadata record.
//! Rerun: the same on a `step` timeline (rerun_file.rs). MP4: the cameras side by side (video.rs).
//!
//! A file is written as `.mcap.partial` and renamed when the episode ends, so a recording is
//! either complete or visibly partial; partial files of a killed run are deleted when it resumes.
//! Message times are simulation time: policy step x 50 ms (LIBERO's 20 Hz control).

mod mcap_file;
mod overlay;
mod protobuf;
mod rerun_file;
mod video;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::journal::EpisodeRecord;
use crate::plan::EpisodePlan;
use crate::policy::{Observation, PolicyVisuals};

const STEP_NS: u64 = 50_000_000;
/// `mcap:jpeg`: 4:2:0 at quality 90, ~10-20x smaller than raw RGB frames and visually lossless.
const MCAP_JPEG_QUALITY: u8 = 90;
/// LIBERO's control rate: video frames are shown at 20 / (actions per policy call) per second.
const CONTROL_HZ: f64 = 20.0;

pub use fomo_core::outputs::{episode_stem, RecordConfig, RecordEpisodes, RecordFormat};

/// `--record` and `--record-episodes` checked: ffmpeg present for video.
pub fn parse_config(formats: &[RecordFormat], episodes: Option<RecordEpisodes>) -> Result<Option<RecordConfig>> {
    if formats.is_empty() {
        if episodes.is_some() {
            bail!("--record-episodes needs --record FORMAT");
        }
        return Ok(None);
    }
    if formats.contains(&RecordFormat::Video) {
        video::check_ffmpeg()?;
    }
    Ok(Some(RecordConfig { formats: formats.to_vec(), episodes: episodes.unwrap_or(RecordEpisodes::All) }))
}

/// Each camera's image size (width, height) at the last observation: visual outputs are drawn in
/// its pixels.
type Sizes = BTreeMap<String, (usize, usize)>;

/// One format's file of one episode: what a recording format implements (one module each).
trait Sink: Send {
    /// What the policy is about to see at `step`: its images and the proprio state.
    fn observation(&mut self, step: usize, obs: &Observation) -> Result<()>;
    /// What the policy predicted from the observation of `step` beside its actions.
    fn visuals(&mut self, step: usize, v: &PolicyVisuals, sizes: &Sizes) -> Result<()>;
    /// The actions executed from `step` on.
    fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()>;
    /// Writes the episode's end and closes the file.
    fn finish(self: Box<Self>, rec: &EpisodeRecord, policy: &str) -> Result<()>;
}

/// The sink of `format` writing to `partial`.
fn open_sink(format: RecordFormat, partial: &Path, plan: &EpisodePlan, fps: f64) -> Result<Box<dyn Sink>> {
    let perturbation = plan.task.perturbation.as_ref();
    Ok(match format {
        RecordFormat::Mcap => Box::new(mcap_file::McapEpisode::create(partial, &plan.prompt, perturbation, None)?),
        RecordFormat::McapJpeg => Box::new(mcap_file::McapEpisode::create(partial, &plan.prompt, perturbation, Some(MCAP_JPEG_QUALITY))?),
        RecordFormat::Rerun => Box::new(rerun_file::RerunEpisode::create(partial, &plan.prompt, perturbation)?),
        RecordFormat::Video => Box::new(video::VideoSink::new(partial.to_path_buf(), fps)),
    })
}

/// Where one run's recordings go.
#[derive(Debug, Clone)]
pub struct Recording {
    pub config: RecordConfig,
    pub dir: PathBuf,
    /// Actions per policy call (one video frame each).
    pub actions_per_frame: usize,
}

impl Recording {
    pub fn new(config: RecordConfig, run_dir: &Path, actions_per_frame: usize) -> Self {
        Recording { config, dir: run_dir.join("recordings"), actions_per_frame: actions_per_frame.max(1) }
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

    /// The recording of an episode, without extension.
    pub fn stem(&self, plan: &EpisodePlan) -> PathBuf {
        episode_stem(&self.dir, &plan.key.suite, plan.key.task_index, plan.key.trial)
    }

    /// A recorder for this episode, if it is to be recorded.
    pub fn start(&self, plan: &EpisodePlan) -> Result<Option<EpisodeRecorder>> {
        if let RecordEpisodes::First(n) = self.config.episodes {
            if plan.key.trial >= n {
                return Ok(None);
            }
        }
        let stem = self.stem(plan);
        let dir = stem.parent().expect("recordings live in a suite directory");
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let mut r = EpisodeRecorder {
            sinks: Vec::new(),
            sizes: BTreeMap::new(),
            files: Vec::new(),
            failures_only: self.config.episodes == RecordEpisodes::Failures,
        };
        let fps = CONTROL_HZ / self.actions_per_frame as f64;
        for &f in &self.config.formats {
            let ext = f.extension();
            let partial = PathBuf::from(format!("{}.{ext}.partial", stem.display()));
            r.files.push((partial.clone(), stem.with_extension(ext)));
            r.sinks.push(open_sink(f, &partial, plan, fps)?);
        }
        Ok(Some(r))
    }
}

/// One episode's recording in every requested format.
pub struct EpisodeRecorder {
    sinks: Vec<Box<dyn Sink>>,
    sizes: Sizes,
    /// (partial, final) paths.
    files: Vec<(PathBuf, PathBuf)>,
    failures_only: bool,
}

impl EpisodeRecorder {
    /// What the policy is about to see at `step`: its images and the proprio state.
    pub fn observation(&mut self, step: usize, obs: &Observation) -> Result<()> {
        self.sizes = obs.images.iter().map(|(c, i)| (c.clone(), (i.width, i.height))).collect();
        self.sinks.iter_mut().try_for_each(|s| s.observation(step, obs))
    }

    /// What the policy predicted from the observation of `step` beside its actions (tracks,
    /// change heatmap): native annotations in MCAP and Rerun, painted onto the video frame.
    pub fn visuals(&mut self, step: usize, v: &PolicyVisuals) -> Result<()> {
        let sizes = &self.sizes;
        self.sinks.iter_mut().try_for_each(|s| s.visuals(step, v, sizes))
    }

    /// The actions executed from `step` on.
    pub fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()> {
        self.sinks.iter_mut().try_for_each(|s| s.actions(step, actions))
    }

    /// Closes every file and gives it its final name, or deletes them all when only failures are
    /// kept and the episode succeeded. Returns the files kept.
    pub fn finish(mut self, rec: &EpisodeRecord, policy: &str) -> Result<Vec<PathBuf>> {
        if self.failures_only && rec.success {
            return Ok(Vec::new()); // Drop deletes the partial files.
        }
        for sink in std::mem::take(&mut self.sinks) {
            sink.finish(rec, policy)?;
        }
        let mut kept = Vec::new();
        for (partial, path) in std::mem::take(&mut self.files) {
            if partial.exists() {
                std::fs::rename(&partial, &path).with_context(|| format!("cannot rename {}", partial.display()))?;
                kept.push(path);
            }
        }
        Ok(kept)
    }
}

impl Drop for EpisodeRecorder {
    /// An unfinished recording (a worker fault that retries the episode, a discarded success) is
    /// removed rather than left half-written.
    fn drop(&mut self) {
        self.sinks.clear();
        for (partial, _) in &self.files {
            let _ = std::fs::remove_file(partial);
        }
    }
}

impl Sink for mcap_file::McapEpisode {
    fn observation(&mut self, step: usize, obs: &Observation) -> Result<()> {
        mcap_file::McapEpisode::observation(self, step, obs)
    }
    fn visuals(&mut self, step: usize, v: &PolicyVisuals, sizes: &Sizes) -> Result<()> {
        mcap_file::McapEpisode::visuals(self, step, v, sizes)
    }
    fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()> {
        mcap_file::McapEpisode::actions(self, step, actions)
    }
    fn finish(self: Box<Self>, rec: &EpisodeRecord, policy: &str) -> Result<()> {
        mcap_file::McapEpisode::finish(*self, rec, policy)
    }
}

impl Sink for rerun_file::RerunEpisode {
    fn observation(&mut self, step: usize, obs: &Observation) -> Result<()> {
        rerun_file::RerunEpisode::observation(self, step, obs)
    }
    fn visuals(&mut self, _step: usize, v: &PolicyVisuals, sizes: &Sizes) -> Result<()> {
        rerun_file::RerunEpisode::visuals(self, v, sizes)
    }
    fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()> {
        rerun_file::RerunEpisode::actions(self, step, actions)
    }
    fn finish(self: Box<Self>, rec: &EpisodeRecord, _policy: &str) -> Result<()> {
        rerun_file::RerunEpisode::finish(*self, rec)
    }
}

impl Sink for video::VideoSink {
    fn observation(&mut self, _step: usize, obs: &Observation) -> Result<()> {
        self.observation(obs)
    }
    fn visuals(&mut self, _step: usize, v: &PolicyVisuals, _sizes: &Sizes) -> Result<()> {
        self.paint(v);
        Ok(())
    }
    fn actions(&mut self, _step: usize, _actions: &[Vec<f64>]) -> Result<()> {
        Ok(())
    }
    fn finish(self: Box<Self>, _rec: &EpisodeRecord, _policy: &str) -> Result<()> {
        video::VideoSink::finish(*self)
    }
}

// The modules of the crates below, under the names the modules here use.
use fomo_core::policy_spec as policy;
use fomo_core::{image, journal, plan, VERSION};
