//! Typed requests and replies on top of the wire framing (docs/protocol.md).

use std::collections::BTreeMap;
use std::time::Duration;

use serde_json::{json, Value};

use super::process::{WorkerError, WorkerHandle};
use super::wire::{Blob, DType, Message};
use crate::image::Image;

/// What the worker reports about a loaded task.
#[derive(Debug, Clone)]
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
    /// `libero` or `liberoplus`: which package's task list `task_index` indexes.
    pub benchmark: &'a str,
    pub suite: &'a str,
    pub task_index: usize,
    pub cameras: &'a [String],
    pub image_size: [u32; 2],
    pub horizon: u32,
}

pub async fn load_task(w: &mut WorkerHandle, req: &LoadTask<'_>, timeout: Duration) -> Result<TaskLoaded, WorkerError> {
    let msg = Message::new("load_task")
        .with("benchmark", req.benchmark)
        .with("suite", req.suite)
        .with("task_index", req.task_index)
        .with("cameras", json!(req.cameras))
        .with("image_size", json!(req.image_size))
        .with("horizon", req.horizon);
    let reply = w.request(msg, timeout).await?;
    let text = |k: &str| reply.header.get(k).and_then(Value::as_str).unwrap_or_default().to_string();
    Ok(TaskLoaded {
        task_name: text("task_name"),
        instruction: text("instruction"),
        n_init_states: reply.header.get("n_init_states").and_then(Value::as_u64).unwrap_or(0) as usize,
    })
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
    let reply = w.request(msg, timeout).await?;
    Ok(reply.header.get("samples").and_then(Value::as_u64).unwrap_or(0))
}

fn parse_observation(w: &WorkerHandle, reply: Message) -> Result<RawObservation, WorkerError> {
    let bad = |detail: String| WorkerError::Socket { worker: w.id.clone(), detail };
    if reply.kind() != "observation" {
        return Err(bad(format!("expected an observation, got `{}`", reply.kind())));
    }
    let h = &reply.header;
    let image_sha256: BTreeMap<String, String> = h
        .get("image_sha256")
        .and_then(Value::as_object)
        .map(|m| m.iter().map(|(k, v)| (k.clone(), v.as_str().unwrap_or_default().to_string())).collect())
        .unwrap_or_default();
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
        executed: h.get("executed").and_then(Value::as_u64).unwrap_or(0) as usize,
        done: h.get("done").and_then(Value::as_bool).unwrap_or(false),
        images,
        image_sha256,
        state_sha256: h.get("state_sha256").and_then(Value::as_str).unwrap_or_default().to_string(),
        proprio,
        perturbation_applied: h.get("perturbation_applied").filter(|v| !v.is_null()).cloned(),
        expert_phase: h.get("expert_phase").and_then(Value::as_str).map(str::to_string),
        env_rebuilt: h.get("env_rebuilt").and_then(Value::as_bool),
    })
}
