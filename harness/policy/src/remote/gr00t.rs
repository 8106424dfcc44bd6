//! GR00T's ZeroMQ policy server (Isaac-GR00T `gr00t/policy/server_client.py`), spoken the way its
//! own LIBERO client does: `gr00t/eval/sim/LIBERO/libero_env.py` under `MultiStepWrapper` and
//! gymnasium's vector env (`gr00t/eval/rollout_policy.py`), against a server started with
//! `--use-sim-policy-wrapper` (`Gr00tSimPolicyWrapper`, flat `video.` / `state.` / `action.` keys).
//!
//! Before any episode the client asks for the server's modality config: its marker names the
//! serializer generation (so the array encoding follows the server), and its keys and horizons
//! must match the preset, or the run is refused with one line.

use anyhow::{anyhow, bail, Context, Result};
use rmpv::Value;
use serde::Serialize;

use super::codec::{self, get, str_map, NdArray};
use super::messages::{image_array, state_vector};
use super::preset::{Gr00tSettings, Gr00tWire, Preset};
use super::{fan_out, Link};
use crate::{ActionChunk, Observation};

/// The array encoding actually spoken (the preset's `auto` resolved).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Wire {
    MsgpackNumpy,
    Npy,
}

impl Wire {
    fn encode(self, a: &NdArray) -> Value {
        match self {
            Wire::MsgpackNumpy => codec::msgpack_numpy::encode_array(a),
            Wire::Npy => codec::npy::encode_array(a),
        }
    }
}

/// One modality of GR00T's `ModalityConfig`: which keys, at which time offsets.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Modality {
    pub delta_indices: Vec<i64>,
    pub modality_keys: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModalityConfig {
    pub video: Modality,
    pub state: Modality,
    pub action: Modality,
    pub language: Modality,
}

/// What the handshake settled, recorded in run.json.
#[derive(Debug, Clone, Serialize)]
pub struct Handshake {
    pub wire: Wire,
    /// Where `wire` came from: the server's modality config marker, the preset, or the default.
    pub wire_source: String,
    pub modality_config: Option<ModalityConfig>,
}

/// `{"endpoint": "get_modality_config"}` (+ `api_token`), as `PolicyClient.get_modality_config` sends it.
pub fn modality_config_request(preset: &Preset) -> Value {
    let mut entries = vec![("endpoint", Value::from("get_modality_config"))];
    if let Some(token) = &preset.api_key {
        entries.push(("api_token", Value::from(token.as_str())));
    }
    str_map(entries)
}

/// Settles the wire and checks the server's modality config against the preset.
pub fn handshake(preset: &Preset, reply: &Value) -> Result<Handshake> {
    let g = settings(preset)?;
    let offered = parse_modality_config(reply)?;
    let (wire, wire_source) = match (g.wire, &offered) {
        (Gr00tWire::Auto, Some((_, detected, marker))) => (*detected, format!("the server's modality config ({marker})")),
        (Gr00tWire::Auto, None) => (Wire::MsgpackNumpy, "default: the server offers no modality config".to_string()),
        (explicit, offered) => {
            let wire = if explicit == Gr00tWire::Npy { Wire::Npy } else { Wire::MsgpackNumpy };
            if let Some((_, detected, marker)) = offered {
                if *detected != wire {
                    bail!("the preset sets [gr00t] wire = {explicit:?} but the server's modality config ({marker}) is {detected:?}; use wire = \"auto\"");
                }
            }
            (wire, "the preset".to_string())
        }
    };
    let modality_config = offered.map(|(config, _, _)| config);
    if let Some(config) = &modality_config {
        check_against_preset(config, preset, g)?;
    }
    Ok(Handshake { wire, wire_source, modality_config })
}

