//! `fomo-eval policy info DIR`: what a checkpoint is, read from its config and the safetensors
//! headers alone (nothing is loaded): dimensions, layout, parameters per module against what the
//! config implies, dtypes and which optional training-only heads it carries.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};

use super::config::FomoVlaConfig;
use super::params::{self, module_of};
use super::processor::ImageProcessor;
use super::weights::Checkpoint;

/// An enum as its config spelling.
fn spelled<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v).map(|j| j.to_string().trim_matches('"').to_string()).unwrap_or_default()
}

fn millions(n: u64) -> String {
    format!("{:>10.3} M", n as f64 / 1e6)
}

/// What the checkpoint says it was trained on (`training_data`, `training_scenes`): what
/// `--zero-shot` and the training-scene deviation of `run` read.
pub fn describe_training(c: &FomoVlaConfig) -> String {
    let data = match c.training_data.as_slice() {
        [] => "none recorded".to_string(),
        [one] => one.clone(),
        [first, ..] => format!("{} files ({first}, ...)", c.training_data.len()),
    };
    let mut scenes: BTreeMap<String, usize> = BTreeMap::new();
    for s in &c.training_scenes {
        let how = match (s.scenes, s.seed) {
            (fomo_core::outputs::Scenes::Drawn, Some(seed)) => format!("drawn scenes (seed {seed})"),
            (fomo_core::outputs::Scenes::Drawn, None) => "drawn scenes".to_string(),
            (fomo_core::outputs::Scenes::Official, _) => "official init states".to_string(),
        };
        *scenes.entry(format!("{} {how}", s.suite)).or_default() += 1;
    }
    let scenes: Vec<String> = scenes.into_iter().map(|(what, tasks)| format!("{tasks} tasks of {what}")).collect();
    format!("training data: {data}{}", if scenes.is_empty() { String::new() } else { format!("; {}", scenes.join(", ")) })
}

pub fn describe_config(c: &FomoVlaConfig) -> Result<String> {
    let (v, t, a) = (&c.vision, &c.text, &c.action_model);
    let [h, w] = c.processor.input_size;
    let proc = ImageProcessor::new(v, &c.processor);
    let (th, tw) = proc.target_size(h as usize, w as usize)?;
    let order: Vec<String> = c.layout.order.iter().map(spelled).collect();
    let norm: Vec<String> = c.actions.normalization.iter().map(spelled).collect();
    Ok(format!(
        "architecture: {}   format: {}\n\
         layout: {} | foresight tokens K={} | attention {}\n\
         cameras: {} | input {h}x{w} -> processor {th}x{tw} ({} tokens per image)\n\
         vision: {} blocks, width {}, {} heads, patch {}, merge {}x{}, DeepStack taps after blocks {:?}\n\
         language model: {} layers, width {}, {} q / {} kv heads of {}, MLP {}, M-RoPE sections {:?}, theta {}\n\
         action model: DiT {} blocks x {} ({} heads), {} cross-attending to width {}, chunk {}x{}, {} Euler steps\n\
         actions: statistics {:?}, normalization [{}], gripper dim {} -> {}",
        spelled(&c.architecture),
        c.format,
        order.join(" -> "),
        c.layout.num_foresight_tokens,
        spelled(&c.layout.attention),
        c.cameras.join(", "),
        proc.tokens_per_image()?,
        v.depth,
        v.hidden_size,
        v.num_heads,
        v.patch_size,
        v.spatial_merge_size,
        v.spatial_merge_size,
        v.deepstack_visual_indexes,
        t.num_hidden_layers,
        t.hidden_size,
        t.num_attention_heads,
        t.num_key_value_heads,
        t.head_dim,
        t.intermediate_size,
        t.mrope_section,
        t.rope_theta,
        a.dit.num_layers,
        a.dit.inner_dim(),
        a.dit.num_attention_heads,
        if a.dit.interleave_self_attention { "even blocks" } else { "all blocks" },
        a.dit.cross_attention_dim,
        a.action_horizon,
        a.action_dim,
        a.num_inference_timesteps,
        c.actions.dataset,
        norm.join(", "),
        c.actions.gripper_index.map_or("none".into(), |g| g.to_string()),
        spelled(&c.actions.gripper),
    ))
}

