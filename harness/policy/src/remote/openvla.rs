//! `openvla+http://HOST:PORT`: the REST server OpenVLA and OpenVLA-OFT ship (`vla-scripts/
//! deploy.py`: FastAPI on uvicorn, `POST /act`). The body is JSON whose numpy arrays are
//! json_numpy objects `{"__numpy__": base64 bytes, "dtype": numpy descr, "shape": [...]}`; the
//! answer is the action as such an object (OpenVLA: one un-normalized 7-d action; OpenVLA-OFT: a
//! list of them, its chunk), or the JSON string `"error"` with status 200 when the model raised
//! (the traceback stays in the server's log).
//!
//! What is sent comes from the preset, mirroring each project's LIBERO client
//! (`experiments/robot/libero/run_libero_eval.py`): the image rotated 180° and resized to 224² as
//! the RLDS training data was (a JPEG round trip, then TensorFlow's lanczos3: the episode loop's
//! `tf_jpeg_lanczos3` resize), center-cropped to 90 % of its area and resized back here
//! (`center_crop`, OpenVLA's default, done by the client because its server does not), the
//! instruction, and `unnorm_key` (the suite's name, as the reference sets it). OpenVLA-OFT's server takes `full_image`, `wrist_image` and an 8-d
//! `state` and crops itself (docs/policy-servers.md has its `--policy-config`). Both binarize the
//! gripper and flip its sign: env = -sign(2v - 1) ([`Gripper::Open01SignToEnv`]).

use anyhow::{anyhow, bail, Context, Result};
use base64::Engine as _;
use serde_json::{json, Map, Value};

use super::codec::NdArray;
use super::messages::{image_array, state_vector};
use super::preset::Preset;
use super::transport::snippet;
use super::Link;
use crate::image::Image;
use crate::{ActionChunk, Observation};
use fomo_core::tf_image::center_crop;

/// The route both servers serve.
pub const ROUTE: &str = "/act";
/// The reference client's crop: `crop_scale = 0.9` of the image area (`get_vla_action`).
pub const CROP_AREA: f32 = 0.9;

/// Recognizes `openvla+http://HOST:PORT`; None when the spec is not an OpenVLA server.
pub fn parse_spec(spec: &str) -> Option<Result<String>> {
    let url = spec.strip_prefix("openvla+")?;
    let Some(hostport) = url.strip_prefix("http://").map(|h| h.trim_end_matches('/')) else {
        return Some(Err(anyhow!("OpenVLA servers speak HTTP: use openvla+http://HOST:PORT, not {spec:?}")));
    };
    if hostport.contains('/') || hostport.rsplit_once(':').and_then(|(_, port)| port.parse::<u16>().ok()).is_none() {
        return Some(Err(anyhow!("{spec:?} needs a HOST:PORT (the client posts to {ROUTE})")));
    }
    Some(Ok(format!("http://{hostport}")))
}

/// A json_numpy array object.
pub fn encode_array(a: &NdArray) -> Value {
    json!({
        "__numpy__": base64::engine::general_purpose::STANDARD.encode(&a.data),
        "dtype": a.dtype,
        "shape": a.shape,
    })
}

/// A json_numpy array object back into an [`NdArray`].
pub fn decode_array(v: &Value) -> Result<NdArray> {
    let data = v.get("__numpy__").and_then(Value::as_str).ok_or_else(|| anyhow!("not a json_numpy array: {}", brief(v)))?;
    let data = base64::engine::general_purpose::STANDARD.decode(data).context("json_numpy array data is not base64")?;
    let dtype = v.get("dtype").and_then(Value::as_str).ok_or_else(|| anyhow!("json_numpy array without a dtype"))?.to_string();
    let shape = v
        .get("shape")
        .and_then(Value::as_array)
        .ok_or_else(|| anyhow!("json_numpy array without a shape"))?
        .iter()
        .map(|d| d.as_u64().map(|d| d as usize).ok_or_else(|| anyhow!("bad json_numpy shape entry {d}")))
        .collect::<Result<Vec<_>>>()?;
    Ok(NdArray { dtype, shape, data })
}

