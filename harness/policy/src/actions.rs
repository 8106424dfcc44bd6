//! From a model's normalized actions to the environment's: StarVLA's un-normalization with
//! `dataset_statistics.json` and the gripper sign conventions. Shared by the StarVLA server client
//! and the native FoMoVLA policy so both hand the env exactly the same numbers.

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::ActionChunk;

/// How one action dimension was normalized in training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormMode {
    /// [min, max] mapped to [-1, 1].
    MinMax,
    /// [q01, q99] mapped to [-1, 1].
    Q99,
    /// (x - mean) / std.
    MeanStd,
    /// Not normalized (LIBERO's gripper).
    None,
}

impl std::str::FromStr for NormMode {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        serde_json::from_value(serde_json::Value::String(s.into()))
            .map_err(|_| anyhow!("unknown normalization {s:?} (min_max, q99, mean_std, none)"))
    }
}

/// The gripper convention a model predicts in; the env wants -1 = open, +1 = close.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gripper {
    /// Already the env's convention (-1 open, +1 close).
    AsIs,
    /// Open in [0, 1] (1 = open): env = 1 - 2 * (v > 0.5).
    Open01ToEnv,
    /// Close in [0, 1] (1 = close): env = 2 * (v > 0.5) - 1.
    Close01ToEnv,
    /// vla-eval's LIBERO rule (`benchmarks/libero/benchmark.py::step`): env = -1 if v < 0 else +1.
    SignToEnv,
    /// A close-negative gripper under the same rule, flipped first: env = -1 if v > 0 else +1.
    NegatedSignToEnv,
    /// Open in [0, 1] (1 = open), as GR00T's LIBERO env wrapper converts it: env = -sign(2v - 1),
    /// so exactly 0.5 gives -0.0 (no command) where `open01_to_env` would close.
    Open01SignToEnv,
}

impl Gripper {
    pub fn to_env(self, v: f64) -> f64 {
        match self {
            Gripper::AsIs => v,
            Gripper::Open01ToEnv => 1.0 - 2.0 * f64::from(u8::from(v > 0.5)),
            Gripper::Close01ToEnv => 2.0 * f64::from(u8::from(v > 0.5)) - 1.0,
            Gripper::SignToEnv => {
                if v < 0.0 {
                    -1.0
                } else {
                    1.0
                }
            }
            Gripper::NegatedSignToEnv => {
                if v > 0.0 {
                    -1.0
                } else {
                    1.0
                }
            }
            // numpy's sign keeps a zero as it is (2 * 0.5 - 1 = +0.0), then the flip makes it -0.0.
            Gripper::Open01SignToEnv => {
                let s = 2.0 * v - 1.0;
                -(if s > 0.0 {
                    1.0
                } else if s < 0.0 {
                    -1.0
                } else {
                    s
                })
            }
        }
    }
}

/// One dataset's action statistics (`{tag: {action: {min, max, q01, q99, mean, std, mask}}}`).
#[derive(Debug, Clone, PartialEq)]
pub struct ActionStats {
    pub dataset: String,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub q01: Vec<f64>,
    pub q99: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Dimensions StarVLA un-normalizes (others pass through).
    pub mask: Vec<bool>,
}

