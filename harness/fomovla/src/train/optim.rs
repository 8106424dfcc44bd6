//! AdamW, gradient clipping and the warm-up + cosine schedule, written out (not libtorch's
//! optimizer object) so that their state is two named tensors per variable that a checkpoint can
//! save and `--resume` can load: resuming continues the same computation.
//!
//! The arithmetic is PyTorch's: `torch.optim.AdamW` (decoupled weight decay `p -= lr·wd·p`, then
//! `p -= lr/(1-β1^k) · m / (sqrt(v)/sqrt(1-β2^k) + eps)`), `torch.nn.utils.clip_grad_norm_` (scale
//! by `max/(norm + 1e-6)` when that is below 1) and transformers' `get_cosine_schedule_with_warmup`.

use std::collections::BTreeMap;

use anyhow::{anyhow, Result};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

/// transformers' `get_cosine_schedule_with_warmup` factor for optimizer step `step` (0-based):
/// linear from 0 over `warmup` steps, then half a cosine down to 0 at `total`.
pub fn lr_factor(step: u64, warmup: u64, total: u64) -> f64 {
    if step < warmup {
        return step as f64 / warmup.max(1) as f64;
    }
    let progress = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    (0.5 * (1.0 + (std::f64::consts::PI * progress).cos())).max(0.0)
}

pub struct AdamW {
    pub config: AdamWConfig,
    /// Updates taken so far (PyTorch's per-parameter `step`; the same for every variable here).
    pub steps: u64,
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
}

impl AdamW {
    pub fn new(config: AdamWConfig, vars: &[(String, Tensor)]) -> Self {
        let zeros = || vars.iter().map(|(n, t)| (n.clone(), t.zeros_like())).collect::<BTreeMap<_, _>>();
        AdamW { config, steps: 0, m: zeros(), v: zeros() }
    }