/// The request body for one observation, laid out by the preset (keys, cameras, state).
pub fn request(preset: &Preset, obs: &Observation) -> Result<Vec<u8>> {
    let settings = preset.openvla.as_ref().expect("an OpenVLA preset has its [openvla] section");
    let mut body = Map::new();
    for (cam, key) in &preset.cameras {
        let mut image = image_array(obs, cam)?;
        if settings.center_crop {
            let img = Image::from_bytes(image.shape[0], image.shape[1], std::mem::take(&mut image.data));
            image.data = center_crop(&img, CROP_AREA).data;
        }
        body.insert(key.clone(), encode_array(&image));
    }
    if !preset.state.is_empty() {
        let state = state_vector(obs, &preset.state)?;
        body.insert(preset.state_key.clone(), encode_array(&NdArray::f64(vec![state.len()], &state)));
    }
    body.insert(preset.prompt_key.clone(), Value::from(obs.instruction.as_str()));
    if !settings.unnorm_key.is_empty() {
        body.insert("unnorm_key".into(), Value::from(settings.unnorm_key.replace("{suite}", &obs.episode.suite)));
    }
    Ok(serde_json::to_vec(&Value::Object(body))?)
}

/// The answer: one action (`[D]`), a chunk (`[T, D]`), or OFT's list of `[D]` actions, each as
/// json_numpy, or all of it double-encoded as a JSON string.
pub fn reply(preset: &Preset, body: &[u8]) -> Result<ActionChunk> {
    let v: Value = serde_json::from_slice(body).with_context(|| format!("the reply is not JSON: {}", snippet(body)))?;
    let dim = preset.action_dim;
    let rows_of = |a: &NdArray| -> Result<ActionChunk> {
        let values = a.to_f64()?;
        match a.shape.as_slice() {
            [d] if *d == dim => Ok(vec![values]),
            [_, d] if *d == dim => Ok(values.chunks_exact(dim).map(<[f64]>::to_vec).collect()),
            other => bail!("expected an action of shape [{dim}] or [T, {dim}], got {other:?}"),
        }
    };
    match &v {
        Value::String(s) if s == "error" => {
            bail!(
                "the OpenVLA server answered \"error\" (its model raised; the traceback is in the server's log: under \
                 fomo_eval.evaluate, the stderr of the Python process serving the callable)"
            )
        }
        // deploy.py's answer to a double-encoded request (`{"encoded": text}`): the json_numpy
        // text as a JSON string (each level parsed shortens it, so this ends).
        Value::String(text) => reply(preset, text.as_bytes()).context("reading the double-encoded answer"),
        Value::Object(_) => rows_of(&decode_array(&v)?),
        Value::Array(items) if items.iter().all(Value::is_number) => {
            let action: Vec<f64> = items.iter().filter_map(Value::as_f64).collect();
            if action.len() != dim {
                bail!("expected a {dim}-d action, got {}", action.len());
            }
            Ok(vec![action])
        }
        Value::Array(items) if !items.is_empty() => {
            let mut chunk = Vec::with_capacity(items.len());
            for item in items {
                chunk.extend(rows_of(&decode_array(item)?)?);
            }
            Ok(chunk)
        }
        other => bail!("expected json_numpy actions, got {}", brief(other)),
    }
}

fn brief(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 200 {
        format!("{}...", &s[..s.floor_char_boundary(200)])
    } else {
        s
    }
}

/// The OpenVLA client: one JSON request per observation, each worker on its own keep-alive
/// connection.
struct Client;

pub(super) fn start(_link: &Link, _preset: &Preset, _metadata: &rmpv::Value) -> Result<Box<dyn super::Client>> {
    Ok(Box::new(Client))
}

impl super::Client for Client {
    fn act(&self, link: &Link, preset: &Preset, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        link.act_each(batch, |slot, obs| reply(preset, &link.call_raw(slot, &request(preset, obs)?)?))
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::remote::preset::Protocol;
    use crate::EpisodeKey;

    fn obs() -> Observation {
        let img = Image::from_bytes(224, 224, (0..224 * 224 * 3).map(|i| (i % 251) as u8).collect());
        Observation {
            episode: EpisodeKey { suite: "libero_spatial".into(), task_index: 0, trial: 0, init_state_index: 0, seed: 7 },
            step: 0,
            instruction: "pick up the bowl".into(),
            images: BTreeMap::from([("agentview".to_string(), img)]),
            proprio: BTreeMap::new(),
        }
    }

    #[test]
    fn specs_parse() {
        assert_eq!(parse_spec("openvla+http://127.0.0.1:8000").unwrap().unwrap(), "http://127.0.0.1:8000");
        assert!(parse_spec("openvla+ws://x:1").unwrap().is_err());
        assert!(parse_spec("openvla+http://x").unwrap().is_err());
        assert!(parse_spec("openvla+http://x:1/act").unwrap().is_err());
        assert!(parse_spec("openpi+ws://x:1").is_none());
    }

    #[test]
    fn the_request_is_the_reference_clients_body() {
        let preset = Preset::load(Protocol::Openvla, None).unwrap();
        let body: Value = serde_json::from_slice(&request(&preset, &obs()).unwrap()).unwrap();
        let keys: Vec<&str> = body.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, ["image", "instruction", "unnorm_key"]);
        assert_eq!((body["instruction"].as_str(), body["unnorm_key"].as_str()), (Some("pick up the bowl"), Some("libero_spatial")));
        let image = decode_array(&body["image"]).unwrap();
        assert_eq!((image.dtype.as_str(), image.shape.as_slice(), image.data.len()), ("|u1", &[224, 224, 3][..], 224 * 224 * 3));
        assert_ne!(image.data, obs().images["agentview"].data, "the preset center-crops");
    }

