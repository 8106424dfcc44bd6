//! The policy boundary: a batch of observations in, one action chunk per observation out.
//!
//! Every policy (built-ins here, FoMoVLA in tch, remote policy servers) implements [`Policy`]. The
//! runtime in [`runtime`] batches requests from all workers waiting at the same time and checks
//! every returned chunk before it reaches a simulator.

pub mod actions;
pub mod builtin;
pub mod remote;
pub mod runtime;

use std::collections::BTreeMap;

use anyhow::Result;
use serde::Serialize;

use crate::image::Image;

pub use fomo_core::plan::EpisodeKey;
pub use fomo_core::policy_spec::PolicySpec;

/// One observation as the policy sees it: images already rotated and resized.
/// (The built-in policies ignore the content; model policies read all of it.)
#[derive(Debug, Clone)]
#[allow(dead_code)]
pub struct Observation {
    pub episode: EpisodeKey,
    /// Policy steps executed so far in this episode (warm-up excluded).
    pub step: usize,
    pub instruction: String,
    pub images: BTreeMap<String, Image>,
    pub proprio: BTreeMap<String, Vec<f64>>,
}

/// How an episode ended, told to policies that keep per-episode state ([`Policy::episode_end`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEnd {
    pub success: bool,
    /// Policy steps executed (warm-up excluded).
    pub steps: usize,
    pub wall_s: f64,
}

/// T × D actions in the environment's convention (LIBERO: OSC_POSE deltas, gripper -1 open / +1 closed).
pub type ActionChunk = Vec<Vec<f64>>;

/// A chunk and what the model can show about it (`Policy::act_with_visuals`).
pub type ChunkWithVisuals = (ActionChunk, Option<PolicyVisuals>);

/// What a model predicts beside its actions, for recorders to draw (FoMoVLA's optional heads):
/// one entry per camera the model read, in its camera order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PolicyVisuals {
    pub cameras: Vec<CameraVisuals>,
}

/// Per-token predictions on one camera's image. Coordinates are fractions of the width and height
/// of the image the policy saw (x right, y down, origin at its top-left corner), so they scale to
/// any rendering of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraVisuals {
    pub camera: String,
    /// (rows, cols) of the image-token grid; per-token values are listed row by row.
    pub grid: [usize; 2],
    pub tracks: Option<PointTracks>,
    /// Predicted change per token: the cosine distance (0 = no change, up to 2) between the
    /// token's current features and the foresight decoder's prediction of its future features.
    pub change: Option<Vec<f32>>,
}

/// N point tracks, one from the centre of each image token, over T future frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointTracks {
    pub queries: Vec<[f32; 2]>,
    /// N × T positions.
    pub points: Vec<Vec<[f32; 2]>>,
    /// N × T probabilities that the point is visible, when the model has a visibility head.
    pub visibility: Option<Vec<Vec<f32>>>,
}

pub trait Policy: Send + Sync {
    fn spec(&self) -> &PolicySpec;
    /// Must return exactly one result per observation, in order. A failed observation fails only
    /// its own episode (a remote server may reject one request and answer the others).
    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>>;
    /// `act` plus what the model can show about its prediction; called instead of `act` only for
    /// batches with a recorded episode, so a model's extra outputs cost nothing otherwise. The
    /// actions must be exactly those `act` returns.
    fn act_with_visuals(&self, batch: &[Observation]) -> Vec<Result<ChunkWithVisuals>> {
        self.act(batch).into_iter().map(|r| r.map(|c| (c, None))).collect()
    }
    /// Per call since the last ask, each stage's wall time in ms (`policy bench --stages`); empty
    /// for policies that do not time their stages.
    fn take_stage_times(&self) -> Vec<Vec<(&'static str, f64)>> {
        Vec::new()
    }
    /// Called once when an episode this policy acted in has ended, whatever its outcome (also a
    /// worker fault that will run it again), before that worker's next episode. For policies with
    /// per-episode state, such as a vla-eval session; stateless ones ignore it.
    fn episode_end(&self, _episode: &EpisodeKey, _end: &EpisodeEnd) {}
    /// What the run manifest should record about this policy beyond its spec (presets, servers).
    fn describe(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

// Core modules under the names the modules here use.
use fomo_core::{image, rng};