/// The reply to `get_modality_config`: `{modality: {marker: true, "as_json": {...}}}`, with the
/// marker `__ModalityConfig__` (msgpack-numpy serializer) or `__ModalityConfig_class__` (npy one;
/// its `as_json` may be a JSON string). None when the server offers none (`{}` or an error).
fn parse_modality_config(reply: &Value) -> Result<Option<(ModalityConfig, Wire, &'static str)>> {
    let Some(map) = reply.as_map() else { bail!("get_modality_config answered {}", codec::describe(reply)) };
    if map.is_empty() || get(reply, "error").is_some() {
        return Ok(None);
    }
    let mut wire = None;
    let mut modality = |name: &str| -> Result<Modality> {
        let v = get(reply, name).ok_or_else(|| anyhow!("the server's modality config has no `{name}`"))?;
        let (detected, marker) = if get(v, "__ModalityConfig__").is_some() {
            (Wire::MsgpackNumpy, "__ModalityConfig__")
        } else if get(v, "__ModalityConfig_class__").is_some() {
            (Wire::Npy, "__ModalityConfig_class__")
        } else {
            bail!("the server's modality config `{name}` is not a ModalityConfig: {}", codec::describe(v));
        };
        wire = Some((detected, marker));
        let json = get(v, "as_json").ok_or_else(|| anyhow!("ModalityConfig `{name}` without as_json"))?;
        modality_from(json).with_context(|| format!("the server's modality config `{name}`"))
    };
    let config = ModalityConfig {
        video: modality("video")?,
        state: modality("state")?,
        action: modality("action")?,
        language: modality("language")?,
    };
    let (w, marker) = wire.expect("four modalities parsed");
    Ok(Some((config, w, marker)))
}

fn modality_from(json: &Value) -> Result<Modality> {
    let owned;
    let json = match json {
        Value::String(s) => {
            let parsed: serde_json::Value = serde_json::from_str(s.as_str().unwrap_or_default()).context("as_json is not JSON")?;
            owned = json_to_msgpack(&parsed);
            &owned
        }
        other => other,
    };
    let list = |key: &str| get(json, key).and_then(Value::as_array).ok_or_else(|| anyhow!("no `{key}` list"));
    let delta_indices =
        list("delta_indices")?.iter().map(|d| d.as_i64().ok_or_else(|| anyhow!("delta_indices holds {d}"))).collect::<Result<_>>()?;
    let modality_keys = list("modality_keys")?
        .iter()
        .map(|k| k.as_str().map(str::to_string).ok_or_else(|| anyhow!("modality_keys holds {k}")))
        .collect::<Result<_>>()?;
    Ok(Modality { delta_indices, modality_keys })
}

fn json_to_msgpack(v: &serde_json::Value) -> Value {
    match v {
        serde_json::Value::Null => Value::Nil,
        serde_json::Value::Bool(b) => Value::Boolean(*b),
        serde_json::Value::Number(n) => n.as_i64().map(Value::from).unwrap_or_else(|| Value::F64(n.as_f64().unwrap_or(f64::NAN))),
        serde_json::Value::String(s) => Value::from(s.as_str()),
        serde_json::Value::Array(a) => Value::Array(a.iter().map(json_to_msgpack).collect()),
        serde_json::Value::Object(o) => Value::Map(o.iter().map(|(k, v)| (Value::from(k.as_str()), json_to_msgpack(v))).collect()),
    }
}

