//! What goes over the wire to each server family and how its answers are read: pure functions of
//! the preset and the observations, so the golden-bytes tests can pin them down.

use anyhow::{anyhow, bail, Context, Result};
use rmpv::Value;

use super::codec::{self, get, str_map, NdArray};
use super::preset::{Preset, StatePart};
use crate::policy::{ActionChunk, Observation};

/// openpi's LIBERO element: `{image key: HWC u8, ..., state key: f64 [n], prompt key: str}`.
pub fn openpi_request(preset: &Preset, obs: &Observation) -> Result<Value> {
    let mut entries = Vec::new();
    for (cam, key) in &preset.cameras {
        entries.push((key.as_str(), codec::openpi::encode_array(&image_array(obs, cam)?)));
    }
    if !preset.state.is_empty() {
        let state = state_vector(obs, &preset.state)?;
        entries.push((preset.state_key.as_str(), codec::openpi::encode_array(&NdArray::f64(vec![state.len()], &state))));
    }
    entries.push((preset.prompt_key.as_str(), Value::from(obs.instruction.as_str())));
    Ok(str_map(entries))
}

/// `{"actions": [T, D], ...}`.
pub fn openpi_reply(preset: &Preset, reply: &Value) -> Result<ActionChunk> {
    let actions = get(reply, "actions").ok_or_else(|| anyhow!("reply has no `actions`: {}", codec::describe(reply)))?;
    let array = codec::openpi::decode_array(actions).context("reply `actions`")?;
    rows(&array, preset.action_dim)
}

