//! Loading safetensors checkpoints into a VarStore by name, strictly: every variable must be
//! present with its shape, nothing unexpected may be left over, and all offenders are reported in
//! one error rather than the first one found.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use tch::{nn, Kind, Tensor};

/// Tensors a checkpoint may carry that are recomputed here rather than loaded (diffusers stores its
/// sinusoidal position tables as buffers).
pub fn is_derived_buffer(name: &str) -> bool {
    name.ends_with(".pos_embed.pe")
}

pub fn read_tensors(files: &[&Path]) -> Result<BTreeMap<String, Tensor>> {
    let mut out = BTreeMap::new();
    for f in files {
        let tensors = Tensor::read_safetensors(f).with_context(|| format!("cannot read {}", f.display()))?;
        for (name, t) in tensors {
            if out.insert(name.clone(), t).is_some() {
                bail!("tensor {name} appears in more than one shard");
            }
        }
    }
    Ok(out)
}

pub fn load_strict(vs: &mut nn::VarStore, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
    let vars = vs.variables();
    let mut problems = Vec::new();
    for (name, var) in &vars {
        match tensors.get(name) {
            None => problems.push(format!("missing tensor {name} (expected shape {:?})", var.size())),
            Some(t) if t.size() != var.size() => {
                problems.push(format!("wrong shape for {name}: expected {:?}, found {:?}", var.size(), t.size()))
            }
            Some(t) if !matches!(t.kind(), Kind::Float | Kind::BFloat16 | Kind::Half | Kind::Double) => {
                problems.push(format!("unsupported dtype {:?} for {name}", t.kind()))
            }
            Some(_) => {}
        }
    }
    for (name, t) in tensors {
        if !vars.contains_key(name) && !is_derived_buffer(name) {
            problems.push(format!("unexpected tensor {name} (shape {:?})", t.size()));
        }
    }
    if !problems.is_empty() {
        problems.sort();
        bail!("the checkpoint does not match the model:\n  {}", problems.join("\n  "));
    }
    tch::no_grad(|| {
        for (name, mut var) in vars {
            var.copy_(&tensors[&name].to_kind(var.kind()));
        }
    });
    Ok(())
}