/// The checks `Gr00tSimPolicyWrapper.check_observation` would make on every request, made once:
/// the same keys, one frame and one state per request, and enough predicted steps to replan.
fn check_against_preset(config: &ModalityConfig, preset: &Preset, g: &Gr00tSettings) -> Result<()> {
    let mut problems = Vec::new();
    let mut same_keys = |what: &str, prefix: &str, server: &[String], ours: Vec<&str>| {
        let mut want: Vec<String> = server.iter().map(|k| format!("{prefix}{k}")).collect();
        let mut have: Vec<String> = ours.iter().map(|k| k.to_string()).collect();
        want.sort();
        have.sort();
        if want != have {
            problems.push(format!("{what} keys: the server wants [{}], the preset sends [{}]", want.join(", "), have.join(", ")));
        }
    };
    same_keys("video", "video.", &config.video.modality_keys, preset.cameras.iter().map(|(_, k)| k.as_str()).collect());
    same_keys("state", "state.", &config.state.modality_keys, g.state_keys.iter().map(|(k, _)| k.as_str()).collect());
    same_keys("action", "action.", &config.action.modality_keys, g.action_keys.iter().map(String::as_str).collect());
    same_keys("language", "", &config.language.modality_keys, vec![preset.prompt_key.as_str()]);
    for (what, m) in [("video", &config.video), ("state", &config.state)] {
        if m.delta_indices.len() != 1 {
            problems.push(format!(
                "{what} horizon: the server wants {} steps ({:?}), fomo-eval sends the current one",
                m.delta_indices.len(),
                m.delta_indices
            ));
        }
    }
    if config.action.delta_indices.len() < preset.replan_every {
        problems.push(format!(
            "action horizon: the server predicts {} steps, the preset executes {}",
            config.action.delta_indices.len(),
            preset.replan_every
        ));
    }
    if !problems.is_empty() {
        bail!("the GR00T server's modality config does not match the preset: {} (adjust it with --policy-config)", problems.join("; "));
    }
    Ok(())
}

fn settings(preset: &Preset) -> Result<&Gr00tSettings> {
    preset.gr00t.as_ref().context("a GR00T preset needs a [gr00t] section")
}

/// `get_action` as `PolicyClient` sends what the vector env batched: `{"endpoint": "get_action",
/// "data": {"observation": {...}, "options": nil}}`. The observation's keys in gymnasium's order
/// (its `Dict` space sorts them); images uint8 [B, 1, H, W, 3]; each state key float32 [B, 1, n]
/// (LiberoEnv's float64 values cast by the vector env's float32 boxes); the instruction as B strings.
pub fn request(preset: &Preset, batch: &[Observation], wire: Wire) -> Result<Value> {
    let g = settings(preset)?;
    let b = batch.len();
    let mut obs_entries: Vec<(&str, Value)> = Vec::new();
    for (cam, key) in &preset.cameras {
        let mut data = Vec::new();
        let mut hw = (0, 0);
        for obs in batch {
            let a = image_array(obs, cam)?;
            hw = (a.shape[0], a.shape[1]);
            data.extend_from_slice(&a.data);
        }
        obs_entries.push((key.as_str(), wire.encode(&NdArray::u8(vec![b, 1, hw.0, hw.1, 3], data))));
    }
    let states: Vec<Vec<f64>> = batch.iter().map(|o| state_vector(o, &preset.state)).collect::<Result<_>>()?;
    let mut offset = 0;
    for (key, n) in &g.state_keys {
        let values: Vec<f32> = states.iter().flat_map(|s| s[offset..offset + n].iter().map(|&v| v as f32)).collect();
        obs_entries.push((key.as_str(), wire.encode(&NdArray::f32(vec![b, 1, *n], &values))));
        offset += n;
    }
    let prompts = Value::Array(batch.iter().map(|o| Value::from(o.instruction.as_str())).collect());
    obs_entries.push((preset.prompt_key.as_str(), prompts));
    obs_entries.sort_by(|a, b| a.0.cmp(b.0));
    let data = str_map(vec![("observation", str_map(obs_entries)), ("options", Value::Nil)]);
    let mut entries = vec![("endpoint", Value::from("get_action")), ("data", data)];
    if let Some(token) = &preset.api_key {
        entries.push(("api_token", Value::from(token.as_str())));
    }
    Ok(str_map(entries))
}

