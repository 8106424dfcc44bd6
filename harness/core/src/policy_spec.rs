//! What a policy needs from the harness (cameras, image size, chunk, batch), as run.json stores it.
//! The policies themselves are `fomo_policy`; the spec lives here because the plan and the manifest
//! are built from it.

use serde::{Deserialize, Serialize};

use crate::image::ResizeMethod;

/// What the harness must provide to a policy and what it gets back.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PolicySpec {
    /// The `--policy` spec string that built it.
    pub name: String,
    /// Simulator cameras the policy reads; only these are rendered.
    pub cameras: Vec<String>,
    /// Policy input size (height, width); renders are resized to it.
    pub image_size: [u32; 2],
    /// Actions per chunk (T); `--replan-every` defaults to it.
    pub chunk_len: usize,
    /// Action dimension (D) in the environment's convention.
    pub action_dim: usize,
    /// Largest batch the policy accepts in one call.
    pub max_batch: usize,
    /// The resize filter the policy's own client uses, if it has a convention (`--resize` wins).
    #[serde(default)]
    pub resize: Option<ResizeMethod>,
    /// Datasets the policy says it was trained on (checkpoint config / preset `training_data`);
    /// `--zero-shot` refuses a policy trained on LIBERO-Plus.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub training_data: Vec<String>,
    /// The privileged expert: it runs inside the worker next to the simulator (it reads state no
    /// observation carries), so episodes ask the worker for its actions instead of calling `act`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub runs_in_worker: bool,
}
