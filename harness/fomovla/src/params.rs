//! Parameter counts per module from a config alone (no weights): how `policy info` checks a
//! checkpoint's size and how a paper-size config is counted without allocating it. A unit test
//! holds these formulas to the counts of the real modules built in a VarStore.

use std::collections::BTreeMap;

use super::config::{ActionHeadConfig, FomoVlaConfig, TextConfig, VisionConfig};

fn linear(i: usize, o: usize, bias: bool) -> u64 {
    (i * o + if bias { o } else { 0 }) as u64
}

pub fn vision(c: &VisionConfig) -> u64 {
    let d = c.hidden_size;
    let m2 = c.spatial_merge_size * c.spatial_merge_size;
    let patch = linear(c.in_channels * c.temporal_patch_size * c.patch_size * c.patch_size, d, true);
    let pos = (c.num_position_embeddings * d) as u64;
    let block = 4 * d as u64
        + linear(d, 3 * d, true)
        + linear(d, d, true)
        + linear(d, c.intermediate_size, true)
        + linear(c.intermediate_size, d, true);
    let fcs = linear(d * m2, d * m2, true) + linear(d * m2, c.out_hidden_size, true);
    let merger = 2 * d as u64 + fcs;
    let deepstack = (2 * d * m2) as u64 + fcs;
    patch + pos + c.depth as u64 * block + merger + c.deepstack_visual_indexes.len() as u64 * deepstack
}

/// The decoder, embeddings included; the LM head separately (it is never run).
pub fn text(c: &TextConfig) -> (u64, u64) {
    let (h, hd) = (c.hidden_size, c.head_dim);
    let attn = linear(h, c.num_attention_heads * hd, false)
        + 2 * linear(h, c.num_key_value_heads * hd, false)
        + linear(c.num_attention_heads * hd, h, false)
        + 2 * hd as u64;
    let mlp = 3 * linear(h, c.intermediate_size, false);
    let layer = attn + mlp + 2 * h as u64;
    let embed = (c.vocab_size * h) as u64;
    let lm_head = if c.tie_word_embeddings { 0 } else { embed };
    (embed + c.num_hidden_layers as u64 * layer + h as u64, lm_head)
}

pub fn action_head(c: &ActionHeadConfig) -> u64 {
    let d = c.dit.inner_dim();
    let temb = linear(256, d, true) + linear(d, d, true);
    let block = |ctx: usize| {
        linear(d, 2 * d, true)
            + linear(d, d, true)
            + 2 * linear(ctx, d, true)
            + linear(d, d, true)
            + linear(d, 4 * d, true)
            + linear(4 * d, d, true)
    };
    let blocks: u64 = (0..c.dit.num_layers)
        .map(|i| block(if c.dit.interleave_self_attention && i % 2 == 1 { d } else { c.dit.cross_attention_dim }))
        .sum();
    let dit = temb + blocks + linear(d, 2 * d, true) + linear(d, c.dit.output_dim, true);
    let encoder = linear(c.action_dim, d, true) + linear(2 * d, d, true) + linear(d, d, true);
    let decoder = linear(c.hidden_size, c.hidden_size, true) + linear(c.hidden_size, c.action_dim, true);
    let state = c.state_dim.map_or(0, |s| linear(s, c.hidden_size, true) + linear(c.hidden_size, d, true));
    let tokens = (c.num_target_vision_tokens * d) as u64 + if c.add_pos_embed { (c.max_seq_len * d) as u64 } else { 0 };
    dit + encoder + decoder + state + tokens
}

