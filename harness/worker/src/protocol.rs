//! Typed requests and replies on top of the wire framing (docs/protocol.md).

use std::collections::BTreeMap;
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde_json::Value;

use super::messages::{Corrupt, Corrupted, DemoSaved, ExpertStep, ObservationHeader, Request, SaveDemo, Step};
pub use super::messages::{LiberoplusInstance, LiberoproInstance, LoadTask, Reset, TaskLoaded};
use super::process::{WorkerError, WorkerHandle};
use super::wire::{Blob, DType, Message};
use crate::image::Image;

/// One observation as the worker sends it: raw renders (OpenGL origin) and proprioception.
#[derive(Debug, Clone)]
pub struct RawObservation {
    pub executed: usize,
    pub done: bool,
    pub images: BTreeMap<String, Image>,
    pub image_sha256: BTreeMap<String, String>,
    pub state_sha256: String,
    pub proprio: BTreeMap<String, Vec<f64>>,
    /// `reset` with a perturbation: what the worker did (objects moved, camera pose, ...).
    pub perturbation_applied: Option<Value>,
    /// `expert_step`: the expert's phase after the last executed action (docs/expert.md).
    pub expert_phase: Option<String>,
    /// `reset`: whether the worker built a new env for this episode (else it reset the one it had).
    pub env_rebuilt: Option<bool>,
    /// `reset` with `drawn_scene`: how far the drawn scene is from the nearest official init state.
    pub drawn_scene: Option<fomo_core::journal::DrawnScene>,
    /// CPU seconds the worker process spent on this episode so far (from its reset).
    pub episode_cpu_s: Option<f64>,
    /// The episode's goal facts so far (fomo_core::failure).
    pub goal_facts: Option<fomo_core::failure::GoalFacts>,
}

pub async fn load_task(w: &mut WorkerHandle, req: &LoadTask, timeout: Duration) -> Result<TaskLoaded, WorkerError> {
    let reply = w.request(req.message(), timeout).await?;
    header(&w.id, &reply, "task_loaded")
}

/// `init_state` replaces the fixed init state (`--init-states`): sent as a blob.
pub async fn reset(
    w: &mut WorkerHandle,
    req: &Reset,
    init_state: Option<&[f64]>,
    timeout: Duration,
) -> Result<RawObservation, WorkerError> {
    let mut msg = req.message();
    if let Some(state) = init_state {
        msg.blobs.push(Blob::f64s("init_state", vec![state.len()], state));
    }
    let reply = w.request(msg, timeout).await?;
    parse_observation(w, reply)
}

pub async fn step(w: &mut WorkerHandle, actions: &[Vec<f64>], render: bool, timeout: Duration) -> Result<RawObservation, WorkerError> {
    let dim = actions.first().map_or(0, Vec::len);
    let flat: Vec<f64> = actions.iter().flatten().copied().collect();
    let mut msg = Step { render }.message();
    msg.blobs.push(Blob::f64s("actions", vec![actions.len(), dim], &flat));
    let reply = w.request(msg, timeout).await?;
    parse_observation(w, reply)
}

/// Lets the worker's privileged expert choose and execute up to `max_actions` actions; returns the
/// observation and the actions it executed (one row per executed step).
pub async fn expert_step(
    w: &mut WorkerHandle,
    max_actions: usize,
    render: bool,
    timeout: Duration,
) -> Result<(RawObservation, Vec<Vec<f64>>), WorkerError> {
    let msg = ExpertStep { max_actions, render }.message();
    let reply = w.request(msg, timeout).await?;
    let mut obs = parse_observation(w, reply)?;
    let flat = obs.proprio.remove("expert_actions").unwrap_or_default();
    let rows: Vec<Vec<f64>> = flat.chunks(7).map(<[f64]>::to_vec).collect();
    if rows.len() != obs.executed || flat.len() % 7 != 0 {
        return Err(WorkerError::Socket {
            worker: w.id.clone(),
            detail: format!("expert_step executed {} actions but returned {} values", obs.executed, flat.len()),
        });
    }
    Ok((obs, rows))
}

/// Writes the episode buffered since a `reset` with `demo` to a part file; returns its samples.
pub async fn save_demo(w: &mut WorkerHandle, path: &std::path::Path, key: &str, timeout: Duration) -> Result<u64, WorkerError> {
    let msg = SaveDemo { path: path.to_string_lossy().into_owned(), key: key.into() }.message();
    let reply = w.request(msg, timeout).await?;
    Ok(header::<DemoSaved>(&w.id, &reply, "demo_saved")?.samples)
}