    #[test]
    fn replies_of_both_servers_are_read() {
        let preset = Preset::load(Protocol::Openvla, None).unwrap();
        let action: Vec<f64> = (0..7).map(|i| i as f64 / 10.0).collect();
        let one = encode_array(&NdArray::f64(vec![7], &action));
        assert_eq!(reply(&preset, one.to_string().as_bytes()).unwrap(), vec![action.clone()]);
        let oft = Value::Array(vec![one.clone(), one]);
        assert_eq!(reply(&preset, oft.to_string().as_bytes()).unwrap().len(), 2);
        let err = reply(&preset, b"\"error\"").unwrap_err().to_string();
        assert!(err.contains("answered \"error\""), "{err}");
        let six = encode_array(&NdArray::f32(vec![6], &[0.0; 6]));
        assert!(reply(&preset, six.to_string().as_bytes()).unwrap_err().to_string().contains("shape [7]"));
    }

    #[test]
    fn the_crop_keeps_the_center_and_a_full_crop_is_the_identity() {
        let img = obs().images["agentview"].clone();
        assert_eq!(center_crop(&img, 1.0).data, img.data);
        let flat = Image::from_bytes(224, 224, vec![200; 224 * 224 * 3]);
        assert_eq!(center_crop(&flat, 0.9).data, flat.data, "a flat image stays flat: 200/255*255.5 truncates to 200");
        // On a ramp (value = column) the crop is the ramp over the central 94.9 % of the columns.
        let ramp = Image::from_bytes(224, 224, (0..224 * 224).flat_map(|i| [(i % 224) as u8; 3]).collect());
        let cropped = center_crop(&ramp, 0.9);
        let side = 0.9f64.sqrt();
        for x in [0usize, 50, 111, 112, 223] {
            let want = ((1.0 - side) / 2.0 * 223.0 + x as f64 * side) * 255.5 / 255.0;
            let got = f64::from(cropped.data[(100 * 224 + x) * 3]);
            assert!((got - want.floor()).abs() <= 1.0, "column {x}: {got} vs {want}");
        }
    }

    /// The golden bytes of OpenVLA's and OpenVLA-OFT's own code (tests/fixtures/peers/openvla/,
    /// written by tests/support/openvla_peer_fixture.py): one raw LIBERO observation, its
    /// renders as LIBERO gave them.
    mod golden {
        use super::*;
        use crate::remote::peer_fixtures as peers;
        use fomo_core::image::ResizeMethod;

        /// The observation the episode loop hands the client: each raw 256² render through the
        /// preset's policy view (rotated 180°, `tf_jpeg_lanczos3` to 224²), the proprio as read.
        fn observation() -> Observation {
            let raw: Value = serde_json::from_slice(&peers::bytes("openvla", "raw.json")).unwrap();
            let view = |file: &str| {
                Image::from_bytes(256, 256, peers::bytes("openvla", file)).policy_view(true, 224, 224, ResizeMethod::TfJpegLanczos3)
            };
            let proprio =
                raw["proprio_f64le"].as_object().unwrap().iter().map(|(k, v)| (k.clone(), peers::f64s(v.as_str().unwrap()))).collect();
            Observation {
                episode: crate::EpisodeKey { suite: "libero_goal".into(), task_index: 0, trial: 0, init_state_index: 0, seed: 7 },
                step: 0,
                instruction: peers::expected("openvla")["instruction"].as_str().unwrap().into(),
                images: BTreeMap::from([
                    ("agentview".to_string(), view("agentview.rgb")),
                    ("robot0_eye_in_hand".to_string(), view("wrist.rgb")),
                ]),
                proprio,
            }
        }

