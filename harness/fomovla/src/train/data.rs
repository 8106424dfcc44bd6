//! Training data: LIBERO-layout HDF5 demonstrations (`fomo-eval demos` writes them; LIBERO's
//! released datasets have the same keys), read whole into memory as rendered frames and env
//! actions. Every sample is turned into model inputs exactly as evaluation turns an observation
//! into them: the same `Image::policy_view` (rotate 180°, the checkpoint's client resize) and the
//! inverse of the same un-normalization (`Unnormalizer::normalize`).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use hdf5_metno as hdf5;

use crate::image::Image;

/// Simulator camera -> LIBERO dataset key (bridge_py/fomo_bridge/demos.py writes the same map).
pub fn camera_key(camera: &str) -> String {
    match camera {
        "agentview" => "agentview_rgb".into(),
        "robot0_eye_in_hand" => "eye_in_hand_rgb".into(),
        other => format!("{other}_rgb"),
    }
}

/// One demonstration: the frames of each camera (as rendered) and the env action after each.
#[derive(Debug, Clone)]
pub struct Demo {
    /// `file:data/demo_i`, for error messages and the training record.
    pub source: String,
    pub instruction: String,
    /// `frames[c][t]`: camera c (the checkpoint's `cameras` order) before action t.
    pub frames: Vec<Vec<Image>>,
    pub actions: Vec<Vec<f64>>,
}

impl Demo {
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// The chunk of `horizon` actions from step `t`; past the end the last action repeats (the
    /// index clamping LeRobot's datasets apply to a chunk that runs off its episode).
    pub fn chunk(&self, t: usize, horizon: usize) -> Vec<&[f64]> {
        (0..horizon).map(|k| self.actions[(t + k).min(self.len() - 1)].as_slice()).collect()
    }
}

/// The `.hdf5` files named: a file as it is, a directory searched recursively, sorted by path so
/// a dataset's order never depends on the file system. Hidden directories are skipped: an
/// unfinished `fomo-eval demos` keeps its per-episode part files in `OUT/.parts`, which the merged
/// task files will hold again.
pub fn find_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
            let p = entry?.path();
            if p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')) {
                continue;
            }
            if p.is_dir() {
                walk(&p, out)?;
            } else if p.extension().is_some_and(|e| e == "hdf5") {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            walk(p, &mut out)?;
        } else if p.is_file() {
            out.push(p.clone());
        } else {
            bail!("{} does not exist", p.display());
        }
    }
    out.sort();
    out.dedup();
    if out.is_empty() {
        bail!("no .hdf5 demonstration files under {}", paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    Ok(out)
}

fn string_attr(loc: &hdf5::Location, name: &str) -> Result<String> {
    let attr = loc.attr(name)?;
    if let Ok(s) = attr.read_scalar::<hdf5::types::VarLenUnicode>() {
        return Ok(s.as_str().to_string());
    }
    Ok(attr.read_scalar::<hdf5::types::VarLenAscii>()?.as_str().to_string())
}

/// The instruction of a LIBERO file: `data.attrs["problem_info"]["language_instruction"]`.
fn instruction(data: &hdf5::Group) -> Result<String> {
    let info: serde_json::Value = serde_json::from_str(&string_attr(data, "problem_info")?).context("problem_info is not JSON")?;
    info.get("language_instruction")
        .and_then(|l| l.as_str())
        .map(String::from)
        .ok_or_else(|| anyhow!("problem_info has no language_instruction"))
}

/// Every `data/demo_i` of one file, in numeric order, with the given cameras.
pub fn read_file(path: &Path, cameras: &[String]) -> Result<Vec<Demo>> {
    let what = || format!("{}", path.display());
    let file = hdf5::File::open(path).with_context(|| format!("cannot open {} as HDF5", what()))?;
    let data = file.group("data").with_context(|| format!("{} has no group `data` (not a LIBERO-layout file)", what()))?;
    let instruction = instruction(&data).with_context(what)?;
    let mut names: Vec<(usize, String)> = data
        .member_names()?
        .into_iter()
        .filter_map(|n| n.strip_prefix("demo_").and_then(|i| i.parse().ok()).map(|i| (i, n.clone())))
        .collect();
    names.sort();
    let mut demos = Vec::with_capacity(names.len());
    for (_, name) in names {
        let source = format!("{}:data/{name}", what());
        let g = data.group(&name)?;
        let actions_ds = g.dataset("actions").with_context(|| format!("{source} has no actions"))?;
        let shape = actions_ds.shape();
        if shape.len() != 2 || shape[0] == 0 {
            bail!("{source}/actions has shape {shape:?}, expected (T, D) with T > 0");
        }
        let flat = actions_ds.read_raw::<f64>()?;
        let actions: Vec<Vec<f64>> = flat.chunks_exact(shape[1]).map(<[f64]>::to_vec).collect();
        let mut frames = Vec::with_capacity(cameras.len());
        for cam in cameras {
            let key = camera_key(cam);
            let ds = g.dataset(&format!("obs/{key}")).with_context(|| format!("{source} has no obs/{key} (camera {cam})"))?;
            let s = ds.shape();
            if s.len() != 4 || s[3] != 3 || s[0] != actions.len() {
                bail!("{source}/obs/{key} has shape {s:?}, expected ({}, H, W, 3)", actions.len());
            }
            let bytes = ds.read_raw::<u8>().with_context(|| format!("reading {source}/obs/{key}"))?;
            let per = s[1] * s[2] * 3;
            frames.push(bytes.chunks_exact(per).map(|c| Image::from_bytes(s[1], s[2], c.to_vec())).collect());
        }
        demos.push(Demo { source, instruction: instruction.clone(), frames, actions });
    }
    if demos.is_empty() {
        bail!("{} has no data/demo_i groups", what());
    }
    Ok(demos)
}

#[cfg(test)]
mod tests {
    #[test]
    fn files_are_found_in_order_and_part_files_are_not() {
        let tmp = tempfile::tempdir().unwrap();
        for f in ["b/y_demo.hdf5", "a/x_demo.hdf5", ".parts/a/x/trial000.hdf5", "a/notes.txt"] {
            let p = tmp.path().join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"").unwrap();
        }
        let found = super::find_files(&[tmp.path().to_path_buf()]).unwrap();
        assert_eq!(found, vec![tmp.path().join("a/x_demo.hdf5"), tmp.path().join("b/y_demo.hdf5")]);
        assert!(super::find_files(&[tmp.path().join("missing")]).unwrap_err().to_string().contains("does not exist"));
        assert!(super::find_files(&[tmp.path().join(".parts/a/x")]).is_ok(), "a part file named directly is read");
    }
}