    /// The global L2 norm of the gradients before clipping; scales them to `max_norm` when above.
    pub fn clip_grad_norm(vars: &[(String, Tensor)], max_norm: f64) -> f64 {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = vars.iter().map(|(_, v)| v.grad()).filter(|g| g.defined()).collect();
            let total = grads.iter().map(|g| g.to_kind(Kind::Double).square().sum(Kind::Double).double_value(&[])).sum::<f64>().sqrt();
            let coef = max_norm / (total + 1e-6);
            if coef < 1.0 {
                for mut g in grads {
                    let _ = g.g_mul_scalar_(coef);
                }
            }
            total
        })
    }

    /// One update of every variable with a gradient, at learning rate `lr`.
    pub fn step(&mut self, vars: &[(String, Tensor)], lr: f64) -> Result<()> {
        let c = self.config;
        self.steps += 1;
        let k = self.steps as i32;
        let (bc1, bc2) = (1.0 - c.beta1.powi(k), 1.0 - c.beta2.powi(k));
        tch::no_grad(|| -> Result<()> {
            for (name, var) in vars {
                let g = var.grad();
                if !g.defined() {
                    continue;
                }
                let m = self.m.get_mut(name).ok_or_else(|| anyhow!("no optimizer state for {name}"))?;
                let v = self.v.get_mut(name).ok_or_else(|| anyhow!("no optimizer state for {name}"))?;
                let mut p = var.shallow_clone();
                let _ = p.g_mul_scalar_(1.0 - lr * c.weight_decay);
                let _ = m.g_mul_scalar_(c.beta1);
                let _ = m.g_add_(&(&g * (1.0 - c.beta1)));
                let _ = v.g_mul_scalar_(c.beta2);
                let _ = v.g_add_(&(g.square() * (1.0 - c.beta2)));
                let denom = v.sqrt() / bc2.sqrt() + c.eps;
                let _ = p.g_sub_(&(&*m / &denom * (lr / bc1)));
            }
            Ok(())
        })
    }

    /// The moments as named tensors (`m.NAME`, `v.NAME`) for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let named = |prefix: &str, map: &BTreeMap<String, Tensor>| {
            map.iter().map(|(n, t)| (format!("{prefix}.{n}"), t.shallow_clone())).collect::<Vec<_>>()
        };
        let mut out = named("m", &self.m);
        out.extend(named("v", &self.v));
        out
    }

    /// Restores the moments `state` wrote; every variable's pair must be there with its shape.
    pub fn load_state(&mut self, tensors: &[(String, Tensor)], steps: u64) -> Result<()> {
        let by_name: BTreeMap<&str, &Tensor> = tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
        for (prefix, map) in [("m", &mut self.m), ("v", &mut self.v)] {
            for (name, t) in map.iter_mut() {
                let key = format!("{prefix}.{name}");
                let saved = by_name.get(key.as_str()).ok_or_else(|| anyhow!("the optimizer state lacks {key}"))?;
                if saved.size() != t.size() {
                    return Err(anyhow!("the optimizer state's {key} is {:?}, the model's variable {:?}", saved.size(), t.size()));
                }
                tch::no_grad(|| t.copy_(saved));
            }
        }
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_warms_up_then_decays_to_zero() {
        assert_eq!(lr_factor(0, 10, 100), 0.0);
        assert_eq!(lr_factor(5, 10, 100), 0.5);
        assert_eq!(lr_factor(10, 10, 100), 1.0);
        assert!((lr_factor(55, 10, 100) - 0.5).abs() < 1e-12);
        assert!(lr_factor(100, 10, 100).abs() < 1e-12);
    }

    /// Two updates of one variable against PyTorch's AdamW written out by hand for the same
    /// numbers (lr 0.1, betas 0.9/0.999, eps 1e-8, wd 0.01): p = 1, gradients 0.5 then -0.25.
    #[test]
    fn adamw_takes_pytorchs_steps() {
        let p = Tensor::from_slice(&[1.0f64]).set_requires_grad(true);
        let vars = vec![("p".to_string(), p.shallow_clone())];
        let mut opt = AdamW::new(AdamWConfig { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 }, &vars);
        let mut expected = 1.0f64;
        let (mut m, mut v) = (0.0f64, 0.0f64);
        for (k, g) in [0.5f64, -0.25].into_iter().enumerate() {
            (&p * g).sum(Kind::Double).backward();
            opt.step(&vars, 0.1).unwrap();
            let _ = tch::no_grad(|| p.grad().zero_());
            let k = (k + 1) as i32;
            expected *= 1.0 - 0.1 * 0.01;
            m = 0.9 * m + 0.1 * g;
            v = 0.999 * v + 0.001 * g * g;
            expected -= 0.1 / (1.0 - 0.9f64.powi(k)) * m / (v.sqrt() / (1.0 - 0.999f64.powi(k)).sqrt() + 1e-8);
            assert!((p.double_value(&[0]) - expected).abs() < 1e-12, "step {k}: {} vs {expected}", p.double_value(&[0]));
        }
        let state = opt.state();
        let mut again = AdamW::new(opt.config, &vars);
        again.load_state(&state, opt.steps).unwrap();
        assert!((again.state()[0].1.double_value(&[0]) - m).abs() < 1e-15, "the moments come back");
    }

    #[test]
    fn clipping_scales_the_global_norm() {
        let a = Tensor::from_slice(&[0.0f32, 0.0]).set_requires_grad(true);
        let vars = vec![("a".to_string(), a.shallow_clone())];
        (&a * Tensor::from_slice(&[3.0f32, 4.0])).sum(Kind::Float).backward();
        assert!((AdamW::clip_grad_norm(&vars, 1.0) - 5.0).abs() < 1e-6);
        let g = a.grad();
        assert!((g.double_value(&[0]) - 0.6).abs() < 1e-5 && (g.double_value(&[1]) - 0.8).abs() < 1e-5);
    }
}
