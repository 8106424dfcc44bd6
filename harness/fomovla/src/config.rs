//! A FoMoVLA / StarVLA-GR00T checkpoint's `config.json`: every dimension, the token layout, the
//! prompt segments, the processor settings, the action head (StarVLA's names, `framework.action_model`
//! in its YAML) and how actions are un-normalized. Unknown keys are errors, so a typo never falls
//! back to a default silently.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::image::ResizeMethod;
use fomo_policy::actions::{Gripper, NormMode};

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

pub const FORMAT: &str = "fomo-eval/fomovla-v1";

/// Every key of `value` that the format does not know, as dotted paths. The known keys are those
/// of a complete config (the paper-size preset, which sets every optional field) serialized back.
fn unknown_keys(value: &serde_json::Value) -> Vec<String> {
    fn walk(v: &serde_json::Value, known: &serde_json::Value, path: &str, out: &mut Vec<String>) {
        let (Some(obj), Some(schema)) = (v.as_object(), known.as_object()) else { return };
        for (k, sub) in obj {
            let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
            match schema.get(k) {
                None => out.push(p),
                Some(s) => walk(sub, s, &p, out),
            }
        }
    }
    let complete: FomoVlaConfig = serde_json::from_str(include_str!("../presets/paper.json")).expect("the paper preset parses");
    let known = serde_json::to_value(complete).expect("a config serializes");
    let mut out = Vec::new();
    walk(value, &known, "", &mut out);
    out
}

/// Qwen3-VL's vision tower (`vision_config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    pub depth: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_heads: usize,
    #[serde(default = "three")]
    pub in_channels: usize,
    pub patch_size: usize,
    pub temporal_patch_size: usize,
    pub spatial_merge_size: usize,
    /// Width of the merged image tokens (the LM's hidden size).
    pub out_hidden_size: usize,
    /// Rows of the learned position table (a square grid, bilinearly resampled per image).
    pub num_position_embeddings: usize,
    /// Blocks whose outputs are merged and added to the LM states after decoder layers 0, 1, ...
    pub deepstack_visual_indexes: Vec<usize>,
    #[serde(default = "vision_theta")]
    pub rope_theta: f64,
}

fn three() -> usize {
    3
}

fn vision_theta() -> f64 {
    10000.0
}

/// Qwen3-VL's language model (`text_config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub num_key_value_heads: usize,
    pub head_dim: usize,
    pub rms_norm_eps: f64,
    pub rope_theta: f64,
    /// Interleaved M-RoPE: frequencies given to the (t, h, w) axes; sums to head_dim / 2.
    pub mrope_section: [usize; 3],
    /// Whether the LM head shares the embedding matrix (only matters for parameter counts: the head
    /// is never run).
    #[serde(default)]
    pub tie_word_embeddings: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Segment {
    Instruction,
    Image,
    Foresight,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionLayout {
    /// Plain causal (vanilla StarVLA-GR00T).
    Causal,
    /// Causal, except that the foresight tokens see each other both ways (FoMoVLA).
    ForesightBidirectional,
}

/// The order of the user turn's segments, the number of foresight tokens and the attention mask.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayoutConfig {
    pub order: Vec<Segment>,
    pub num_foresight_tokens: usize,
    pub attention: AttentionLayout,
}

/// The chat template written out as segments: prefix, then the segments in layout order, then suffix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PromptConfig {
    pub prefix: String,
    /// Text of the instruction segment; `{instruction}` is replaced (StarVLA's `CoT_prompt`).
    pub instruction: String,
    pub suffix: String,
    pub image_token: String,
    pub vision_start_token: String,
    pub vision_end_token: String,
    pub foresight_token: String,
    pub pad_token: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessorConfig {
    /// The policy's input image (height, width); the harness resizes renders to it.
    pub input_size: [u32; 2],
    /// The filter the harness uses for that resize (StarVLA's LIBERO client: PIL bilinear).
    #[serde(default = "bilinear")]
    pub client_resize: ResizeMethod,
    /// Qwen-VL's pixel bounds (`shortest_edge` / `longest_edge`): a 224x224 input becomes 256x256.
    pub min_pixels: usize,
    pub max_pixels: usize,
    pub image_mean: [f64; 3],
    pub image_std: [f64; 3],
}