/// `image` corrupted by LIBERO-Plus' sensor noise `noise` with numpy seeded `seed` (upstream's
/// function, in the worker: fomo_core::perturb::sensor). The reply must hold an image of the same
/// shape, else it is malformed.
pub async fn corrupt(w: &mut WorkerHandle, noise: u32, seed: u32, image: &Image, timeout: Duration) -> Result<Image, WorkerError> {
    let mut msg = Corrupt { noise, seed }.message();
    msg.blobs.push(Blob::u8s("image", vec![image.height, image.width, 3], &image.data));
    let reply = w.request(msg, timeout).await?;
    header::<Corrupted>(&w.id, &reply, "corrupted")?;
    let bad = |detail: String| WorkerError::Malformed { worker: w.id.clone(), reply: "corrupted".into(), detail };
    match reply.blobs.iter().find(|b| b.name == "image") {
        Some(b) if b.dtype == DType::Uint8 && b.shape == [image.height, image.width, 3] => {
            Ok(Image::from_bytes(image.height, image.width, b.data.to_vec()))
        }
        Some(b) => Err(bad(format!("image {:?} {:?} for a {}x{} request", b.dtype, b.shape, image.height, image.width))),
        None => Err(bad("no `image` blob".into())),
    }
}

/// A reply's header as its typed form: every field the protocol requires must be there with its
/// type, else the reply is malformed (a worker fault).
pub(crate) fn header<T: DeserializeOwned>(worker: &str, reply: &Message, expected: &str) -> Result<T, WorkerError> {
    let malformed = |detail: String| WorkerError::Malformed { worker: worker.into(), reply: expected.into(), detail };
    if reply.kind() != expected {
        return Err(malformed(format!("expected `{expected}`, got `{}`", reply.kind())));
    }
    serde_json::from_value(Value::Object(reply.header.clone())).map_err(|e| malformed(e.to_string()))
}

fn parse_observation(w: &WorkerHandle, reply: Message) -> Result<RawObservation, WorkerError> {
    observation(&w.id, reply)
}

fn observation(worker: &str, reply: Message) -> Result<RawObservation, WorkerError> {
    let h: ObservationHeader = header(worker, &reply, "observation")?;
    let bad = |detail: String| WorkerError::Malformed { worker: worker.into(), reply: "observation".into(), detail };
    let mut images = BTreeMap::new();
    let mut proprio = BTreeMap::new();
    for blob in reply.blobs {
        match (blob.dtype, blob.shape.as_slice()) {
            (DType::Uint8, [hgt, wid, 3]) => {
                images.insert(blob.name.clone(), Image::from_bytes(*hgt, *wid, blob.data.to_vec()));
            }
            (DType::Float64 | DType::Float32, _) => {
                let values = blob.to_f64s().map_err(|e| bad(e.to_string()))?;
                proprio.insert(blob.name.clone(), values);
            }
            (dtype, shape) => return Err(bad(format!("unexpected blob {} {:?} {:?}", blob.name, dtype, shape))),
        }
    }
    Ok(RawObservation {
        executed: h.executed,
        done: h.done,
        images,
        image_sha256: h.image_sha256,
        state_sha256: h.state_sha256,
        proprio,
        perturbation_applied: h.perturbation_applied.filter(|v| !v.is_null()),
        expert_phase: h.expert_phase,
        env_rebuilt: h.env_rebuilt,
        drawn_scene: h.drawn_scene,
        episode_cpu_s: h.episode_cpu_s,
        goal_facts: h.goal_facts,
    })
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    fn reply(fields: Value) -> Message {
        let mut m = Message::new("observation");
        for (k, v) in fields.as_object().unwrap() {
            m = m.with(k, v.clone());
        }
        m
    }

    #[test]
    fn an_observation_missing_a_required_field_is_a_worker_fault_not_an_outcome() {
        let full = json!({"executed": 8, "done": false, "state_sha256": "ab", "image_sha256": {}});
        let obs = observation("w0", reply(full.clone())).unwrap();
        assert_eq!((obs.executed, obs.done, obs.state_sha256.as_str()), (8, false, "ab"));
        for key in ["executed", "done", "state_sha256"] {
            let mut v = full.clone();
            v.as_object_mut().unwrap().remove(key);
            let e = observation("w0", reply(v)).unwrap_err();
            assert!(e.is_worker_fault(), "{e}");
            assert!(e.to_string().contains(key), "{e}");
        }
        let mut v = full.clone();
        v["executed"] = json!("8");
        assert!(matches!(observation("w0", reply(v)), Err(WorkerError::Malformed { .. })));
        let e = header::<TaskLoaded>("w1", &Message::new("observation"), "task_loaded").unwrap_err();
        assert!(e.is_worker_fault() && e.to_string().contains("expected `task_loaded`"), "{e}");
    }
}
