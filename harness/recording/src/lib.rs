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

use crate::image::Image;
use crate::journal::EpisodeRecord;
use crate::plan::EpisodePlan;
use crate::policy::{Observation, PolicyVisuals};

const STEP_NS: u64 = 50_000_000;
/// `mcap:jpeg`: 4:2:0 at quality 90, ~10-20x smaller than raw RGB frames and visually lossless.
const MCAP_JPEG_QUALITY: u8 = 90;
/// LIBERO's control rate: video frames are shown at 20 / (actions per policy call) per second.
const CONTROL_HZ: f64 = 20.0;

pub use fomo_core::outputs::{episode_stem, RecordConfig, RecordEpisodes};

/// `--record` and `--record-episodes` checked: known formats, ffmpeg present for video.
pub fn parse_config(formats: &[String], episodes: Option<RecordEpisodes>) -> Result<Option<RecordConfig>> {
    if formats.is_empty() {
        if episodes.is_some() {
            bail!("--record-episodes needs --record FORMAT");
        }
        return Ok(None);
    }
    for f in formats {
        match f.as_str() {
            "mcap" | "mcap:jpeg" | "rerun" => {}
            "video" => video::check_ffmpeg()?,
            other => bail!("unknown recording format {other:?} (mcap, mcap:jpeg, rerun, video)"),
        }
    }
    Ok(Some(RecordConfig { formats: formats.to_vec(), episodes: episodes.unwrap_or(RecordEpisodes::All) }))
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
            mcap: None,
            rerun: None,
            video: None,
            pending_frame: Vec::new(),
            sizes: BTreeMap::new(),
            files: Vec::new(),
            failures_only: self.config.episodes == RecordEpisodes::Failures,
        };
        let perturbation = plan.task.perturbation.as_ref();
        for f in &self.config.formats {
            let ext = match f.as_str() {
                "mcap" | "mcap:jpeg" => "mcap",
                "rerun" => "rrd",
                _ => "mp4",
            };
            let partial = PathBuf::from(format!("{}.{ext}.partial", stem.display()));
            r.files.push((partial.clone(), stem.with_extension(ext)));
            match ext {
                "mcap" => {
                    let jpeg = (f == "mcap:jpeg").then_some(MCAP_JPEG_QUALITY);
                    r.mcap = Some(mcap_file::McapEpisode::create(&partial, &plan.prompt, perturbation, jpeg)?)
                }
                "rrd" => r.rerun = Some(rerun_file::RerunEpisode::create(&partial, &plan.prompt, perturbation)?),
                _ => r.video = Some(video::VideoEpisode::new(partial, CONTROL_HZ / self.actions_per_frame as f64)),
            }
        }
        Ok(Some(r))
    }
}

/// One episode's recording in every requested format.
pub struct EpisodeRecorder {
    mcap: Option<mcap_file::McapEpisode>,
    rerun: Option<rerun_file::RerunEpisode>,
    video: Option<video::VideoEpisode>,
    /// The video frame of the last observation: written once the policy's visual outputs, if
    /// any, are painted on it (at the next observation or the end).
    pending_frame: Vec<(String, Image)>,
    /// Each camera's image size at the last observation: visual outputs are drawn in its pixels.
    sizes: BTreeMap<String, (usize, usize)>,
    /// (partial, final) paths.
    files: Vec<(PathBuf, PathBuf)>,
    failures_only: bool,
}

impl EpisodeRecorder {
    /// What the policy is about to see at `step`: its images and the proprio state.
    pub fn observation(&mut self, step: usize, obs: &Observation) -> Result<()> {
        if let Some(m) = self.mcap.as_mut() {
            m.observation(step, obs)?;
        }
        if let Some(r) = self.rerun.as_mut() {
            r.observation(step, obs)?;
        }
        self.sizes = obs.images.iter().map(|(c, i)| (c.clone(), (i.width, i.height))).collect();
        if self.video.is_some() {
            self.flush_frame()?;
            self.pending_frame = obs.images.iter().map(|(c, i)| (c.clone(), i.clone())).collect();
        }
        Ok(())
    }

    fn flush_frame(&mut self) -> Result<()> {
        let frame = std::mem::take(&mut self.pending_frame);
        match self.video.as_mut() {
            Some(v) if !frame.is_empty() => v.frame(frame.iter().map(|(_, i)| i).collect::<Vec<_>>().as_slice()),
            _ => Ok(()),
        }
    }

    /// What the policy predicted from the observation of `step` beside its actions (tracks,
    /// change heatmap): native annotations in MCAP and Rerun, painted onto the video frame.
    pub fn visuals(&mut self, step: usize, v: &PolicyVisuals) -> Result<()> {
        if let Some(m) = self.mcap.as_mut() {
            m.visuals(step, v, &self.sizes)?;
        }
        if let Some(r) = self.rerun.as_mut() {
            r.visuals(v, &self.sizes)?;
        }
        for cam in &v.cameras {
            if let Some((_, img)) = self.pending_frame.iter_mut().find(|(c, _)| *c == cam.camera) {
                overlay::paint(img, cam);
            }
        }
        Ok(())
    }

    /// The actions executed from `step` on.
    pub fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()> {
        if let Some(m) = self.mcap.as_mut() {
            m.actions(step, actions)?;
        }
        if let Some(r) = self.rerun.as_mut() {
            r.actions(step, actions)?;
        }
        Ok(())
    }

    /// Closes every file and gives it its final name, or deletes them all when only failures are
    /// kept and the episode succeeded. Returns the files kept.
    pub fn finish(mut self, rec: &EpisodeRecord, policy: &str) -> Result<Vec<PathBuf>> {
        if self.failures_only && rec.success {
            return Ok(Vec::new()); // Drop deletes the partial files.
        }
        if let Some(m) = self.mcap.take() {
            m.finish(rec, policy)?;
        }
        if let Some(r) = self.rerun.take() {
            r.finish(rec)?;
        }
        self.flush_frame()?;
        if let Some(v) = self.video.take() {
            v.finish()?;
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
        self.mcap.take();
        self.rerun.take();
        self.video.take();
        for (partial, _) in &self.files {
            let _ = std::fs::remove_file(partial);
        }
    }
}

// The modules of the crates below, under the names the modules here use.
use fomo_core::policy_spec as policy;
use fomo_core::{image, journal, plan, VERSION};
