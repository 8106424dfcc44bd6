//! `fomo-eval policy init-demo DIR`: a tiny FoMoVLA checkpoint with deterministic random weights
//! and a tiny tokenizer, in the real checkpoint format. It exercises the whole inference path in
//! real time on a CPU; its actions are meaningless (the weights are random, not trained).

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use tch::{Kind, Tensor};

use super::config::FomoVlaConfig;
use super::model::FomoVla;
use super::prompt::PromptBuilder;
use fomo_policy::actions::ActionStats;
use fomo_policy::builtin::{fnv1a, SplitMix64};

pub const DEMO_CONFIG: &str = include_str!("../presets/demo.json");
#[cfg(test)]
pub const PAPER_CONFIG: &str = include_str!("../presets/paper.json");
/// Byte-level BPE with Qwen2's pre-tokenizer and Qwen-VL's special tokens plus `<Foresight>`,
/// trained on LIBERO-like instructions by tests/support/make_fomovla_fixture.py.
pub const DEMO_TOKENIZER: &str = include_str!("../assets/demo-tokenizer.json");

const README: &str = "This is a fomo-eval DEMO checkpoint: a tiny FoMoVLA (Qwen3-VL-shaped VLM + \
foresight tokens + flow-matching DiT head) with deterministic RANDOM weights and a tiny tokenizer.\n\
It runs the real inference path in real time on a CPU. Its actions are meaningless: expect 0% success.\n\
It also carries FoMoVLA's optional heads (random too), so `--record` shows predicted tracks and a change heatmap; they mean nothing either.\n\
Made by `fomo-eval policy init-demo`; see docs/fomovla.md for the format.\n";

/// Whether `dir` is a demo checkpoint (`policy init-demo`: random weights), by the README it
/// writes beside the weights. A model trained from one (`policy train --init`) is written to a
/// new directory without it.
pub fn has_random_weights(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("README.txt")).is_ok_and(|t| t.starts_with(&README[..README.find(':').unwrap_or(0)]))
}

pub fn demo_prompt(c: &FomoVlaConfig) -> Result<PromptBuilder> {
    let tok: tokenizers::Tokenizer = DEMO_TOKENIZER.parse().map_err(|e| anyhow!("demo tokenizer: {e}"))?;
    PromptBuilder::new(tok, &c.prompt, &c.layout)
}

/// Placeholder statistics in LIBERO's action ranges (not measured on any dataset).
pub fn demo_statistics(c: &FomoVlaConfig) -> ActionStats {
    let d = c.action_model.action_dim;
    let bound = |i: usize| if i < 3 { 0.9375 } else { 0.375 };
    let (mut lo, mut hi): (Vec<f64>, Vec<f64>) = (0..d).map(|i| (-bound(i), bound(i))).unzip();
    if let Some(g) = c.actions.gripper_index {
        lo[g] = 0.0;
        hi[g] = 1.0;
    }
    ActionStats {
        dataset: c.actions.dataset.clone(),
        min: lo.clone(),
        max: hi.clone(),
        q01: lo,
        q99: hi,
        mean: vec![0.0; d],
        std: vec![1.0; d],
        mask: (0..d).map(|i| Some(i) != c.actions.gripper_index).collect(),
    }
}

/// One variable's deterministic random value: it depends only on the seed and the variable's name.
fn init_value(name: &str, shape: &[i64], seed: u64) -> Tensor {
    let n: i64 = shape.iter().product();
    let leaf = name.rsplit('.').nth(1).unwrap_or("");
    let head = super::weights::optional_head(name).is_some();
    // In the heads' nn.Sequential(LayerNorm, Linear, GELU, Linear), index 0 is the LayerNorm.
    let is_norm = (leaf.contains("norm") || (head && leaf == "0")) && name.ends_with(".weight");
    if shape.len() == 1 && is_norm {
        return Tensor::ones(shape, (Kind::Float, tch::Device::Cpu));
    }
    let table = ["embed_tokens", "pos_embed", "future_tokens", "position_embedding", "foresight_tokens", "query_embed"]
        .iter()
        .any(|t| name.contains(t));
    let std = if name.starts_with("track_projector.3.") {
        // Random displacements of a few percent of the image keep the demo's tracks in the picture.
        0.05 / (shape.last().copied().unwrap_or(1) as f64).sqrt()
    } else if shape.len() == 1 {
        0.02
    } else if table {
        0.5
    } else {
        1.0 / (shape[1..].iter().product::<i64>() as f64).sqrt()
    };
    let mut rng = SplitMix64::new(seed ^ fnv1a(name.as_bytes()));
    let values: Vec<f32> = (0..n).map(|_| (rng.next_normal() * std) as f32).collect();
    Tensor::from_slice(&values).view(shape)
}

