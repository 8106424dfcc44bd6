//! The policy boundary: a batch of observations in, one action chunk per observation out.
//!
//! Every policy (built-ins here, FoMoVLA in tch, remote policy servers) implements [`Policy`]. The
//! runtime in [`runtime`] batches requests from all workers waiting at the same time and checks
//! every returned chunk before it reaches a simulator.

pub mod actions;
pub mod builtin;
pub mod remote;
pub mod runtime;

use anyhow::Result;
pub use fomo_core::plan::EpisodeKey;
// What crosses the policy boundary, in core so that readers of it (the recorders) need no
// policy code.
pub use fomo_core::policy_spec::{ActionChunk, CameraVisuals, ChunkWithVisuals, Observation, PointTracks, PolicySpec, PolicyVisuals};

/// How an episode ended, told to policies that keep per-episode state ([`Policy::episode_end`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEnd {
    pub success: bool,
    /// Policy steps executed (warm-up excluded).
    pub steps: usize,
    pub wall_s: f64,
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
