//! The files a run reads besides the simulator, pinned by content: `--init-states`,
//! `--policy-config`, `--classification` and the files of a checkpoint directory the policy
//! loads (the binary knows which policy reads one: `fomovla:DIR`). run.json stores their
//! digests; a resume whose files changed is refused, naming the file and both digests (a path says
//! nothing about what is in it).

use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::plan::RunConfig;

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputFile {
    pub path: PathBuf,
    pub bytes: u64,
    /// SHA-256 of the content; of a `.safetensors` file, of its header (names, dtypes, shapes and
    /// offsets of every tensor), which with the size pins it without reading gigabytes; of another
    /// file over 64 MiB, of its first and last MiB.
    pub sha256: String,
}

/// Every input file of `config`, by role (`init_states`, `policy_config`, `classification`,
/// `checkpoint/FILE` for each file of `checkpoint`, the directory the policy loads, if any).
pub fn digests(config: &RunConfig, checkpoint: Option<&Path>) -> Result<BTreeMap<String, InputFile>> {
    let mut out = BTreeMap::new();
    for (role, path) in
        [("init_states", &config.init_states_file), ("policy_config", &config.policy_config), ("classification", &config.classification)]
    {
        if let Some(p) = path {
            out.insert(role.to_string(), digest(p)?);
        }
    }
    if let Some(dir) = checkpoint {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("cannot read the checkpoint {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect();
        files.sort();
        for f in files {
            let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            out.insert(format!("checkpoint/{name}"), digest(&f)?);
        }
    }
    Ok(out)
}

/// The files whose digest differs from the stored one (or that are gone), as lines for a message.
pub fn changed(stored: &BTreeMap<String, InputFile>, now: &BTreeMap<String, InputFile>) -> Vec<String> {
    let mut lines = Vec::new();
    for (role, was) in stored {
        match now.get(role) {
            None => lines.push(format!("{role}: {} is gone (was sha256 {})", was.path.display(), was.sha256)),
            Some(is) if is.sha256 != was.sha256 || is.bytes != was.bytes => lines.push(format!(
                "{role}: {} changed: sha256 {} ({} bytes) when the run started, {} ({} bytes) now",
                is.path.display(),
                was.sha256,
                was.bytes,
                is.sha256,
                is.bytes
            )),
            Some(_) => {}
        }
    }
    for (role, is) in now {
        if !stored.contains_key(role) {
            lines.push(format!("{role}: {} is new (sha256 {})", is.path.display(), is.sha256));
        }
    }
    lines
}

const MIB: u64 = 1 << 20;
/// Above this, a file that is not a safetensors file is pinned by its size and its ends.
const LARGE: u64 = 64 * MIB;

fn digest(path: &Path) -> Result<InputFile> {
    let mut file = std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let bytes = file.metadata()?.len();
    let mut hasher = Sha256::new();
    if path.extension().is_some_and(|e| e == "safetensors") {
        let mut len = [0u8; 8];
        file.read_exact(&mut len).with_context(|| format!("{}: not a safetensors file", path.display()))?;
        let header_len = u64::from_le_bytes(len).min(bytes.saturating_sub(8));
        hasher.update(len);
        std::io::copy(&mut file.take(header_len), &mut hasher)?;
    } else if bytes > LARGE {
        // A large non-safetensors file (pickled weights): its size, first and last MiB, so a
        // resume does not read gigabytes.
        std::io::copy(&mut (&mut file).take(MIB), &mut hasher)?;
        file.seek(std::io::SeekFrom::End(-(MIB as i64)))?;
        std::io::copy(&mut file, &mut hasher)?;
    } else {
        std::io::copy(&mut file, &mut hasher)?;
    }
    Ok(InputFile { path: path.to_path_buf(), bytes, sha256: hex::encode(hasher.finalize()) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replaced_file_is_named_with_both_digests() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("states.json");
        std::fs::write(&f, "[[1.0]]").unwrap();
        let a = BTreeMap::from([("init_states".to_string(), digest(&f).unwrap())]);
        assert!(changed(&a, &a.clone()).is_empty());
        std::fs::write(&f, "[[2.0]]").unwrap();
        let b = BTreeMap::from([("init_states".to_string(), digest(&f).unwrap())]);
        let lines = changed(&a, &b);
        assert_eq!(lines.len(), 1);
        assert!(
            lines[0].contains("states.json changed")
                && lines[0].contains(&a["init_states"].sha256)
                && lines[0].contains(&b["init_states"].sha256)
        );
        assert!(changed(&a, &BTreeMap::new())[0].contains("is gone"));
    }

    #[test]
    fn a_large_file_is_pinned_by_its_size_and_ends() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("pytorch_model.bin");
        let mut data = vec![0u8; (LARGE + 1) as usize];
        std::fs::write(&f, &data).unwrap();
        let a = digest(&f).unwrap();
        *data.last_mut().unwrap() = 1;
        std::fs::write(&f, &data).unwrap();
        assert_ne!(digest(&f).unwrap().sha256, a.sha256);
    }

    #[test]
    fn a_safetensors_file_is_pinned_by_its_header_and_size() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("model.safetensors");
        let header = br#"{"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        let file = |data: [u8; 4]| [&(header.len() as u64).to_le_bytes()[..], header, &data].concat();
        std::fs::write(&f, file([0, 0, 0, 0])).unwrap();
        let a = digest(&f).unwrap();
        std::fs::write(&f, file([1, 2, 3, 4])).unwrap();
        assert_eq!(digest(&f).unwrap(), a, "the weights themselves are not read");
        std::fs::write(&f, [&file([0; 4])[..], b"x"].concat()).unwrap();
        assert_ne!(digest(&f).unwrap().bytes, a.bytes);
    }
}