impl ActionStats {
    /// Reads `dataset` from a StarVLA `dataset_statistics.json`; with no name, the file must hold one dataset.
    pub fn load(path: &Path, dataset: Option<&str>) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let all: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
        let obj = all.as_object().ok_or_else(|| anyhow!("{} is not a JSON object", path.display()))?;
        let names = || obj.keys().cloned().collect::<Vec<_>>().join(", ");
        let key = match dataset.filter(|d| !d.is_empty()) {
            Some(d) => d.to_string(),
            None if obj.len() == 1 => obj.keys().next().unwrap().clone(),
            None => bail!("{} holds several datasets ({}); name one", path.display(), names()),
        };
        let entry = obj.get(&key).ok_or_else(|| anyhow!("{} has no dataset {key:?} (it has: {})", path.display(), names()))?;
        let stats = entry
            .get("abs")
            .and_then(|a| a.get("action"))
            .or_else(|| entry.get("action"))
            .ok_or_else(|| anyhow!("{key}: no action statistics"))?;
        let vec = |k: &str| -> Result<Vec<f64>> {
            match stats.get(k) {
                None => Ok(Vec::new()),
                Some(v) => v
                    .as_array()
                    .ok_or_else(|| anyhow!("{key}.{k} is not a list"))?
                    .iter()
                    .map(|x| x.as_f64().ok_or_else(|| anyhow!("{key}.{k} holds a non-number")))
                    .collect(),
            }
        };
        let (min, max, q01, q99, mean, std) = (vec("min")?, vec("max")?, vec("q01")?, vec("q99")?, vec("mean")?, vec("std")?);
        let dim = [&min, &max, &q01, &q99, &mean, &std].iter().map(|v| v.len()).max().unwrap_or(0);
        let mask = match stats.get("mask").and_then(|m| m.as_array()) {
            Some(m) => m.iter().map(|b| b.as_bool().unwrap_or(true)).collect(),
            None => vec![true; dim],
        };
        Ok(ActionStats { dataset: key, min, max, q01, q99, mean, std, mask })
    }

    fn field(&self, name: &str, v: &[f64], d: usize) -> Result<f64> {
        v.get(d).copied().ok_or_else(|| anyhow!("{}: statistics lack {name}[{d}]", self.dataset))
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Rule {
    Range { low: f64, high: f64 },
    Affine { mean: f64, std: f64 },
    Identity,
}

/// StarVLA's un-normalization: clip to [-1, 1], binarize the gripper dimension at 0.5, then map
/// each dimension back with its own rule.
#[derive(Debug, Clone, PartialEq)]
pub struct Unnormalizer {
    rules: Vec<Rule>,
    binarize: Option<usize>,
}

impl Unnormalizer {
    /// One mode per dimension (the FoMoVLA checkpoint config names them).
    pub fn per_dimension(stats: &ActionStats, modes: &[NormMode], binarize: Option<usize>) -> Result<Self> {
        let rules = modes
            .iter()
            .enumerate()
            .map(|(d, m)| {
                Ok(match m {
                    NormMode::MinMax => Rule::Range { low: stats.field("min", &stats.min, d)?, high: stats.field("max", &stats.max, d)? },
                    NormMode::Q99 => Rule::Range { low: stats.field("q01", &stats.q01, d)?, high: stats.field("q99", &stats.q99, d)? },
                    NormMode::MeanStd => {
                        Rule::Affine { mean: stats.field("mean", &stats.mean, d)?, std: stats.field("std", &stats.std, d)? }
                    }
                    NormMode::None => Rule::Identity,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Unnormalizer { rules, binarize })
    }

    /// StarVLA's client (`BaseModelClient.unnormalize_actions`): one mode for the dimensions the
    /// statistics' mask selects, the last dimension binarized.
    pub fn starvla(stats: &ActionStats, mode: NormMode) -> Result<Self> {
        let modes: Vec<NormMode> = stats.mask.iter().map(|&m| if m { mode } else { NormMode::None }).collect();
        Self::per_dimension(stats, &modes, modes.len().checked_sub(1))
    }

    pub fn apply(&self, chunk: ActionChunk) -> Result<ActionChunk> {
        chunk
            .into_iter()
            .map(|a| {
                if a.len() != self.rules.len() {
                    bail!("{}-d action, the statistics have {} dimensions", a.len(), self.rules.len());
                }
                Ok(a.iter()
                    .zip(&self.rules)
                    .enumerate()
                    .map(|(d, (&v, rule))| {
                        let mut n = v.clamp(-1.0, 1.0);
                        if Some(d) == self.binarize {
                            n = if n < 0.5 { 0.0 } else { 1.0 };
                        }
                        match *rule {
                            Rule::Range { low, high } => 0.5 * (n + 1.0) * (high - low) + low,
                            Rule::Affine { mean, std } => n * std + mean,
                            Rule::Identity => n,
                        }
                    })
                    .collect())
            })
            .collect()
    }
}

/// Converts dimension `index` of every action to the env's gripper convention.
pub fn gripper_to_env(chunk: &mut ActionChunk, index: usize, gripper: Gripper) {
    for a in chunk {
        if let Some(g) = a.get_mut(index) {
            *g = gripper.to_env(*g);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats() -> ActionStats {
        ActionStats {
            dataset: "t".into(),
            min: vec![-1.0, 0.0, 0.0],
            max: vec![1.0, 2.0, 1.0],
            q01: vec![-0.5, 0.5, 0.0],
            q99: vec![0.5, 1.5, 1.0],
            mean: vec![0.0, 1.0, 0.0],
            std: vec![2.0, 0.5, 1.0],
            mask: vec![true, true, false],
        }
    }

    #[test]
    fn unnormalize_like_starvla() {
        let u = Unnormalizer::starvla(&stats(), NormMode::MinMax).unwrap();
        let out = u.apply(vec![vec![0.5, -1.5, 0.7]]).unwrap();
        assert_eq!(out, vec![vec![0.5, 0.0, 1.0]]);
    }

    #[test]
    fn per_dimension_modes() {
        let u = Unnormalizer::per_dimension(&stats(), &[NormMode::Q99, NormMode::MeanStd, NormMode::None], None).unwrap();
        let out = u.apply(vec![vec![1.0, 0.5, 0.25]]).unwrap();
        assert_eq!(out, vec![vec![0.5, 1.25, 0.25]]);
        assert!(u.apply(vec![vec![0.0]]).is_err());
    }

    #[test]
    fn gripper_conventions() {
        assert_eq!(Gripper::Open01ToEnv.to_env(1.0), -1.0);
        assert_eq!(Gripper::Open01ToEnv.to_env(0.0), 1.0);
        assert_eq!(Gripper::Close01ToEnv.to_env(1.0), 1.0);
        assert_eq!(Gripper::AsIs.to_env(0.3), 0.3);
        let sign = |v: f64| Gripper::Open01SignToEnv.to_env(v);
        assert_eq!((sign(1.0), sign(0.0), sign(1.2), sign(-0.1)), (-1.0, 1.0, -1.0, 1.0));
        assert!(sign(0.5) == 0.0 && sign(0.5).is_sign_negative(), "0.5 is no command, as numpy's sign gives");
        assert!(sign(f64::NAN).is_nan());
    }
}