/// A model of `config` with deterministic random weights (on `device`), the demo tokenizer and
/// placeholder statistics: for the demo checkpoint and for timing paper-size configs without weights.
pub fn random_model(config: FomoVlaConfig, device: tch::Device, seed: u64) -> Result<FomoVla> {
    let stats = demo_statistics(&config);
    let prompt = demo_prompt(&config)?;
    let heads: &[&str] = if config.heads.is_some() { &super::heads::RUNNABLE } else { &[] };
    random_model_with(config, prompt, &stats, device, seed, heads)
}

/// [`random_model`] with a given tokenizer, statistics and optional heads (`policy train`
/// starts from it).
pub fn random_model_with(
    config: FomoVlaConfig,
    prompt: PromptBuilder,
    stats: &ActionStats,
    device: tch::Device,
    seed: u64,
    heads: &[&str],
) -> Result<FomoVla> {
    let model = FomoVla::build(config, prompt, stats, device, heads)?;
    tch::no_grad(|| {
        for (name, mut var) in model.vs.variables() {
            var.copy_(&init_value(&name, &var.size(), seed).to_device(device));
        }
    });
    Ok(model)
}

pub fn init_demo(dir: &Path, seed: u64) -> Result<()> {
    if dir.exists() && std::fs::read_dir(dir)?.next().is_some() {
        bail!("{} exists and is not empty; choose a new directory", dir.display());
    }
    let config = FomoVlaConfig::from_json(DEMO_CONFIG)?;
    let stats = demo_statistics(&config);
    let model = random_model(config, tch::Device::Cpu, seed)?;
    let mut weights: Vec<(String, Tensor)> = model.vs.variables().into_iter().collect();
    weights.sort_by(|a, b| a.0.cmp(&b.0));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let tmp = dir.join("model.safetensors.partial");
    Tensor::write_safetensors(&weights, &tmp)?;
    std::fs::rename(&tmp, dir.join("model.safetensors"))?;
    std::fs::write(dir.join("config.json"), DEMO_CONFIG)?;
    std::fs::write(dir.join("tokenizer.json"), DEMO_TOKENIZER)?;
    std::fs::write(dir.join("dataset_statistics.json"), serde_json::to_string_pretty(&stats.to_json())?)?;
    std::fs::write(dir.join("README.txt"), README)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    /// The same seed writes the same bytes; the checkpoint loads strictly and acts.
    #[test]
    fn demo_checkpoint_is_deterministic_and_loads() {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        super::init_demo(&a, 3).unwrap();
        super::init_demo(&b, 3).unwrap();
        assert!(super::has_random_weights(&a) && !super::has_random_weights(tmp.path()));
        assert_eq!(std::fs::read(a.join("model.safetensors")).unwrap(), std::fs::read(b.join("model.safetensors")).unwrap());
        assert!(super::init_demo(&a, 3).unwrap_err().to_string().contains("not empty"));
        let model = super::FomoVla::load(&a, tch::Device::Cpu, tch::Kind::Float).unwrap();
        let img = crate::image::Image::from_bytes(224, 224, vec![128; 224 * 224 * 3]);
        let noise = tch::Tensor::zeros([1, 8, 7], (tch::Kind::Float, tch::Device::Cpu));
        let out = model.act(&[vec![&img]], &["put the bowl on the plate"], &noise).unwrap();
        let chunk = out[0].as_ref().unwrap();
        assert_eq!((chunk.len(), chunk[0].len()), (8, 7));
        assert!(chunk.iter().all(|a| a[6] == -1.0 || a[6] == 1.0), "gripper in the env's convention: {chunk:?}");
    }
}