/// `[action, info]` with `action[key]: [B, T, d]`, concatenated over the preset's action keys in
/// its order (LiberoEnv.step's concatenation). Arrays are read in either encoding.
pub fn reply(preset: &Preset, reply: &Value, batch: usize) -> Result<Vec<ActionChunk>> {
    if let Some(e) = get(reply, "error") {
        bail!("GR00T server error: {}", e.as_str().map(str::to_string).unwrap_or_else(|| e.to_string()));
    }
    let action = match reply {
        Value::Array(items) if !items.is_empty() => &items[0],
        other => bail!("expected [action, info] from get_action, got {}", codec::describe(other)),
    };
    let g = settings(preset)?;
    let mut parts = Vec::new();
    for key in &g.action_keys {
        let v = get(action, key).ok_or_else(|| anyhow!("reply has no `{key}`"))?;
        let a = codec::decode_any_array(v).with_context(|| format!("reply `{key}`"))?;
        if a.shape.len() != 3 || a.shape[0] != batch {
            bail!("`{key}` has shape {:?}, expected [{batch}, T, d]", a.shape);
        }
        parts.push(a);
    }
    let horizon = parts.first().map_or(0, |p| p.shape[1]);
    if parts.iter().any(|p| p.shape[1] != horizon) {
        bail!("action keys disagree on the horizon: {:?}", parts.iter().map(|p| p.shape.clone()).collect::<Vec<_>>());
    }
    let values: Vec<Vec<f64>> = parts.iter().map(NdArray::to_f64).collect::<Result<_>>()?;
    Ok((0..batch)
        .map(|b| {
            (0..horizon)
                .map(|t| {
                    parts
                        .iter()
                        .zip(&values)
                        .flat_map(|(p, v)| {
                            let d = p.shape[2];
                            v[(b * horizon + t) * d..(b * horizon + t + 1) * d].to_vec()
                        })
                        .collect()
                })
                .collect()
        })
        .collect())
}

/// The GR00T client: the whole batch in one request, in the array wire its handshake settled.
struct Client {
    handshake: Handshake,
}

/// Asks the server for its modality config on the first connection, before any episode.
pub(super) fn start(link: &Link, preset: &Preset, _metadata: &Value) -> Result<Box<dyn super::Client>> {
    let reply = link
        .call(0, &modality_config_request(preset))
        .map_err(|e| anyhow!("{e}"))
        .context("the GR00T server's answer to get_modality_config")?;
    Ok(Box::new(Client { handshake: handshake(preset, &reply)? }))
}

impl super::Client for Client {
    fn act(&self, link: &Link, preset: &Preset, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        let chunks =
            request(preset, batch, self.handshake.wire).and_then(|r| Ok(link.call(0, &r)?)).and_then(|r| reply(preset, &r, batch.len()));
        fan_out(batch, chunks)
    }