        /// OFT's `--policy-config`, as docs/policy-servers.md gives it (the block is read from there,
        /// so the documented configuration is the tested one).
        fn oft_preset() -> Preset {
            let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/policy-servers.md")).unwrap();
            let section = &doc[doc.find("- **OpenVLA-OFT.**").expect("the OFT bullet")..];
            let start = section.find("```toml\n").expect("its toml block") + "```toml\n".len();
            let toml: String =
                section[start..start + section[start..].find("```").unwrap()].lines().map(|l| format!("{}\n", l.trim_start())).collect();
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("oft.toml");
            std::fs::write(&path, toml).unwrap();
            Preset::load(Protocol::Openvla, Some(&path)).unwrap()
        }

        /// Our body against the peer's, value by value (JSON objects compare without their key
        /// order, which a FastAPI server cannot see); on a difference, which key and how many bytes.
        fn assert_same_body(ours: &[u8], file: &str) {
            let ours: Value = serde_json::from_slice(ours).unwrap();
            let theirs: Value = serde_json::from_slice(&peers::bytes("openvla", file)).unwrap();
            let (o, t) = (ours.as_object().unwrap(), theirs.as_object().unwrap());
            assert_eq!(o.keys().collect::<std::collections::BTreeSet<_>>(), t.keys().collect(), "{file}: keys");
            for (k, want) in t {
                if want.get("__numpy__").is_some() {
                    let (a, b) = (decode_array(&o[k]).unwrap(), decode_array(want).unwrap());
                    assert_eq!((&a.dtype, &a.shape), (&b.dtype, &b.shape), "{file}: {k}");
                    let differ = a.data.iter().zip(&b.data).filter(|(x, y)| x != y).count();
                    assert_eq!(differ, 0, "{file}: {differ} of {} bytes of {k} differ from the peer's", b.data.len());
                } else {
                    assert_eq!(&o[k], want, "{file}: {k}");
                }
            }
        }

        /// The env actions the peer's loop derives from its server's reply, float64 bits.
        fn assert_env_actions(preset: &Preset, reply_file: &str, peer: &str) {
            let mut chunk = reply(preset, &peers::bytes("openvla", reply_file)).unwrap();
            crate::actions::gripper_to_env(&mut chunk, preset.action_dim - 1, preset.gripper);
            let want: Vec<Vec<u64>> = peers::expected("openvla")[peer]["env_actions_f64le"]
                .as_array()
                .unwrap()
                .iter()
                .map(|h| peers::f64s(h.as_str().unwrap()).iter().map(|v| v.to_bits()).collect())
                .collect();
            let got: Vec<Vec<u64>> = chunk.iter().map(|a| a.iter().map(|v| v.to_bits()).collect()).collect();
            assert_eq!(got, want, "{peer}: env actions");
        }

        /// OpenVLA's LIBERO client (get_libero_image, then get_vla_action's center crop) hands its
        /// model these pixels and prompt; deploy.py, given this body, hands its model the same.
        #[test]
        fn openvla_requests_are_the_peer_clients_body() {
            let preset = Preset::load(Protocol::Openvla, None).unwrap();
            assert_same_body(&request(&preset, &observation()).unwrap(), "request_openvla.json");
        }

        /// OFT's LIBERO client (prepare_observation: both cameras and the 8-d state) and the
        /// instruction, with the documented configuration.
        #[test]
        fn oft_requests_are_the_peer_clients_body() {
            assert_same_body(&request(&oft_preset(), &observation()).unwrap(), "request_oft.json");
        }

        /// deploy.py's own answers (JSONResponse of the stand-in model's action, OFT's chunk of 8)
        /// become the env actions the peers' loops step with, bit for bit: gripper values above,
        /// below and at 0.5 (exactly 0.5 gives -0.0, no command, in both).
        #[test]
        fn replies_become_the_peer_loops_env_actions() {
            assert_env_actions(&Preset::load(Protocol::Openvla, None).unwrap(), "reply_openvla.json", "openvla");
            assert_env_actions(&Preset::load(Protocol::Openvla, None).unwrap(), "reply_openvla_encoded.json", "openvla");
            let oft = oft_preset();
            assert_eq!(oft.replan_every, 8, "OFT executes its whole chunk");
            assert_env_actions(&oft, "reply_oft.json", "oft");
        }
    }
}
