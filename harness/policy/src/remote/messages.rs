//! What goes over the wire to each server family and how its answers are read: pure functions of
//! the preset and the observations, so the golden-bytes tests can pin them down.

use anyhow::{anyhow, bail, Context, Result};
use rmpv::Value;

use super::codec::{self, get, str_map, NdArray};
use super::preset::{Preset, StatePart};
use crate::{ActionChunk, Observation};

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

/// StarVLA's batch, laid out as its `ModelClient.step` builds it: `{"examples": [{"image": [HWC u8,
/// ...], "lang": str}, ...], "unnorm_key": str | nil, **request extras}`. `unnorm_key` None leaves
/// the key out (older servers, whose client did not send it).
pub fn starvla_request(preset: &Preset, batch: &[Observation], unnorm_key: Option<&Value>) -> Result<Value> {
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
    if let Some(key) = unnorm_key {
        entries.push((Value::from("unnorm_key"), key.clone()));
    }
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
    let array = decode_actions(array).with_context(|| format!("reply `data.{key}`"))?;
    Ok((split_batch(&array, batch, preset.action_dim)?, normalized))
}

/// StarVLA's eval_libero.py reads every action as float32 before its gripper rule (a value just
/// above 0.5 in float64 can be 0.5 in float32, and then closes instead of opening).
pub fn starvla_as_float32(chunk: &mut ActionChunk) {
    chunk.iter_mut().flatten().for_each(|v| *v = *v as f32 as f64);
}

pub(super) fn image_array(obs: &Observation, camera: &str) -> Result<NdArray> {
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

fn decode_actions(v: &Value) -> Result<NdArray> {
    if v.is_map() {
        return codec::decode_any_array(v);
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
                out.push(
                    other
                        .as_f64()
                        .or_else(|| other.as_i64().map(|i| i as f64))
                        .ok_or_else(|| anyhow!("non-numeric action value {other}"))?,
                );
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
        toml::Value::Table(t) => {
            Value::Map(t.iter().map(|(k, v)| Ok((Value::from(k.as_str()), toml_to_msgpack(v)?))).collect::<Result<_>>()?)
        }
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
    use crate::remote::peer_fixtures as peers;
    use crate::remote::preset::Protocol;
    use crate::EpisodeKey;

    fn fixture() -> serde_json::Value {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/policy_wire.json");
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

    /// StarVLA's own `ModelClient.step` (PIL bilinear resize, request layout, its msgpack_numpy
    /// Packer) made these bytes from the 256×256 policy views: fomo-eval's resize and request must
    /// reproduce them exactly, with and without an `unnorm_key` (tests/fixtures/peers/README.md).
    #[test]
    fn starvla_requests_are_the_peer_clients_bytes() {
        let preset = Preset::load(Protocol::Starvla, None).unwrap();
        let doc = peers::expected("starvla");
        let mut obs = peers::observation(0, doc["instruction"].as_str().unwrap(), peers::proprio_zero());
        for img in obs.images.values_mut() {
            *img = img.resize(224, 224, preset.resize);
        }
        for (file, key) in [("request_no_key.msgpack", Value::Nil), ("request_with_key.msgpack", Value::from("libero_goal_no_noops"))] {
            let req = codec::encode(&starvla_request(&preset, std::slice::from_ref(&obs), Some(&key)).unwrap());
            let want = peers::bytes("starvla", file);
            assert!(
                req == want,
                "{file}: {} bytes vs the peer's {}, first difference at {:?}",
                req.len(),
                want.len(),
                req.iter().zip(&want).position(|(a, b)| a != b)
            );
        }
    }

    #[test]
    fn starvla_reply_is_read_as_the_peer_reads_it() {
        let preset = Preset::load(Protocol::Starvla, None).unwrap();
        let reply = codec::decode(&peers::bytes("starvla", "reply.msgpack")).unwrap();
        let (mut chunks, normalized) = starvla_reply(&preset, &reply, 1).unwrap();
        assert!(!normalized);
        let doc = peers::expected("starvla");
        let mut chunk = chunks.remove(0);
        assert_eq!(chunk.len(), doc["chunk"].as_u64().unwrap() as usize);
        starvla_as_float32(&mut chunk);
        crate::actions::gripper_to_env(&mut chunk, preset.action_dim - 1, preset.gripper);
        // Steps 0..7 run the chunk; step 8 is the first action of the next (identical) chunk.
        let executed: Vec<Vec<u32>> = chunk.iter().chain(&chunk[..1]).map(|a| a.iter().map(|&v| (v as f32).to_bits()).collect()).collect();
        for run in ["no_key", "with_key"] {
            let want: Vec<Vec<u32>> = doc["runs"][run]["env_actions_f32le"]
                .as_array()
                .unwrap()
                .iter()
                .map(|h| peers::f32s(h.as_str().unwrap()).iter().map(|v| v.to_bits()).collect())
                .collect();
            assert_eq!(executed, want, "{run}");
            assert_eq!(doc["runs"][run]["requests"], 2, "the peer client asked again at step 8");
        }
    }

    /// Malformed frames (truncated, bit-flipped, spliced, random) must come back as errors, never
    /// as a panic: a fuzz loop over mutations of every golden reply plus random bytes.
    #[test]
    fn fuzzed_replies_never_panic() {
        let doc = fixture();
        let presets: Vec<(Preset, Vec<u8>)> = vec![
            (Preset::load(Protocol::Openpi, None).unwrap(), bytes(&doc, "openpi", "reply")),
            (Preset::load(Protocol::Starvla, None).unwrap(), peers::bytes("starvla", "reply.msgpack")),
            (Preset::load(Protocol::Gr00t, None).unwrap(), peers::bytes("gr00t", "reply.msgpack")),
            (Preset::load(Protocol::Gr00t, None).unwrap(), peers::bytes("gr00t", "reply_legacy.msgpack")),
        ];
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
                    let _ = super::super::gr00t::reply(preset, &v, 2);
                }
            }
        }
        assert!(decoded > 100, "the mutations should still reach the reply parsers sometimes ({decoded})");
    }
}