    fn details(&self) -> Option<(&'static str, serde_json::Value)> {
        Some(("gr00t", serde_json::to_value(&self.handshake).expect("a handshake serializes")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::remote::peer_fixtures as peers;
    use crate::remote::preset::Protocol;

    fn preset() -> Preset {
        Preset::load(Protocol::Gr00t, None).unwrap()
    }

    fn batch() -> Vec<Observation> {
        let doc = peers::expected("gr00t");
        doc["observations"]
            .as_array()
            .unwrap()
            .iter()
            .enumerate()
            .map(|(b, o)| {
                let proprio =
                    o["proprio_f64le"].as_object().unwrap().iter().map(|(k, v)| (k.clone(), peers::f64s(v.as_str().unwrap()))).collect();
                peers::observation(b as u32, o["instruction"].as_str().unwrap(), proprio)
            })
            .collect()
    }

    fn modality(file: &str) -> Value {
        codec::decode(&peers::bytes("gr00t", file)).unwrap()
    }

    /// The bytes GR00T's own client pipeline (LiberoEnv → MultiStepWrapper → SyncVectorEnv →
    /// PolicyClient → MsgSerializer) sends for the same two observations, in both serializer
    /// generations; the peer's strict checks accepted them (tests/fixtures/peers/README.md).
    #[test]
    fn requests_are_the_peer_clients_bytes() {
        for (wire, file) in [(Wire::MsgpackNumpy, "request.msgpack"), (Wire::Npy, "request_legacy.msgpack")] {
            let req = codec::encode(&request(&preset(), &batch(), wire).unwrap());
            let want = peers::bytes("gr00t", file);
            assert!(
                req == want,
                "{file}: {} bytes vs the peer's {}, first difference at {:?}",
                req.len(),
                want.len(),
                req.iter().zip(&want).position(|(a, b)| a != b)
            );
        }
    }

    /// The peer's LiberoEnv.step turned its server's reply into these env actions (8 of the 16
    /// predicted steps, gripper through -sign(2v - 1)); fomo-eval's reply reading and gripper
    /// convention must give the same float32 bits.
    #[test]
    fn replies_become_the_peer_envs_actions() {
        let p = preset();
        let want: Vec<Vec<Vec<f32>>> = peers::expected("gr00t")["env_actions_f32le"]
            .as_array()
            .unwrap()
            .iter()
            .map(|env| env.as_array().unwrap().iter().map(|h| peers::f32s(h.as_str().unwrap())).collect())
            .collect();
        for file in ["reply.msgpack", "reply_legacy.msgpack"] {
            let chunks = reply(&p, &modality(file), 2).unwrap();
            for (chunk, want) in chunks.into_iter().zip(&want) {
                assert_eq!(chunk.len(), 16);
                let mut executed: ActionChunk = chunk.into_iter().take(p.replan_every).collect();
                crate::actions::gripper_to_env(&mut executed, p.action_dim - 1, p.gripper);
                let got: Vec<Vec<u32>> = executed.iter().map(|a| a.iter().map(|&v| (v as f32).to_bits()).collect()).collect();
                let want: Vec<Vec<u32>> = want.iter().map(|a| a.iter().map(|v| v.to_bits()).collect()).collect();
                assert_eq!(got, want, "{file}");
            }
        }
    }

    #[test]
    fn the_modality_config_names_the_wire_and_matches_the_preset() {
        let h = handshake(&preset(), &modality("modality_config.msgpack")).unwrap();
        assert_eq!(h.wire, Wire::MsgpackNumpy);
        let config = h.modality_config.unwrap();
        assert_eq!(config.action.delta_indices.len(), 16);
        assert_eq!(config.video.modality_keys, ["image", "wrist_image"]);
        assert_eq!(handshake(&preset(), &modality("modality_config_legacy.msgpack")).unwrap().wire, Wire::Npy);
        let none = handshake(&preset(), &str_map(vec![])).unwrap();
        assert_eq!((none.wire, none.modality_config.is_none()), (Wire::MsgpackNumpy, true));
    }

    #[test]
    fn a_mismatching_modality_config_is_refused_in_one_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.toml");
        std::fs::write(
            &path,
            "cameras = [[\"agentview\", \"video.front\"], [\"robot0_eye_in_hand\", \"video.wrist_image\"]]\nreplan_every = 20\n",
        )
        .unwrap();
        let p = Preset::load(Protocol::Gr00t, Some(&path)).unwrap();
        let err = handshake(&p, &modality("modality_config.msgpack")).unwrap_err().to_string();
        assert!(
            err.contains(
                "video keys: the server wants [video.image, video.wrist_image], the preset sends [video.front, video.wrist_image]"
            ),
            "{err}"
        );
        assert!(err.contains("the server predicts 16 steps, the preset executes 20"), "{err}");
        assert!(!err.contains('\n'));
        std::fs::write(&path, "[gr00t]\nwire = \"npy\"\n").unwrap();
        let p = Preset::load(Protocol::Gr00t, Some(&path)).unwrap();
        assert!(handshake(&p, &modality("modality_config.msgpack")).unwrap_err().to_string().contains("use wire = \"auto\""));
    }
}