fn print_counts(expected: &BTreeMap<&'static str, u64>, found: Option<&BTreeMap<String, u64>>) {
    println!("\nparameters{}:", if found.is_some() { " (checkpoint headers | expected from config.json)" } else { " (from the config)" });
    let mut keys: Vec<String> = expected.keys().map(|k| k.to_string()).collect();
    if let Some(f) = found {
        keys.extend(f.keys().cloned());
    }
    keys.sort();
    keys.dedup();
    for k in &keys {
        let want = expected.get(k.as_str()).copied();
        let label = &k[2..];
        match found {
            Some(f) => {
                let got = f.get(k).copied().unwrap_or(0);
                let mark = match want {
                    Some(w) if w == got => "",
                    Some(_) => "   <- differs",
                    None => "",
                };
                println!("  {label:<34} {} | {}{mark}", millions(got), want.map_or("         -".into(), millions));
            }
            None => println!("  {label:<34} {}", millions(want.unwrap_or(0))),
        }
    }
    // Deployed: what the action path runs (no LM head, no optional visualization heads).
    let run: u64 = expected.iter().filter(|(k, _)| !k.starts_with('5') && !k.starts_with('6')).map(|(_, v)| v).sum();
    let foresight = expected.get("3 foresight tokens").copied().unwrap_or(0);
    println!(
        "  {:<34} {}   (vanilla layout without foresight: {})",
        "deployed (run at inference)",
        millions(run),
        millions(run - foresight)
    );
}

pub fn run(dir: Option<&Path>, config_file: Option<&Path>) -> Result<()> {
    let (config_path, dir) = match (dir, config_file) {
        (_, Some(f)) => (f.to_path_buf(), None),
        (Some(d), None) => (d.join("config.json"), Some(d)),
        (None, None) => anyhow::bail!("give a checkpoint DIR or --config FILE"),
    };
    let text = std::fs::read_to_string(&config_path).with_context(|| format!("cannot read {}", config_path.display()))?;
    let config = FomoVlaConfig::from_json(&text).with_context(|| format!("{}", config_path.display()))?;
    if let Some(d) = dir {
        println!("checkpoint: {}", d.display());
    }
    println!("{}", describe_config(&config)?);
    println!("{}", describe_training(&config));
    let expected = params::by_module(&config);
    match dir {
        None => print_counts(&expected, None),
        Some(d) => {
            let ckpt = Checkpoint::open_dir(d)?;
            let mut found: BTreeMap<String, u64> = BTreeMap::new();
            let mut dtypes: BTreeMap<String, usize> = BTreeMap::new();
            for (name, t) in &ckpt.tensors {
                if name.ends_with(".pos_embed.pe") {
                    continue; // a recomputed buffer, not a parameter
                }
                *found.entry(module_of(name)).or_default() += t.shape.iter().product::<i64>() as u64;
                *dtypes.entry(format!("{:?}", t.dtype)).or_default() += 1;
            }
            print_counts(&expected, Some(&found));
            let heads: Vec<&str> = found.keys().filter_map(|k| k.strip_prefix("6 optional head: ")).collect();
            println!("\ntensor dtypes: {dtypes:?}");
            let shown: Vec<String> = heads
                .iter()
                .map(|h| {
                    let why = if !super::heads::RUNNABLE.contains(h) {
                        "training only, never run"
                    } else if config.heads.is_none() {
                        "not run: config.json has no heads section"
                    } else {
                        "drawn in recordings"
                    };
                    format!("{h} ({why})")
                })
                .collect();
            println!("optional training-only heads: {}", if shown.is_empty() { "none".to_string() } else { shown.join(", ") });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use fomo_core::outputs::Scenes;
    use fomo_core::policy_spec::TrainingScenes;

    #[test]
    fn training_is_described_from_the_config() {
        let mut c = FomoVlaConfig::from_json(include_str!("../presets/demo.json")).unwrap();
        assert_eq!(describe_training(&c), "training data: none recorded");
        c.training_data = vec!["libero_object/a_demo".into(), "libero_object/b_demo".into()];
        let scenes = |task: &str, scenes, seed| TrainingScenes {
            suite: "libero_object".into(),
            task_name: task.into(),
            scenes,
            seed,
            trials: vec![0, 1],
        };
        c.training_scenes = vec![scenes("a", Scenes::Drawn, Some(1000)), scenes("b", Scenes::Drawn, Some(1000))];
        assert_eq!(
            describe_training(&c),
            "training data: 2 files (libero_object/a_demo, ...); 2 tasks of libero_object drawn scenes (seed 1000)"
        );
        c.training_scenes.push(scenes("c", Scenes::Official, None));
        assert!(describe_training(&c).ends_with(", 1 tasks of libero_object official init states"), "{}", describe_training(&c));
    }
}