fn bilinear() -> ResizeMethod {
    ResizeMethod::Bilinear
}

/// From normalized model output to env actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionsConfig {
    /// Key in `dataset_statistics.json`.
    pub dataset: String,
    /// One mode per action dimension.
    pub normalization: Vec<NormMode>,
    /// The gripper dimension: binarized at 0.5 and converted to the env's sign convention.
    pub gripper_index: Option<usize>,
    pub gripper: Gripper,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Architecture {
    Fomovla,
    StarvlaGr00t,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FomoVlaConfig {
    pub format: String,
    pub architecture: Architecture,
    pub vision: VisionConfig,
    pub text: TextConfig,
    pub layout: LayoutConfig,
    pub prompt: PromptConfig,
    pub processor: ProcessorConfig,
    pub action_model: ActionHeadConfig,
    pub actions: ActionsConfig,
    /// Simulator cameras whose images the model reads, in prompt order.
    pub cameras: Vec<String>,
    /// Datasets the checkpoint was trained on, as its training config names them (optional;
    /// `--zero-shot` refuses LIBERO-Plus data).
    #[serde(default)]
    pub training_data: Vec<String>,
    /// Which scenes of each task the training data started from (`policy train` copies them from
    /// the data's `demos.json`); `run` records a deviation for episodes on those scenes.
    #[serde(default)]
    pub training_scenes: Vec<fomo_core::policy_spec::TrainingScenes>,
    /// FoMoVLA's optional visualization heads (docs/fomovla.md, "Optional heads"). Each is built
    /// only when the checkpoint carries its tensors and runs only when something records.
    #[serde(default)]
    pub heads: Option<HeadsConfig>,
}

/// Dimensions of the optional heads that their tensor shapes alone do not give away.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsConfig {
    /// T: future frames of each predicted point track.
    pub track_horizon: usize,
    /// Width of the heads' MLPs (LayerNorm -> Linear -> GELU -> Linear).
    pub hidden_size: usize,
    /// Attention heads of the foresight decoder's cross-attention onto the foresight tokens.
    pub decoder_num_heads: usize,
}

impl FomoVlaConfig {
    pub fn from_json(text: &str) -> Result<Self> {
        let value: serde_json::Value = serde_json::from_str(text)?;
        let unknown = unknown_keys(&value);
        if !unknown.is_empty() {
            bail!("unknown config keys (a typo never falls back to a default): {}", unknown.join(", "));
        }
        let c: FomoVlaConfig = serde_json::from_value(value)?;
        c.validate()?;
        Ok(c)
    }

