//! Checkpoint tensors, memory-mapped: one `model.safetensors` or shards listed by
//! `model.safetensors.index.json`. The headers are checked against the model first (every variable
//! present with its shape and a float dtype, nothing unexpected left over, all offenders in one
//! error); then tensors are copied into the VarStore one at a time, so loading never holds a
//! second copy of the model in memory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use safetensors::tensor::{Dtype, SafeTensors};
use tch::{nn, Kind, Tensor};

/// FoMoVLA's training-only branches (track projector, visibility head, FCCA, foresight MAE
/// decoder). A checkpoint may carry them; the action path never runs them, so its cost is the same
/// with or without them. The first three and the decoder are loaded for drawing when the config
/// has a `heads` section (heads.rs); FCCA never is. `policy info` lists which are present.
pub const OPTIONAL_HEADS: [&str; 4] = ["track_projector", "visibility_head", "fcca", "foresight_decoder"];

pub fn optional_head(name: &str) -> Option<&'static str> {
    OPTIONAL_HEADS.iter().copied().find(|h| name.split('.').next() == Some(*h))
}

/// Tensors a checkpoint may carry that are not loaded: diffusers stores its sinusoidal tables as
/// buffers (recomputed here), the LM head only generates text, which a policy never does, and the
/// optional heads the model did not build (`built`: the top-level names of its variables).
pub fn is_ignored(name: &str, built: &std::collections::BTreeSet<&str>) -> bool {
    name.ends_with(".pos_embed.pe") || name.ends_with("lm_head.weight") || optional_head(name).is_some_and(|h| !built.contains(h))
}

#[derive(Debug, Clone)]
pub struct TensorInfo {
    pub shape: Vec<i64>,
    pub dtype: Dtype,
    shard: usize,
    /// Byte range of the data within the shard's file.
    bytes: std::ops::Range<usize>,
}

pub struct Checkpoint {
    maps: Vec<memmap2::Mmap>,
    pub tensors: BTreeMap<String, TensorInfo>,
}

fn kind_of(d: Dtype) -> Option<Kind> {
    match d {
        Dtype::F32 => Some(Kind::Float),
        Dtype::BF16 => Some(Kind::BFloat16),
        Dtype::F16 => Some(Kind::Half),
        Dtype::F64 => Some(Kind::Double),
        _ => None,
    }
}

impl Checkpoint {
    /// `dir/model.safetensors`, or the shards of `dir/model.safetensors.index.json`.
    pub fn open_dir(dir: &Path) -> Result<Self> {
        let index = dir.join("model.safetensors.index.json");
        let single = dir.join("model.safetensors");
        let files: Vec<PathBuf> = if index.exists() {
            let text = std::fs::read_to_string(&index).with_context(|| format!("cannot read {}", index.display()))?;
            let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{} is not JSON", index.display()))?;
            let map = v.get("weight_map").and_then(|m| m.as_object()).ok_or_else(|| anyhow!("{} has no weight_map", index.display()))?;
            let mut shards: Vec<String> = map.values().filter_map(|f| f.as_str().map(String::from)).collect();
            shards.sort();
            shards.dedup();
            shards.into_iter().map(|f| dir.join(f)).collect()
        } else if single.exists() {
            vec![single]
        } else {
            bail!("{} has neither model.safetensors nor model.safetensors.index.json", dir.display());
        };
        Self::open(&files)
    }

    pub fn open(files: &[PathBuf]) -> Result<Self> {
        let mut maps = Vec::new();
        let mut tensors = BTreeMap::new();
        for (shard, f) in files.iter().enumerate() {
            let file = std::fs::File::open(f).with_context(|| format!("cannot open {}", f.display()))?;
            // SAFETY: the file is only read; a checkpoint modified while a run holds it is not supported.
            let map = unsafe { memmap2::Mmap::map(&file) }.with_context(|| format!("cannot map {}", f.display()))?;
            let (header, meta) =
                SafeTensors::read_metadata(&map).map_err(|e| anyhow!("{} is not a safetensors file: {e:?}", f.display()))?;
            // Checks offsets and sizes once; later reads index the mapped bytes directly.
            SafeTensors::deserialize(&map).map_err(|e| anyhow!("{} is not a valid safetensors file: {e:?}", f.display()))?;
            let data = 8 + header;
            for (name, info) in meta.tensors() {
                let (start, end) = info.data_offsets;
                let bytes = data + start..data + end;
                let t = TensorInfo { shape: info.shape.iter().map(|&d| d as i64).collect(), dtype: info.dtype, shard, bytes };
                if tensors.insert(name.clone(), t).is_some() {
                    bail!("tensor {name} appears in more than one shard");
                }
            }
            maps.push(map);
        }
        Ok(Checkpoint { maps, tensors })
    }

    /// A copy of one tensor (in its stored dtype, on the CPU).
    pub fn tensor(&self, name: &str) -> Result<Tensor> {
        let info = self.tensors.get(name).ok_or_else(|| anyhow!("no tensor {name}"))?;
        let kind = match info.dtype {
            Dtype::I64 => Kind::Int64,
            Dtype::U8 => Kind::Uint8,
            Dtype::BOOL => Kind::Bool,
            Dtype::I32 => Kind::Int,
            d => kind_of(d).ok_or_else(|| anyhow!("unsupported dtype {d:?} for {name}"))?,
        };
        Ok(Tensor::from_data_size(&self.maps[info.shard][info.bytes.clone()], &info.shape, kind))
    }

    /// Checks every name, shape and dtype against `vs`, then copies the tensors in one by one.
    pub fn load_strict(&self, vs: &mut nn::VarStore) -> Result<()> {
        let vars = vs.variables();
        let built: std::collections::BTreeSet<&str> = vars.keys().filter_map(|n| n.split('.').next()).collect();
        let mut problems = Vec::new();
        for (name, var) in &vars {
            match self.tensors.get(name) {
                None => problems.push(format!("missing tensor {name} (expected shape {:?})", var.size())),
                Some(t) if t.shape != var.size() => {
                    problems.push(format!("wrong shape for {name}: expected {:?}, found {:?}", var.size(), t.shape))
                }
                Some(t) if kind_of(t.dtype).is_none() => {
                    problems.push(format!("unsupported dtype {:?} for {name} (f32, bf16, f16, f64)", t.dtype))
                }
                Some(_) => {}
            }
        }
        for (name, t) in &self.tensors {
            if !vars.contains_key(name) && !is_ignored(name, &built) {
                problems.push(format!("unexpected tensor {name} (shape {:?})", t.shape));
            }
        }
        if !problems.is_empty() {
            problems.sort();
            bail!("the checkpoint does not match the model ({} problems):\n  {}", problems.len(), problems.join("\n  "));
        }
        tch::no_grad(|| -> Result<()> {
            for (name, mut var) in vars {
                let t = self.tensor(&name)?;
                var.copy_(&t.to_kind(var.kind()).to_device(var.device()));
            }
            Ok(())
        })
    }
}

/// Every tensor of small safetensors files (test fixtures), read into memory.
#[cfg(test)]
pub fn read_tensors(files: &[&Path]) -> Result<BTreeMap<String, Tensor>> {
    let mut out = BTreeMap::new();
    for f in files {
        for (name, t) in Tensor::read_safetensors(f).with_context(|| format!("cannot read {}", f.display()))? {
            if out.insert(name.clone(), t).is_some() {
                bail!("tensor {name} appears in more than one file");
            }
        }
    }
    Ok(out)
}
