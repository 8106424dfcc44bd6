//! The action head's configuration, with StarVLA's names (`framework.action_model` in its YAML).

use serde::{Deserialize, Serialize};

/// StarVLA's `diffusion_model_cfg` merged with the `DiT-B`/`DiT-L` preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DitConfig {
    pub num_layers: usize,
    pub num_attention_heads: usize,
    pub attention_head_dim: usize,
    /// Width of the VLM states the even blocks cross-attend to.
    pub cross_attention_dim: usize,
    /// Width of the DiT output (the action head's `hidden_size`).
    pub output_dim: usize,
    /// Odd blocks self-attend instead of cross-attending.
    pub interleave_self_attention: bool,
    #[serde(default = "default_norm_eps")]
    pub norm_eps: f64,
    /// Length of the sinusoidal table each block adds before attention.
    #[serde(default = "default_max_pos")]
    pub max_num_positional_embeddings: usize,
}

fn default_norm_eps() -> f64 {
    1e-5
}

fn default_max_pos() -> usize {
    512
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionHeadConfig {
    pub dit: DitConfig,
    pub action_dim: usize,
    /// T: `future_action_window_size + 1`.
    pub action_horizon: usize,
    /// Width of the action decoder (`hidden_size`).
    pub hidden_size: usize,
    /// Number of learned "future tokens" placed before the action tokens.
    pub num_target_vision_tokens: usize,
    /// Rows of the learned position embedding added to action tokens.
    pub max_seq_len: usize,
    #[serde(default = "yes")]
    pub add_pos_embed: bool,
    /// Euler steps at inference (StarVLA: 4).
    pub num_inference_timesteps: usize,
    #[serde(default = "default_buckets")]
    pub num_timestep_buckets: usize,
    /// Width of an optional proprio state (StarVLA's LIBERO recipe sends none).
    #[serde(default)]
    pub state_dim: Option<usize>,
}

fn yes() -> bool {
    true
}

fn default_buckets() -> usize {
    1000
}

impl DitConfig {
    pub fn inner_dim(&self) -> usize {
        self.num_attention_heads * self.attention_head_dim
    }
}