    /// Every inconsistency at once.
    pub fn validate(&self) -> Result<()> {
        let mut p = Vec::new();
        let (v, t, l, a) = (&self.vision, &self.text, &self.layout, &self.action_model);
        if self.format != FORMAT {
            p.push(format!("format is {:?}, this build reads {FORMAT:?}", self.format));
        }
        if v.hidden_size % v.num_heads != 0 || (v.hidden_size / v.num_heads) % 4 != 0 {
            p.push(format!("vision hidden_size {} must split into {} heads of a multiple of 4", v.hidden_size, v.num_heads));
        }
        let side = (v.num_position_embeddings as f64).sqrt() as usize;
        if side * side != v.num_position_embeddings {
            p.push(format!("vision num_position_embeddings {} is not a square", v.num_position_embeddings));
        }
        if v.out_hidden_size != t.hidden_size {
            p.push(format!("vision out_hidden_size {} != text hidden_size {}", v.out_hidden_size, t.hidden_size));
        }
        if let Some(&i) = v.deepstack_visual_indexes.iter().find(|&&i| i >= v.depth) {
            p.push(format!("deepstack index {i} is not a vision block (depth {})", v.depth));
        }
        if v.deepstack_visual_indexes.len() > t.num_hidden_layers {
            p.push("more DeepStack taps than decoder layers".into());
        }
        if t.mrope_section.iter().sum::<usize>() * 2 != t.head_dim {
            p.push(format!("mrope_section {:?} must sum to head_dim / 2 = {}", t.mrope_section, t.head_dim / 2));
        }
        if t.num_key_value_heads == 0 || t.num_attention_heads % t.num_key_value_heads != 0 {
            p.push(format!("{} attention heads do not group over {} kv heads", t.num_attention_heads, t.num_key_value_heads));
        }
        let count = |s: Segment| l.order.iter().filter(|&&x| x == s).count();
        if count(Segment::Instruction) != 1 || count(Segment::Image) != 1 || count(Segment::Foresight) > 1 {
            p.push(format!("layout.order {:?} needs instruction and image once, foresight at most once", l.order));
        }
        if (count(Segment::Foresight) == 1) != (l.num_foresight_tokens > 0) {
            p.push("layout: a foresight segment needs num_foresight_tokens > 0 and vice versa".into());
        }
        if l.attention == AttentionLayout::ForesightBidirectional && l.num_foresight_tokens == 0 {
            p.push("attention foresight_bidirectional without foresight tokens".into());
        }
        if self.architecture == Architecture::StarvlaGr00t && l.num_foresight_tokens > 0 {
            p.push("architecture starvla-gr00t has no foresight tokens".into());
        }
        if a.dit.cross_attention_dim != t.hidden_size {
            p.push(format!("action_model.dit.cross_attention_dim {} != text hidden_size {}", a.dit.cross_attention_dim, t.hidden_size));
        }
        if self.actions.normalization.len() != a.action_dim {
            p.push(format!("actions.normalization has {} modes for action_dim {}", self.actions.normalization.len(), a.action_dim));
        }
        if self.actions.gripper_index.is_some_and(|g| g >= a.action_dim) {
            p.push("actions.gripper_index is outside the action".into());
        }
        if self.cameras.is_empty() {
            p.push("cameras is empty".into());
        }
        let [h, w] = self.processor.input_size;
        if h == 0 || w == 0 {
            p.push("processor.input_size must be positive".into());
        }
        if let Some(hc) = &self.heads {
            if hc.track_horizon == 0 || hc.hidden_size == 0 {
                p.push("heads.track_horizon and heads.hidden_size must be positive".into());
            }
            if hc.decoder_num_heads == 0 || t.hidden_size % hc.decoder_num_heads != 0 {
                p.push(format!("heads.decoder_num_heads {} must divide text hidden_size {}", hc.decoder_num_heads, t.hidden_size));
            }
        }
        if !self.prompt.instruction.contains("{instruction}") {
            p.push("prompt.instruction must contain {instruction}".into());
        }
        if !p.is_empty() {
            bail!("invalid FoMoVLA config:\n  {}", p.join("\n  "));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_unknown_key_is_named_at_once() {
        let mut v: serde_json::Value = serde_json::from_str(include_str!("../presets/demo.json")).unwrap();
        v["vision"]["detph"] = 2.into();
        v["action_model"]["dit"]["num_layer"] = 4.into();
        v["extra"] = true.into();
        let err = FomoVlaConfig::from_json(&v.to_string()).unwrap_err().to_string();
        for k in ["vision.detph", "action_model.dit.num_layer", "extra"] {
            assert!(err.contains(k), "{err}");
        }
        assert!(FomoVlaConfig::from_json(include_str!("../presets/demo.json")).is_ok());
    }

    #[test]
    fn inconsistent_dimensions_are_listed_together() {
        let mut v: serde_json::Value = serde_json::from_str(include_str!("../presets/demo.json")).unwrap();
        v["text"]["mrope_section"] = serde_json::json!([8, 4, 2]);
        v["action_model"]["dit"]["cross_attention_dim"] = 64.into();
        let err = FomoVlaConfig::from_json(&v.to_string()).unwrap_err().to_string();
        assert!(err.contains("mrope_section") && err.contains("cross_attention_dim 64"), "{err}");
    }
}