/// StarVLA's batch: `{"examples": [{"image": [HWC u8, ...], "lang": str}, ...], **request extras}`.
pub fn starvla_request(preset: &Preset, batch: &[Observation]) -> Result<Value> {
    let image_key = preset.cameras[0].1.as_str();
    let examples = batch
        .iter()
        .map(|obs| {
            let images: Vec<Value> = preset
                .cameras
                .iter()
                .map(|(cam, _)| image_array(obs, cam).map(|a| codec::openpi::encode_array(&a)))
                .collect::<Result<_>>()?;
            Ok(str_map(vec![(image_key, Value::Array(images)), (preset.prompt_key.as_str(), Value::from(obs.instruction.as_str()))]))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut entries = vec![(Value::from("examples"), Value::Array(examples))];
    if let Some(s) = &preset.starvla {
        for (k, v) in &s.request {
            entries.push((Value::from(k.as_str()), toml_to_msgpack(v)?));
        }
    }
    Ok(Value::Map(entries))
}

/// `{"ok": true, "data": {"actions" | "normalized_actions": [B, T, D]}}`; the flag says normalized.
pub fn starvla_reply(preset: &Preset, reply: &Value, batch: usize) -> Result<(Vec<ActionChunk>, bool)> {
    if get(reply, "ok").and_then(Value::as_bool) != Some(true) {
        let error = get(reply, "error").map(|e| get(e, "message").unwrap_or(e).to_string()).unwrap_or_else(|| codec::describe(reply));
        bail!("StarVLA server error: {error}");
    }
    let data = get(reply, "data").ok_or_else(|| anyhow!("reply has no `data`: {}", codec::describe(reply)))?;
    let (key, normalized) = if get(data, "actions").is_some() { ("actions", false) } else { ("normalized_actions", true) };
    let array = get(data, key).ok_or_else(|| anyhow!("reply data has neither `actions` nor `normalized_actions`"))?;
    let array = decode_any_array(array).with_context(|| format!("reply `data.{key}`"))?;
    Ok((split_batch(&array, batch, preset.action_dim)?, normalized))
}

/// GR00T's `get_action`: `{"endpoint": "get_action", "data": {"observation": {video keys: u8
/// [B, 1, H, W, 3], state keys: f64 [B, 1, n], language key: [str; B]}, "options": nil}}`.
pub fn gr00t_request(preset: &Preset, batch: &[Observation]) -> Result<Value> {
    let g = preset.gr00t.as_ref().context("a GR00T preset needs a [gr00t] section")?;
    let b = batch.len();
    let mut obs_entries = Vec::new();
    for (cam, key) in &preset.cameras {
        let mut data = Vec::new();
        let mut hw = (0, 0);
        for obs in batch {
            let a = image_array(obs, cam)?;
            hw = (a.shape[0], a.shape[1]);
            data.extend_from_slice(&a.data);
        }
        obs_entries.push((key.as_str(), codec::gr00t::encode_array(&NdArray::u8(vec![b, 1, hw.0, hw.1, 3], data))));
    }
    let states: Vec<Vec<f64>> = batch.iter().map(|o| state_vector(o, &preset.state)).collect::<Result<_>>()?;
    let mut offset = 0;
    for (key, n) in &g.state_keys {
        let values: Vec<f64> = states.iter().flat_map(|s| s[offset..offset + n].to_vec()).collect();
        obs_entries.push((key.as_str(), codec::gr00t::encode_array(&NdArray::f64(vec![b, 1, *n], &values))));
        offset += n;
    }
    let prompts = Value::Array(batch.iter().map(|o| Value::from(o.instruction.as_str())).collect());
    obs_entries.push((preset.prompt_key.as_str(), prompts));
    let data = str_map(vec![("observation", str_map(obs_entries)), ("options", Value::Nil)]);
    let mut entries = vec![("endpoint", Value::from("get_action")), ("data", data)];
    if let Some(token) = &preset.api_key {
        entries.push(("api_token", Value::from(token.as_str())));
    }
    Ok(str_map(entries))
}

/// `[action, info]` with `action[key]: [B, T, d]`, concatenated over the preset's action keys.
pub fn gr00t_reply(preset: &Preset, reply: &Value, batch: usize) -> Result<Vec<ActionChunk>> {
    if let Some(e) = get(reply, "error") {
        bail!("GR00T server error: {}", e.as_str().map(str::to_string).unwrap_or_else(|| e.to_string()));
    }
    let action = match reply {
        Value::Array(items) if !items.is_empty() => &items[0],
        other => bail!("expected [action, info] from get_action, got {}", codec::describe(other)),
    };
    let g = preset.gr00t.as_ref().context("a GR00T preset needs a [gr00t] section")?;
    let mut parts = Vec::new();
    for key in &g.action_keys {
        let v = get(action, key).ok_or_else(|| anyhow!("reply has no `{key}`"))?;
        let a = codec::gr00t::decode_array(v).with_context(|| format!("reply `{key}`"))?;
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

fn image_array(obs: &Observation, camera: &str) -> Result<NdArray> {
    let img = obs.images.get(camera).ok_or_else(|| anyhow!("no {camera} image in the observation"))?;
    Ok(NdArray::u8(vec![img.height, img.width, 3], img.data.clone()))
}

/// The proprioceptive vector in the preset's layout.
pub fn state_vector(obs: &Observation, parts: &[StatePart]) -> Result<Vec<f64>> {
    let field = |k: &str| obs.proprio.get(k).ok_or_else(|| anyhow!("the observation lacks {k}"));
    let mut out = Vec::new();
    for p in parts {
        match p {
            StatePart::EefPos => out.extend(field("robot0_eef_pos")?),
            StatePart::EefQuat => out.extend(field("robot0_eef_quat")?),
            StatePart::EefAxisAngle => out.extend(quat_to_axis_angle(field("robot0_eef_quat")?)?),
            StatePart::GripperQpos => out.extend(field("robot0_gripper_qpos")?),
            StatePart::JointPos => out.extend(field("robot0_joint_pos")?),
        }
    }
    Ok(out)
}

/// robosuite's quat2axisangle for an (x, y, z, w) quaternion, as LIBERO clients compute the state.
pub fn quat_to_axis_angle(q: &[f64]) -> Result<[f64; 3]> {
    if q.len() != 4 {
        bail!("expected a quaternion, got {} values", q.len());
    }
    let w = q[3].clamp(-1.0, 1.0);
    let den = (1.0 - w * w).sqrt();
    if den == 0.0 {
        return Ok([0.0; 3]);
    }
    let angle = 2.0 * w.acos();
    Ok([q[0] * angle / den, q[1] * angle / den, q[2] * angle / den])
}

fn decode_any_array(v: &Value) -> Result<NdArray> {
    if get(v, "__ndarray__").is_some() {
        return codec::openpi::decode_array(v);
    }
    // Plain nested lists also occur (servers that call .tolist()).
    let mut shape = Vec::new();
    let mut cur = v;
    while let Value::Array(items) = cur {
        shape.push(items.len());
        match items.first() {
            Some(first) => cur = first,
            None => break,
        }
    }
    let mut flat = Vec::new();
    fn walk(v: &Value, out: &mut Vec<f64>) -> Result<()> {
        match v {
            Value::Array(items) => items.iter().try_for_each(|i| walk(i, out)),
            other => {
                out.push(other.as_f64().or_else(|| other.as_i64().map(|i| i as f64)).ok_or_else(|| anyhow!("non-numeric action value {other}"))?);
                Ok(())
            }
        }
    }
    walk(v, &mut flat)?;
    if flat.len() != shape.iter().product::<usize>() {
        bail!("ragged action lists");
    }
    Ok(NdArray::f64(shape, &flat))
}

/// [T, D] (or [1, T, D]) → T rows of D.
fn rows(a: &NdArray, dim: usize) -> Result<ActionChunk> {
    let shape: Vec<usize> = a.shape.iter().copied().skip_while(|&d| d == 1 && a.shape.len() > 2).collect();
    if shape.len() != 2 || shape[1] != dim {
        bail!("expected actions of shape [T, {dim}], got {:?}", a.shape);
    }
    let v = a.to_f64()?;
    Ok(v.chunks_exact(dim).map(<[f64]>::to_vec).collect())
}

/// [B, T, D] → B chunks.
fn split_batch(a: &NdArray, batch: usize, dim: usize) -> Result<Vec<ActionChunk>> {
    if a.shape.len() != 3 || a.shape[0] != batch || a.shape[2] != dim {
        bail!("expected actions of shape [{batch}, T, {dim}], got {:?}", a.shape);
    }
    let v = a.to_f64()?;
    let per = a.shape[1] * dim;
    Ok(v.chunks_exact(per).map(|c| c.chunks_exact(dim).map(<[f64]>::to_vec).collect()).collect())
}

fn toml_to_msgpack(v: &toml::Value) -> Result<Value> {
    Ok(match v {
        toml::Value::String(s) => Value::from(s.as_str()),
        toml::Value::Integer(i) => Value::from(*i),
        toml::Value::Float(f) => Value::F64(*f),
        toml::Value::Boolean(b) => Value::Boolean(*b),
        toml::Value::Array(a) => Value::Array(a.iter().map(toml_to_msgpack).collect::<Result<_>>()?),
        toml::Value::Table(t) => Value::Map(t.iter().map(|(k, v)| Ok((Value::from(k.as_str()), toml_to_msgpack(v)?))).collect::<Result<_>>()?),
        toml::Value::Datetime(d) => Value::from(d.to_string()),
    })
}


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_angle_matches_robosuite() {
        // 90° about z: q = (0, 0, sin 45°, cos 45°).
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let aa = quat_to_axis_angle(&[0.0, 0.0, s, s]).unwrap();
        assert!((aa[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12 && aa[0] == 0.0);
        assert_eq!(quat_to_axis_angle(&[0.0, 0.0, 0.0, 1.0]).unwrap(), [0.0; 3]);
    }


    use std::collections::BTreeMap;

    use crate::image::Image;
    use crate::policy::remote::preset::Protocol;
    use crate::policy::EpisodeKey;

    fn fixture() -> serde_json::Value {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/policy_wire.json");
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    fn observations(doc: &serde_json::Value) -> Vec<Observation> {
        doc["observations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| {
                let images: BTreeMap<String, Image> = o["images"]
                    .as_object()
                    .unwrap()
                    .iter()
                    .map(|(k, v)| (k.clone(), Image::from_bytes(4, 4, hex::decode(v.as_str().unwrap()).unwrap())))
                    .collect();
                let proprio = o["proprio"]
                    .as_object()
                    .unwrap()
                    .iter()
                    .map(|(k, v)| (k.clone(), v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()))
                    .collect();
                Observation {
                    episode: EpisodeKey { suite: "libero_goal".into(), task_index: 0, trial: 0, init_state_index: 0, seed: 7 },
                    step: 0,
                    instruction: o["instruction"].as_str().unwrap().into(),
                    images,
                    proprio,
                }
            })
            .collect()
    }

    fn bytes(doc: &serde_json::Value, proto: &str, which: &str) -> Vec<u8> {
        hex::decode(doc[proto][which].as_str().unwrap()).unwrap()
    }

    /// The fixture's actions are float32 values printed as decimals; compare at float32 precision
    /// (serde_json's default float parsing may differ from Python's repr in the last f64 digit).
    fn floats(v: &serde_json::Value) -> Vec<Vec<f32>> {
        v.as_array().unwrap().iter().map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()).collect()
    }

    fn f32s(chunk: &[Vec<f64>]) -> Vec<Vec<f32>> {
        chunk.iter().map(|r| r.iter().map(|&x| x as f32).collect()).collect()
    }

    /// The bytes must be exactly what the reference codecs produce: an encoding drift fails here.
    #[test]
    fn golden_openpi() {
        let doc = fixture();
        let obs = observations(&doc);
        let preset = Preset::load(Protocol::Openpi, None).unwrap();
        let req = codec::encode(&openpi_request(&preset, &obs[0]).unwrap());
        assert_eq!(hex::encode(&req), hex::encode(bytes(&doc, "openpi", "request")));
        let reply = codec::decode(&bytes(&doc, "openpi", "reply")).unwrap();
        let chunk = openpi_reply(&preset, &reply).unwrap();
        assert_eq!(f32s(&chunk), floats(&doc["openpi"]["actions"]));
    }

    #[test]
    fn golden_starvla() {
        let doc = fixture();
        let obs = observations(&doc);
        let preset = Preset::load(Protocol::Starvla, None).unwrap();
        let req = codec::encode(&starvla_request(&preset, &obs).unwrap());
        assert_eq!(hex::encode(&req), hex::encode(bytes(&doc, "starvla", "request")));
        let reply = codec::decode(&bytes(&doc, "starvla", "reply")).unwrap();
        let (chunks, normalized) = starvla_reply(&preset, &reply, 2).unwrap();
        assert!(normalized);
        let flat: Vec<Vec<f64>> = chunks.into_iter().flatten().collect();
        let want: Vec<Vec<f32>> = doc["starvla"]["normalized_actions"].as_array().unwrap().iter().flat_map(floats).collect();
        assert_eq!(f32s(&flat), want);
    }

    #[test]
    fn golden_gr00t() {
        let doc = fixture();
        let obs = observations(&doc);
        let preset = Preset::load(Protocol::Gr00t, None).unwrap();
        let req = codec::encode(&gr00t_request(&preset, &obs).unwrap());
        assert_eq!(hex::encode(&req), hex::encode(bytes(&doc, "gr00t", "request")));
        let reply = codec::decode(&bytes(&doc, "gr00t", "reply")).unwrap();
        let chunks = gr00t_reply(&preset, &reply, 2).unwrap();
        let want: Vec<Vec<Vec<f32>>> = doc["gr00t"]["actions"].as_array().unwrap().iter().map(floats).collect();
        assert_eq!(chunks.iter().map(|c| f32s(c)).collect::<Vec<_>>(), want);
    }

    /// Malformed frames (truncated, bit-flipped, spliced, random) must come back as errors, never
    /// as a panic: a fuzz loop over mutations of every golden reply plus random bytes.
    #[test]
    fn fuzzed_replies_never_panic() {
        let doc = fixture();
        let presets: Vec<(Preset, Vec<u8>)> = [(Protocol::Openpi, "openpi"), (Protocol::Starvla, "starvla"), (Protocol::Gr00t, "gr00t")]
            .into_iter()
            .map(|(p, name)| (Preset::load(p, None).unwrap(), bytes(&doc, name, "reply")))
            .collect();
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut decoded = 0;
        for round in 0..6000 {
            for (preset, golden) in &presets {
                let mut frame = golden.clone();
                match round % 4 {
                    0 => frame.truncate((next() as usize) % (frame.len() + 1)),
                    1 => {
                        for _ in 0..1 + next() % 8 {
                            let i = (next() as usize) % frame.len();
                            frame[i] ^= 1 << (next() % 8);
                        }
                    }
                    2 => {
                        let i = (next() as usize) % frame.len();
                        let junk: Vec<u8> = (0..next() % 16).map(|_| next() as u8).collect();
                        frame.splice(i..i, junk);
                    }
                    _ => frame = (0..next() % 64).map(|_| next() as u8).collect(),
                }
                if let Ok(v) = codec::decode(&frame) {
                    decoded += 1;
                    let _ = openpi_reply(preset, &v);
                    let _ = starvla_reply(preset, &v, 2);
                    let _ = gr00t_reply(preset, &v, 2);
                }
            }
        }
        assert!(decoded > 100, "the mutations should still reach the reply parsers sometimes ({decoded})");
    }
}
