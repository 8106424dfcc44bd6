//! How observations are laid out for each server family and how its actions reach the env.
//! Defaults live in `harness/policy/presets/*.toml` (matching each project's own LIBERO client); a
//! `--policy-config FILE.toml` overrides any key. The resolved preset is recorded in run.json.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::image::ResizeMethod;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    Openpi,
    Starvla,
    Gr00t,
    Openvla,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StatePart {
    EefPos,
    EefQuat,
    EefAxisAngle,
    GripperQpos,
    JointPos,
}

pub use crate::actions::Gripper;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StarvlaSettings {
    #[serde(default)]
    pub request: toml::Table,
    #[serde(default)]
    pub statistics: String,
    #[serde(default)]
    pub unnorm_key: String,
    #[serde(default = "min_max")]
    pub normalization: String,
}

fn min_max() -> String {
    "min_max".into()
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gr00tSettings {
    pub state_keys: Vec<(String, usize)>,
    pub action_keys: Vec<String>,
    /// How arrays travel: `auto` reads it off the server's modality config (its marker names
    /// the serializer generation), falling back to `msgpack_numpy` when the server offers none.
    #[serde(default)]
    pub wire: Gr00tWire,
}

/// OpenVLA's REST client settings (`[openvla]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenvlaSettings {
    /// Sent as `unnorm_key` (`{suite}` becomes the episode's LIBERO suite, as the reference client
    /// sets it); empty leaves it out (OpenVLA-OFT's server has its own).
    #[serde(default)]
    pub unnorm_key: String,
    /// The client's center crop (90 % of the area, resized back), OpenVLA's LIBERO default.
    #[serde(default)]
    pub center_crop: bool,
}

/// The two generations of GR00T's `MsgSerializer` (docs/policy-servers.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gr00tWire {
    #[default]
    Auto,
    /// The PyPI msgpack-numpy package's array maps (`nd`, `type`, `kind`, `shape`, `data`).
    MsgpackNumpy,
    /// The older `{"__ndarray_class__": true, "as_npy": <np.save bytes>}`.
    Npy,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    pub protocol: Protocol,
    pub cameras: Vec<(String, String)>,
    pub image_size: [u32; 2],
    pub resize: ResizeMethod,
    pub prompt_key: String,
    #[serde(default)]
    pub state_key: String,
    pub state: Vec<StatePart>,
    pub replan_every: usize,
    pub action_dim: usize,
    pub gripper: Gripper,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starvla: Option<StarvlaSettings>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gr00t: Option<Gr00tSettings>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub openvla: Option<OpenvlaSettings>,
    /// Optional API key (openpi's `Authorization: Api-Key` header; GR00T's `api_token`).
    #[serde(default, skip_serializing)]
    pub api_key: Option<String>,
    /// Datasets the served checkpoint was trained on (checked by `--zero-shot`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub training_data: Vec<String>,
}

fn builtin(protocol: Protocol) -> &'static str {
    match protocol {
        Protocol::Openpi => include_str!("../../presets/openpi.toml"),
        Protocol::Starvla => include_str!("../../presets/starvla.toml"),
        Protocol::Gr00t => include_str!("../../presets/gr00t.toml"),
        Protocol::Openvla => include_str!("../../presets/openvla.toml"),
    }
}

impl Preset {
    pub fn load(protocol: Protocol, overrides: Option<&Path>) -> Result<Preset> {
        let mut table: toml::Table = toml::from_str(builtin(protocol)).expect("built-in presets parse");
        if let Some(path) = overrides {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read policy config {}", path.display()))?;
            let extra: toml::Table = toml::from_str(&text).with_context(|| format!("invalid policy config {}", path.display()))?;
            merge(&mut table, extra);
        }
        let preset: Preset = toml::Value::Table(table).try_into().context("invalid policy preset")?;
        preset.validate()?;
        Ok(preset)
    }

    fn validate(&self) -> Result<()> {
        if self.cameras.is_empty() {
            bail!("the policy preset names no cameras");
        }
        if self.replan_every == 0 || self.action_dim == 0 {
            bail!("replan_every and action_dim must be positive");
        }
        match self.protocol {
            Protocol::Gr00t => {
                let g = self.gr00t.as_ref().context("a GR00T preset needs a [gr00t] section")?;
                let state_len: usize = self.state.iter().map(|p| p.dims()).sum();
                let split: usize = g.state_keys.iter().map(|(_, n)| n).sum();
                if state_len != split {
                    bail!("[gr00t] state_keys split {split} values but the state has {state_len}");
                }
            }
            Protocol::Starvla => {
                self.starvla.as_ref().context("a StarVLA preset needs a [starvla] section")?;
            }
            Protocol::Openvla => {
                self.openvla.as_ref().context("an OpenVLA preset needs an [openvla] section")?;
            }
            Protocol::Openpi => {}
        }
        Ok(())
    }
}

impl StatePart {
    /// How many numbers this part contributes to the state vector.
    pub fn dims(self) -> usize {
        match self {
            StatePart::EefPos | StatePart::EefAxisAngle => 3,
            StatePart::EefQuat => 4,
            StatePart::GripperQpos => 2,
            StatePart::JointPos => 7,
        }
    }
}

fn merge(base: &mut toml::Table, extra: toml::Table) {
    for (k, v) in extra {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(e)) => merge(b, e),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_presets_load() {
        for p in [Protocol::Openpi, Protocol::Starvla, Protocol::Gr00t, Protocol::Openvla] {
            Preset::load(p, None).unwrap();
        }
        let openpi = Preset::load(Protocol::Openpi, None).unwrap();
        assert_eq!(openpi.replan_every, 5);
        assert_eq!(openpi.state.iter().map(|p| p.dims()).sum::<usize>(), 8);
    }

    #[test]
    fn overrides_merge_and_typos_fail() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.toml");
        std::fs::write(&path, "replan_every = 10\n[starvla]\nstatistics = \"/x.json\"\n").unwrap();
        let p = Preset::load(Protocol::Starvla, Some(&path)).unwrap();
        assert_eq!(p.replan_every, 10);
        assert_eq!(p.starvla.unwrap().statistics, "/x.json");
        assert_eq!(p.resize, ResizeMethod::Bilinear, "untouched keys keep the preset's value");
        std::fs::write(&path, "replan_evry = 10\n").unwrap();
        let err = format!("{:#}", Preset::load(Protocol::Openpi, Some(&path)).unwrap_err());
        assert!(err.contains("replan_evry"), "{err}");
    }
}