/// The optional visualization heads a `heads` section describes (heads.rs), per head.
pub fn heads(c: &FomoVlaConfig, tokens_per_sample: usize) -> Vec<(&'static str, u64)> {
    let Some(h) = &c.heads else { return Vec::new() };
    let (d, hid, t) = (c.text.hidden_size, h.hidden_size, h.track_horizon);
    let mlp = |out: usize| 2 * d as u64 + linear(d, hid, true) + linear(hid, out, true);
    let mut out = vec![("6 optional head: track_projector", mlp(2 * t)), ("6 optional head: visibility_head", mlp(t))];
    if c.layout.num_foresight_tokens > 0 {
        let decoder = (tokens_per_sample * d) as u64 + 4 * d as u64 + linear(d, 3 * d, true) + linear(d, d, true) + mlp(d);
        out.push(("6 optional head: foresight_decoder", decoder));
    }
    out
}

/// The module a checkpoint tensor belongs to, as `by_module` and `policy info` name it.
pub fn module_of(name: &str) -> String {
    use super::model::{ACTION_MODEL, FORESIGHT, VLM_PREFIX};
    if let Some(h) = super::weights::optional_head(name) {
        return format!("6 optional head: {h}");
    }
    let key = if name.starts_with(&format!("{VLM_PREFIX}.visual")) {
        "1 vision tower"
    } else if name.starts_with(&format!("{VLM_PREFIX}.language_model")) {
        "2 language model"
    } else if name.starts_with(FORESIGHT) {
        "3 foresight tokens"
    } else if name.starts_with(ACTION_MODEL) {
        "4 action model"
    } else if name.ends_with("lm_head.weight") {
        "5 lm_head (not run)"
    } else {
        "7 other"
    };
    key.to_string()
}

/// Module -> parameters, in the order `policy info` prints them (the optional heads as well when
/// the config describes them).
pub fn by_module(c: &FomoVlaConfig) -> BTreeMap<&'static str, u64> {
    let (lm, lm_head) = text(&c.text);
    let tokens = super::processor::ImageProcessor::new(&c.vision, &c.processor).tokens_per_image().unwrap_or(0) * c.cameras.len();
    let mut m = BTreeMap::from([
        ("1 vision tower", vision(&c.vision)),
        ("2 language model", lm),
        ("3 foresight tokens", (c.layout.num_foresight_tokens * c.text.hidden_size) as u64),
        ("4 action model", action_head(&c.action_model)),
        ("5 lm_head (not run)", lm_head),
    ]);
    m.extend(heads(c, tokens));
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(name: &str) -> FomoVlaConfig {
        use crate::demo::{DEMO_CONFIG, PAPER_CONFIG};
        let text = if name == "demo" { DEMO_CONFIG } else { PAPER_CONFIG };
        FomoVlaConfig::from_json(text).unwrap()
    }

    /// The formulas agree with the modules themselves, module by module.
    #[test]
    fn counts_match_the_built_modules() {
        let c = config("demo");
        let prompt = crate::demo::demo_prompt(&c).unwrap();
        let stats = crate::demo::demo_statistics(&c);
        let model = crate::model::FomoVla::build(c.clone(), prompt, &stats, tch::Device::Cpu, &crate::heads::RUNNABLE).unwrap();
        let mut built: BTreeMap<String, u64> = BTreeMap::new();
        for (name, t) in model.vs.variables() {
            *built.entry(module_of(&name)).or_default() += t.numel() as u64;
        }
        let mut want: BTreeMap<String, u64> = by_module(&c).into_iter().map(|(k, v)| (k.to_string(), v)).collect();
        want.remove("5 lm_head (not run)");
        assert_eq!(built, want);
    }

    /// The paper's deploy size: VLM 4437.8 M + action model 161.5 M = 4599.3 M (vanilla).
    #[test]
    fn paper_config_has_the_papers_size() {
        let m = by_module(&config("paper"));
        let vlm = m["1 vision tower"] + m["2 language model"];
        assert_eq!((vlm as f64 / 1e5).round() / 10.0, 4437.8);
        assert_eq!((m["4 action model"] as f64 / 1e5).round() / 10.0, 161.5);
        assert_eq!(((vlm + m["4 action model"]) as f64 / 1e5).round() / 10.0, 4599.3);
    }
}
