//! Typed requests and replies on top of the wire framing (docs/protocol.md).

use std::collections::BTreeMap;
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::Deserialize;
use serde_json::{json, Value};

use super::process::{WorkerError, WorkerHandle};
use super::wire::{Blob, DType, Message};
use crate::image::Image;

/// What the worker reports about a loaded task.
#[derive(Debug, Clone, Deserialize)]
pub struct TaskLoaded {
    pub task_name: String,
    pub instruction: String,
    pub n_init_states: usize,
}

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
}

pub struct LoadTask<'a> {
    /// Which package's task list `task_index` indexes.
    pub benchmark: fomo_core::suite::Benchmark,
    pub suite: &'a str,
    pub task_index: usize,
    pub cameras: &'a [String],
    pub image_size: [u32; 2],
    pub horizon: u32,
}

pub async fn load_task(w: &mut WorkerHandle, req: &LoadTask<'_>, timeout: Duration) -> Result<TaskLoaded, WorkerError> {
    let msg = Message::new("load_task")
        .with("benchmark", req.benchmark.as_str())
        .with("suite", req.suite)
        .with("task_index", req.task_index)
        .with("cameras", json!(req.cameras))
        .with("image_size", json!(req.image_size))
        .with("horizon", req.horizon);
    let reply = w.request(msg, timeout).await?;
    header(&w.id, &reply, "task_loaded")
}

pub struct Reset<'a> {
    pub init_state_index: usize,
    /// Replaces the fixed init state (`--init-states`).
    pub init_state: Option<&'a [f64]>,
    /// The native engine's parameters for the worker to apply after the init state.
    pub perturbation: Option<&'a Value>,
    pub seed: u64,
    pub render: bool,
    /// Buffer the episode in the worker for `save_demo` (`fomo-eval demos`).
    pub demo: bool,
    /// The trial and the reset schedule decide which scene the episode starts in.
    pub trial: u32,
    pub reset_schedule: crate::plan::ResetSchedule,
}

pub async fn reset(w: &mut WorkerHandle, req: &Reset<'_>, timeout: Duration) -> Result<RawObservation, WorkerError> {
    let mut msg = Message::new("reset")
        .with("init_state_index", req.init_state_index)
        .with("seed", req.seed)
        .with("render", req.render)
        .with("trial", req.trial)
        .with("reset_schedule", req.reset_schedule.as_str());
    if let Some(p) = req.perturbation {
        msg = msg.with("perturbation", p.clone());
    }
    if req.demo {
        msg = msg.with("demo", true);
    }
    if let Some(state) = req.init_state {
        msg.blobs.push(Blob::f64s("init_state", vec![state.len()], state));
    }
    let reply = w.request(msg, timeout).await?;
    parse_observation(w, reply)
}

pub async fn step(w: &mut WorkerHandle, actions: &[Vec<f64>], render: bool, timeout: Duration) -> Result<RawObservation, WorkerError> {
    let dim = actions.first().map_or(0, Vec::len);
    let flat: Vec<f64> = actions.iter().flatten().copied().collect();
    let mut msg = Message::new("step").with("render", render);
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
    let msg = Message::new("expert_step").with("max_actions", max_actions).with("render", render);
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
    let msg = Message::new("save_demo").with("path", path.to_string_lossy().as_ref()).with("key", key);
    #[derive(Deserialize)]
    struct Saved {
        samples: u64,
    }
    let reply = w.request(msg, timeout).await?;
    Ok(header::<Saved>(&w.id, &reply, "demo_saved")?.samples)
}

/// A reply's header as its typed form: every field the protocol requires must be there with its
/// type, else the reply is malformed (a worker fault).
fn header<T: DeserializeOwned>(worker: &str, reply: &Message, expected: &str) -> Result<T, WorkerError> {
    let malformed = |detail: String| WorkerError::Malformed { worker: worker.into(), reply: expected.into(), detail };
    if reply.kind() != expected {
        return Err(malformed(format!("expected `{expected}`, got `{}`", reply.kind())));
    }
    serde_json::from_value(Value::Object(reply.header.clone())).map_err(|e| malformed(e.to_string()))
}

/// The header of an `observation` reply (docs/protocol.md).
#[derive(Deserialize)]
struct ObservationHeader {
    executed: usize,
    done: bool,
    state_sha256: String,
    /// Present when the request asked for images.
    #[serde(default)]
    image_sha256: BTreeMap<String, String>,
    #[serde(default)]
    perturbation_applied: Option<Value>,
    #[serde(default)]
    expert_phase: Option<String>,
    #[serde(default)]
    env_rebuilt: Option<bool>,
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
    })
}

#[cfg(test)]
mod tests {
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
