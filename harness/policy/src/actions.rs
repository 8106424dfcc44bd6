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
    /// The model-side value that `to_env` maps to the env's `env` (-1 open, +1 close): what a
    /// policy trained in this convention is taught to predict. `None` for the sign rules, whose
    /// model side is not a fixed pair of values.
    pub fn from_env(self, env: f64) -> Option<f64> {
        let open = env < 0.0;
        match self {
            Gripper::AsIs => Some(env),
            Gripper::Open01ToEnv | Gripper::Open01SignToEnv => Some(if open { 1.0 } else { 0.0 }),
            Gripper::Close01ToEnv => Some(if open { 0.0 } else { 1.0 }),
            Gripper::SignToEnv | Gripper::NegatedSignToEnv => None,
        }
    }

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

    /// Statistics of a dataset's actions (each row one action), computed as StarVLA's data
    /// pipeline writes them: per dimension min, max, mean, population std, and the 1st and 99th
    /// percentiles with numpy's default (linear) interpolation. `normalized`: the dimensions that
    /// are normalized (`mask`).
    pub fn from_actions(dataset: &str, rows: &[Vec<f64>], normalized: &[bool]) -> Result<Self> {
        let dim = normalized.len();
        if rows.is_empty() {
            bail!("{dataset}: no actions to compute statistics from");
        }
        if let Some(r) = rows.iter().find(|r| r.len() != dim) {
            bail!("{dataset}: a {}-d action among {dim}-d ones", r.len());
        }
        let n = rows.len() as f64;
        let mut s = ActionStats {
            dataset: dataset.into(),
            min: vec![],
            max: vec![],
            q01: vec![],
            q99: vec![],
            mean: vec![],
            std: vec![],
            mask: normalized.to_vec(),
        };
        for d in 0..dim {
            let mut v: Vec<f64> = rows.iter().map(|r| r[d]).collect();
            if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
                bail!("{dataset}: a non-finite action value {bad} in dimension {d}");
            }
            v.sort_by(f64::total_cmp);
            let mean = v.iter().sum::<f64>() / n;
            s.min.push(v[0]);
            s.max.push(v[v.len() - 1]);
            s.q01.push(quantile(&v, 0.01));
            s.q99.push(quantile(&v, 0.99));
            s.mean.push(mean);
            s.std.push((v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt());
        }
        Ok(s)
    }

    /// StarVLA's `dataset_statistics.json` holding this one dataset.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({ self.dataset.clone(): { "action": {
            "min": self.min, "max": self.max, "q01": self.q01, "q99": self.q99, "mean": self.mean, "std": self.std, "mask": self.mask,
        }}})
    }

    fn field(&self, name: &str, v: &[f64], d: usize) -> Result<f64> {
        v.get(d).copied().ok_or_else(|| anyhow!("{}: statistics lack {name}[{d}]", self.dataset))
    }
}

/// numpy's `quantile(v, q)` (linear interpolation) of sorted, non-empty `v`.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, frac) = (pos.floor() as usize, pos - pos.floor());
    match sorted.get(lo + 1) {
        Some(hi) => sorted[lo] + (hi - sorted[lo]) * frac,
        None => sorted[lo],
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

impl Unnormalizer {
    /// The training direction: an env action (the gripper at -1 open / +1 close) to what the
    /// model is taught to predict, so that [`Unnormalizer::apply`] and [`gripper_to_env`] give it
    /// back. StarVLA's rule for a range: `2·(x - low)/(high - low + 1e-8) - 1`, clipped to [-1, 1].
    pub fn normalize(&self, env: &[f64], gripper: Option<(usize, Gripper)>) -> Result<Vec<f64>> {
        if env.len() != self.rules.len() {
            bail!("{}-d action, the statistics have {} dimensions", env.len(), self.rules.len());
        }
        env.iter()
            .zip(&self.rules)
            .enumerate()
            .map(|(d, (&x, rule))| {
                let x = match gripper {
                    Some((g, conv)) if g == d => conv
                        .from_env(x)
                        .ok_or_else(|| anyhow!("the gripper convention {conv:?} cannot be trained (its model side is not two values)"))?,
                    _ => x,
                };
                Ok(match *rule {
                    Rule::Range { low, high } => (2.0 * (x - low) / (high - low + 1e-8) - 1.0).clamp(-1.0, 1.0),
                    Rule::Affine { mean, std } => (x - mean) / (std + 1e-8),
                    Rule::Identity => x,
                })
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
    fn normalize_is_the_inverse_of_unnormalize_and_the_gripper_rule() {
        let s = ActionStats::from_actions("t", &[vec![-0.5, 0.2, 0.0], vec![0.5, 0.4, 1.0], vec![0.0, 0.3, 1.0]], &[true, true, false])
            .unwrap();
        assert_eq!((s.min.clone(), s.max.clone()), (vec![-0.5, 0.2, 0.0], vec![0.5, 0.4, 1.0]));
        assert!((s.q99[0] - 0.49).abs() < 1e-12 && (s.q01[1] - 0.202).abs() < 1e-12, "numpy's linear quantiles: {s:?}");
        assert!((s.std[0] - (1.0f64 / 6.0).sqrt()).abs() < 1e-12, "population std");
        let u = Unnormalizer::per_dimension(&s, &[NormMode::MinMax, NormMode::Q99, NormMode::None], Some(2)).unwrap();
        for env in [vec![0.25, 0.3, -1.0], vec![-0.5, 0.35, 1.0]] {
            let model = u.normalize(&env, Some((2, Gripper::Open01ToEnv))).unwrap();
            assert_eq!(model[2], if env[2] < 0.0 { 1.0 } else { 0.0 }, "1 = open");
            let mut back = u.apply(vec![model]).unwrap();
            gripper_to_env(&mut back, 2, Gripper::Open01ToEnv);
            assert!(back[0].iter().zip(&env).all(|(a, b)| (a - b).abs() < 1e-6), "{back:?} vs {env:?}");
        }
        assert!(u.normalize(&[0.0, 0.3, 1.0], Some((2, Gripper::SignToEnv))).is_err());
        assert!(ActionStats::from_actions("t", &[vec![f64::NAN, 0.0, 0.0]], &[true; 3]).is_err());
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
