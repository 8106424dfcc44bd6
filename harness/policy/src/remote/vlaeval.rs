//! `vlaeval+ws://HOST:PORT`: a client for the model servers of allenai's vla-eval (PyPI `vla-eval`,
//! wire protocol 1, `vla_eval/protocol/` and `vla_eval/model_servers/serve.py`), which serve some
//! twenty model families through one base class.
//!
//! The wire: one websocket per session; every message is a msgpack map `{type, payload, seq,
//! timestamp}`; numpy arrays are maps `{"__ndarray__": true, data, dtype, shape}` and images
//! `{"__image__": true, format: png|jpeg, data, shape}` (string keys) or, in its "raw" image
//! format, plain arrays. The client
//! speaks first: HELLO, answered by the server's HELLO with its `observation_params` (what it wants
//! the benchmark to send), `action_spec` and `observation_spec` (the conventions it produces and
//! consumes). Then per episode: EPISODE_START `{task}`, one OBSERVATION per env step, each
//! answered by one ACTION `{actions}` (a server-side chunk buffer hands out one action per reply)
//! or an ERROR `{error}`, and EPISODE_END `{metrics, steps, elapsed_sec}`.
//!
//! What fomo-eval sends is what vla-eval's own LIBERO benchmark sends (`benchmarks/libero/
//! benchmark.py::make_obs`): `images` {agentview, wrist} rendered at 256², flipped upright, never
//! resized; `task_description`; with `send_state` the 8-d `states` [eef pos, eef axis-angle as
//! vla-eval computes it (float32, antipodal flip unless `quat_no_antipodal`), gripper qpos]. Its
//! gripper rule too (< 0 open, else close). Images travel raw (vla-eval's "raw" image format):
//! lossless and no PNG encoding on the hot path. Conventions fomo-eval cannot satisfy are refused
//! when connecting, before any episode, in one line ([`settle`]).
//!
//! A session is one websocket bound to one episode at a time (the server keys its chunk buffer by
//! session). Up to `--workers` sessions run side by side; [`Policy::episode_end`] frees one.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, Result};
use rmpv::Value;
use serde::Serialize;
use tungstenite::Message;

use super::codec::{self, get, str_map, NdArray};
use super::transport::{self, CallError, Timeouts};
use crate::actions::Gripper;
use crate::{ActionChunk, EpisodeEnd, EpisodeKey, Observation, Policy, PolicySpec};

/// The vla-eval wire protocol version this client speaks (`vla_eval.protocol.messages.PROTOCOL_VERSION`).
pub const PROTOCOL_VERSION: u64 = 1;
/// vla-eval's LIBERO render size (`LIBERO_ENV_RESOLUTION`); its benchmark never resizes.
const IMAGE_SIZE: u32 = 256;
/// fomo-eval camera -> the `images` key vla-eval's LIBERO benchmark uses.
const AGENTVIEW: (&str, &str) = ("agentview", "agentview");
const WRIST: (&str, &str) = ("robot0_eye_in_hand", "wrist");

/// Recognizes `vlaeval+ws://HOST:PORT`; None when the spec is not a vla-eval server.
pub fn parse_spec(spec: &str) -> Option<Result<String>> {
    let url = spec.strip_prefix("vlaeval+")?;
    let Some(hostport) = url.strip_prefix("ws://").map(|h| h.trim_end_matches('/')) else {
        return Some(Err(anyhow!("vla-eval servers speak websocket: use vlaeval+ws://HOST:PORT, not {spec:?}")));
    };
    if hostport.rsplit_once(':').and_then(|(_, port)| port.parse::<u16>().ok()).is_none() {
        return Some(Err(anyhow!("{spec:?} needs a HOST:PORT")));
    }
    Some(Ok(format!("ws://{hostport}")))
}

/// What the server's HELLO settled, before any episode; recorded in run.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Conventions {
    /// (fomo-eval camera, vla-eval image key), in the order they are sent.
    pub cameras: Vec<(String, String)>,
    pub send_state: bool,
    /// vla-eval's `quat_no_antipodal`: robosuite's axis-angle formula instead of vla-eval's.
    pub quat_no_antipodal: bool,
    /// How the server's gripper value becomes the env's (-1 open, +1 close).
    pub gripper: Gripper,
    /// `observation_params` that configure vla-eval's benchmark loop, not the observation (seed,
    /// max_steps, ...): fomo-eval keeps its own protocol and only records them.
    pub ignored_params: BTreeMap<String, String>,
}

/// Reads the server's HELLO payload: what to send and how to read the answers, or one line saying
/// which convention fomo-eval cannot satisfy.
pub fn settle(hello: &Value) -> Result<Conventions> {
    if let Some(v) = get(hello, "protocol_version").and_then(Value::as_u64) {
        if v != PROTOCOL_VERSION {
            bail!("the vla-eval server speaks protocol {v}; fomo-eval speaks {PROTOCOL_VERSION}");
        }
    }
    let mut wrist = false;
    let mut send_state = false;
    let mut quat_no_antipodal = false;
    let mut ignored_params = BTreeMap::new();
    if let Some(params) = get(hello, "observation_params").and_then(Value::as_map) {
        for (k, v) in params {
            let key = k.as_str().unwrap_or_default();
            let flag = || v.as_bool().ok_or_else(|| anyhow!("the vla-eval server's observation_params.{key} is {v}, not a boolean"));
            match key {
                "send_wrist_image" => wrist = flag()?,
                "send_state" => send_state = flag()?,
                "quat_no_antipodal" => quat_no_antipodal = flag()?,
                "absolute_action" if v.as_bool() == Some(true) => {
                    bail!("the vla-eval server wants absolute actions (observation_params.absolute_action); fomo-eval's LIBERO env takes delta actions")
                }
                _ => {
                    ignored_params.insert(key.to_string(), v.to_string());
                }
            }
        }
    }
    let mut gripper = Gripper::SignToEnv;
    if let Some(spec) = get(hello, "action_spec").and_then(Value::as_map) {
        let mut width = 0;
        for (k, v) in spec {
            let key = k.as_str().unwrap_or_default();
            let format = get(v, "format").and_then(Value::as_str).unwrap_or_default();
            let dims = get(v, "dims").and_then(Value::as_u64).unwrap_or(0);
            let refuse =
                |want: &str| anyhow!("the vla-eval server's action {key} is {format:?} ({dims}-d); fomo-eval's LIBERO env needs {want}");
            match key {
                "position" if format == "delta_xyz" && dims == 3 => width += 3,
                "position" => return Err(refuse("delta_xyz (3-d)")),
                "rotation" if format == "axis_angle" && dims == 3 => width += 3,
                "rotation" => return Err(refuse("axis_angle (3-d)")),
                "gripper" => {
                    width += 1;
                    gripper = match format {
                        "binary_close_positive" => Gripper::SignToEnv,
                        "binary_close_negative" => Gripper::NegatedSignToEnv,
                        "binary_close_01" => Gripper::Close01ToEnv,
                        _ => return Err(refuse("binary_close_positive, binary_close_negative or binary_close_01")),
                    }
                }
                // vla-eval's `RAW` spec: the model's 7-d action as it is (pi0-style servers).
                "actions" | "raw" if format == "raw" => width = 7,
                _ => bail!("the vla-eval server's action component {key:?} ({format:?}) is not one fomo-eval's LIBERO env takes"),
            }
        }
        if width != 7 {
            bail!("the vla-eval server's action_spec adds up to {width} values; fomo-eval's LIBERO env takes 7 (position 3, rotation 3, gripper 1)");
        }
    }
    if let Some(spec) = get(hello, "observation_spec").and_then(Value::as_map) {
        for (k, v) in spec {
            let key = k.as_str().unwrap_or_default();
            let format = get(v, "format").and_then(Value::as_str).unwrap_or_default();
            match format {
                "rgb_hwc_uint8" => wrist |= key.contains("wrist"),
                "language" | "raw" => {}
                "eef_pos3_axisangle3_gripper2" => send_state = true,
                _ => bail!(
                    "the vla-eval server wants observation {key:?} as {format:?}; fomo-eval sends vla-eval's LIBERO observation (RGB images, language, the 8-d eef_pos3_axisangle3_gripper2 state)"
                ),
            }
        }
    }
    let mut cameras = vec![(AGENTVIEW.0.to_string(), AGENTVIEW.1.to_string())];
    if wrist {
        cameras.push((WRIST.0.to_string(), WRIST.1.to_string()));
    }
    Ok(Conventions { cameras, send_state, quat_no_antipodal, gripper, ignored_params })
}

/// The 8-d state of vla-eval's LIBERO benchmark (`_proprio_state`): eef position, axis-angle
/// computed as vla-eval computes it (then rounded to float32), gripper finger positions.
pub fn state(obs: &Observation, quat_no_antipodal: bool) -> Result<Vec<f64>> {
    let field = |k: &str| obs.proprio.get(k).ok_or_else(|| anyhow!("the observation lacks {k}"));
    let q = field("robot0_eef_quat")?;
    if q.len() != 4 {
        bail!("robot0_eef_quat has {} values, not 4", q.len());
    }
    let mut out = field("robot0_eef_pos")?.clone();
    out.extend(axis_angle(q, quat_no_antipodal).iter().map(|&v| f64::from(v)));
    out.extend(field("robot0_gripper_qpos")?);
    Ok(out)
}

/// `vla_eval.rotation.quat_to_axisangle` (default) or the benchmark's `_quat_to_axisangle_robosuite`,
/// operation for operation, so the float32 result is bit-identical.
fn axis_angle(q: &[f64], quat_no_antipodal: bool) -> [f32; 3] {
    let aa = if quat_no_antipodal {
        let w = q[3].clamp(-1.0, 1.0);
        let den = (1.0 - w * w).sqrt();
        if den == 0.0 {
            return [0.0; 3];
        }
        let angle = w.acos();
        [q[0] * 2.0 * angle / den, q[1] * 2.0 * angle / den, q[2] * 2.0 * angle / den]
    } else {
        let s = if q[3] < 0.0 { -1.0 } else { 1.0 };
        let q = [q[0] * s, q[1] * s, q[2] * s, q[3] * s];
        let w = q[3].clamp(-1.0, 1.0);
        let sin_half = (1.0 - w * w).sqrt();
        if sin_half < 1e-8 {
            return [0.0; 3];
        }
        let angle = 2.0 * w.acos();
        [q[0] / sin_half * angle, q[1] / sin_half * angle, q[2] / sin_half * angle]
    };
    aa.map(|v| v as f32)
}

// -- the wire ---------------------------------------------------------------------------------

fn envelope(kind: &str, payload: Value, seq: u64, timestamp: f64) -> Value {
    str_map(vec![("type", Value::from(kind)), ("payload", payload), ("seq", Value::from(seq)), ("timestamp", Value::F64(timestamp))])
}

fn ndarray(a: NdArray) -> Value {
    str_map(vec![
        ("__ndarray__", Value::Boolean(true)),
        ("data", Value::Binary(a.data)),
        ("dtype", Value::from(a.dtype.as_str())),
        ("shape", Value::Array(a.shape.iter().map(|&d| Value::from(d as u64)).collect())),
    ])
}

/// The OBSERVATION payload, laid out as vla-eval's LIBERO `make_obs` (without `controller_states`,
/// which only X-VLA reads).
pub fn observation_payload(c: &Conventions, obs: &Observation) -> Result<Value> {
    let mut images = Vec::new();
    for (cam, key) in &c.cameras {
        let img = obs.images.get(cam).ok_or_else(|| anyhow!("no {cam} image in the observation"))?;
        // vla-eval's "raw" image format is its plain array encoding (`numpy_codec.encode_ndarray`).
        images.push((key.as_str(), ndarray(NdArray::u8(vec![img.height, img.width, 3], img.data.clone()))));
    }
    let mut entries = vec![("images", str_map(images)), ("task_description", Value::from(obs.instruction.as_str()))];
    if c.send_state {
        let s = state(obs, c.quat_no_antipodal)?;
        entries.push(("states", ndarray(NdArray::f64(vec![s.len()], &s))));
    }
    Ok(str_map(entries))
}

/// EPISODE_START's `task`, with the keys vla-eval's LIBERO tasks carry.
pub fn episode_start_payload(obs: &Observation) -> Value {
    let k = &obs.episode;
    let task = str_map(vec![
        ("name", Value::from(obs.instruction.as_str())),
        ("suite", Value::from(k.suite.as_str())),
        ("task_id", Value::from(k.task_index as u64)),
        ("episode_idx", Value::from(k.init_state_index as u64)),
    ]);
    str_map(vec![("task", task)])
}

pub fn episode_end_payload(end: &EpisodeEnd) -> Value {
    let elapsed = (end.wall_s * 1000.0).round() / 1000.0;
    str_map(vec![
        ("metrics", str_map(vec![("success", Value::Boolean(end.success))])),
        ("steps", Value::from(end.steps as u64)),
        ("elapsed_sec", Value::F64(elapsed)),
    ])
}

/// An ACTION's `actions`: one 7-d action (a server-side chunk hands out one per reply) or, from a
/// server without a chunk buffer, a [T, 7] chunk.
pub fn reply_actions(payload: &Value) -> Result<ActionChunk> {
    let v = get(payload, "actions")
        .or_else(|| get(payload, "action"))
        .ok_or_else(|| anyhow!("ACTION without `actions`: {}", codec::describe(payload)))?;
    let (shape, values) = if get(v, "__ndarray__").is_some() {
        let a = codec::openpi::decode_array(v)?;
        (a.shape.clone(), a.to_f64()?)
    } else {
        let flat: Option<Vec<f64>> = v.as_array().map(|a| a.iter().map(Value::as_f64).collect()).unwrap_or(None);
        let flat = flat.ok_or_else(|| anyhow!("ACTION `actions` is neither an array nor a list of numbers: {}", codec::describe(v)))?;
        (vec![flat.len()], flat)
    };
    match shape.as_slice() {
        [7] => Ok(vec![values]),
        [_, 7] => Ok(values.chunks_exact(7).map(<[f64]>::to_vec).collect()),
        other => bail!("ACTION `actions` has shape {other:?}; fomo-eval's LIBERO env takes 7-d actions"),
    }
}

fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

struct Reply {
    kind: String,
    payload: Value,
    seq: u64,
}

/// One websocket session, HELLO done.
struct Session {
    socket: transport::Socket,
    /// `--request-timeout`: each message sent starts a request that its reply must end within it.
    request_timeout: Duration,
    seq: u64,
    /// The episode this session serves (EPISODE_START sent, EPISODE_END not yet).
    episode: Option<EpisodeKey>,
}

impl Session {
    fn open(url: &str, t: &Timeouts) -> Result<(Session, Value), CallError> {
        let socket = transport::open_websocket(url, None, t)?;
        let mut s = Session { socket, request_timeout: t.request, seq: 0, episode: None };
        let hello = str_map(vec![
            ("harness_version", Value::from(concat!("fomo-eval ", env!("CARGO_PKG_VERSION")))),
            ("protocol_version", Value::from(PROTOCOL_VERSION)),
        ]);
        let seq = s.send("hello", hello)?;
        let reply = s.recv(t.request)?;
        if reply.kind != "hello" || reply.seq != seq {
            return Err(CallError::Server(format!("expected the server's HELLO, got {} (seq {})", reply.kind, reply.seq)));
        }
        Ok((s, reply.payload))
    }

    fn send(&mut self, kind: &str, payload: Value) -> Result<u64, CallError> {
        self.seq += 1;
        let bytes = codec::encode(&envelope(kind, payload, self.seq, now()));
        transport::start_request(&mut self.socket, self.request_timeout);
        self.socket.send(Message::Binary(bytes.into())).map_err(|e| transport::io_error(e, self.request_timeout))?;
        Ok(self.seq)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Reply, CallError> {
        loop {
            match self.socket.read().map_err(|e| transport::io_error(e, timeout))? {
                Message::Binary(b) => {
                    let v = codec::decode(&b).map_err(|e| CallError::Server(format!("unreadable message: {e:#}")))?;
                    let field =
                        |k: &str| get(&v, k).ok_or_else(|| CallError::Server(format!("a message without `{k}`: {}", codec::describe(&v))));
                    let kind = field("type")?.as_str().unwrap_or_default().to_string();
                    let seq = field("seq")?.as_u64().unwrap_or(0);
                    return Ok(Reply { kind, payload: field("payload")?.clone(), seq });
                }
                Message::Close(frame) => {
                    let why = frame.map(|f| format!("code {}: {}", u16::from(f.code), f.reason)).unwrap_or_else(|| "no reason".into());
                    return Err(CallError::Connection(format!("server closed the connection ({why})")));
                }
                Message::Text(t) => return Err(CallError::Server(format!("unexpected text frame: {t}"))),
                Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => continue,
            }
        }
    }

    /// One OBSERVATION and its ACTION (an ERROR, also one left by a failed EPISODE_START, is the
    /// server's error for this request).
    fn act(&mut self, payload: Value, timeout: Duration) -> Result<ActionChunk, CallError> {
        let seq = self.send("observation", payload)?;
        loop {
            let reply = self.recv(timeout)?;
            return match reply.kind.as_str() {
                "error" => {
                    Err(CallError::Server(get(&reply.payload, "error").and_then(Value::as_str).unwrap_or("(no message)").to_string()))
                }
                "action" if reply.seq == seq => reply_actions(&reply.payload).map_err(|e| CallError::Server(format!("{e:#}"))),
                // A second ACTION for an earlier observation (a duplicated reply) is stale: skipped,
                // within this request's deadline.
                "action" if reply.seq < seq => continue,
                // Anything else means the session is out of step with the server: not an answer to
                // this request, and no later one can trust it either, so it is dropped.
                other => Err(CallError::Connection(format!("expected the ACTION for observation {seq}, got {other} {}", reply.seq))),
            };
        }
    }
}

struct Slots {
    by_episode: HashMap<EpisodeKey, usize>,
    free: Vec<usize>,
}

pub struct VlaEvalPolicy {
    spec: PolicySpec,
    url: String,
    timeouts: Timeouts,
    conventions: Conventions,
    server_hello: String,
    sessions: Vec<Mutex<Option<Session>>>,
    slots: Mutex<Slots>,
}

impl VlaEvalPolicy {
    /// Connects once and settles the conventions, so a wrong address or an unusable server fails the
    /// run before any episode.
    pub fn connect(spec: &str, url: String, workers: usize, timeouts: Timeouts) -> Result<Self> {
        let (first, hello) = Session::open(&url, &timeouts).map_err(|e| anyhow!("{e}"))?;
        let conventions = settle(&hello)?;
        let n = workers.max(1);
        let sessions: Vec<Mutex<Option<Session>>> = (0..n).map(|_| Mutex::new(None)).collect();
        *sessions[0].lock().unwrap() = Some(first);
        let policy_spec = PolicySpec {
            name: spec.to_string(),
            cameras: conventions.cameras.iter().map(|(cam, _)| cam.clone()).collect(),
            image_size: [IMAGE_SIZE, IMAGE_SIZE],
            // One action per reply: the server keeps the chunk (docs/policy-servers.md).
            chunk_len: 1,
            action_dim: 7,
            max_batch: n,
            resize: None,
            training_data: Vec::new(),
            training_scenes: Vec::new(),
            runs_in_worker: false,
        };
        let slots = Slots { by_episode: HashMap::new(), free: (0..n).rev().collect() };
        Ok(VlaEvalPolicy {
            spec: policy_spec,
            url,
            timeouts,
            conventions,
            server_hello: hello.to_string(),
            sessions,
            slots: Mutex::new(slots),
        })
    }

    pub fn conventions(&self) -> &Conventions {
        &self.conventions
    }

    fn slot_for(&self, episode: &EpisodeKey) -> Result<usize> {
        let mut s = self.slots.lock().unwrap();
        if let Some(&i) = s.by_episode.get(episode) {
            return Ok(i);
        }
        let i = s.free.pop().ok_or_else(|| anyhow!("more episodes in flight than vla-eval sessions ({})", self.sessions.len()))?;
        s.by_episode.insert(episode.clone(), i);
        Ok(i)
    }

    fn act_one(&self, obs: &Observation) -> Result<ActionChunk> {
        let slot = self.slot_for(&obs.episode)?;
        // Built once per step (two 256² images); rebuilt only for a retry on a fresh session.
        let mut payload = Some(observation_payload(&self.conventions, obs)?);
        let mut guard = self.sessions[slot].lock().unwrap();
        for attempt in 0..2 {
            if guard.is_none() {
                let (session, hello) = Session::open(&self.url, &self.timeouts).map_err(|e| anyhow!("{e}"))?;
                if settle(&hello)? != self.conventions {
                    bail!("the vla-eval server at {} now announces other conventions than when the run started", self.url);
                }
                *guard = Some(session);
            }
            let session = guard.as_mut().expect("opened above");
            let result = (|| {
                if session.episode.as_ref() != Some(&obs.episode) {
                    if obs.step != 0 {
                        // The server's per-session state (its chunk buffer) is gone with the old connection.
                        return Err(CallError::Server(format!(
                            "the vla-eval session of this episode was lost at step {}; the server's episode state cannot be restored",
                            obs.step
                        )));
                    }
                    session.send("episode_start", episode_start_payload(obs))?;
                    session.episode = Some(obs.episode.clone());
                }
                let p = match payload.take() {
                    Some(p) => p,
                    None => observation_payload(&self.conventions, obs).map_err(|e| CallError::Server(format!("{e:#}")))?,
                };
                session.act(p, self.timeouts.request)
            })();
            match result {
                Ok(mut chunk) => {
                    // Checked before the gripper rule, which would turn a NaN into a command.
                    if chunk.iter().flatten().any(|v| !v.is_finite()) {
                        bail!("the vla-eval server answered non-finite actions");
                    }
                    crate::actions::gripper_to_env(&mut chunk, 6, self.conventions.gripper);
                    return Ok(chunk);
                }
                Err(e) => {
                    // A broken or timed-out session is in an unknown state: the next use starts afresh.
                    if !matches!(e, CallError::Server(_)) {
                        *guard = None;
                    }
                    // A connection found dead at an episode's first step (the server restarted between
                    // episodes) is reopened once; later in an episode it cannot be.
                    if !(e.retryable() && obs.step == 0 && attempt == 0) {
                        return Err(anyhow!("{e}"));
                    }
                }
            }
        }
        unreachable!("the loop returns on its second attempt")
    }
}

impl Policy for VlaEvalPolicy {
    fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        // One thread per observation: each session waits on its own server reply, so the server can
        // batch across sessions (PredictModelServer's max_batch_size).
        std::thread::scope(|scope| {
            let handles: Vec<_> = batch.iter().map(|obs| scope.spawn(move || self.act_one(obs))).collect();
            handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow!("vla-eval client thread panicked")))).collect()
        })
    }

    fn episode_end(&self, episode: &EpisodeKey, end: &EpisodeEnd) {
        let slot = {
            let mut s = self.slots.lock().unwrap();
            let Some(i) = s.by_episode.remove(episode) else { return };
            s.free.push(i);
            i
        };
        let mut guard = self.sessions[slot].lock().unwrap();
        if let Some(session) = guard.as_mut().filter(|s| s.episode.as_ref() == Some(episode)) {
            session.episode = None;
            if session.send("episode_end", episode_end_payload(end)).is_err() {
                *guard = None;
            }
        }
    }

    fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "server": self.url,
            "protocol": "vla-eval",
            "protocol_version": PROTOCOL_VERSION,
            "conventions": self.conventions,
            "server_hello": self.server_hello,
            "sessions": self.sessions.len(),
            "image_format": "raw",
            "connect_timeout_s": self.timeouts.connect.as_secs_f64(),
            "request_timeout_s": self.timeouts.request.as_secs_f64(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::remote::peer_fixtures as peers;
    use std::collections::BTreeMap;

    fn observation() -> Observation {
        let expected = peers::expected("vlaeval");
        let quat: Vec<f64> = serde_json::from_value(expected["eef_quat"].clone()).unwrap();
        let images = BTreeMap::from([("agentview".to_string(), peers::agentview(0)), ("robot0_eye_in_hand".to_string(), peers::wrist(0))]);
        let proprio = BTreeMap::from([
            ("robot0_eef_pos".to_string(), vec![-0.1, 0.02, 1.15]),
            ("robot0_eef_quat".to_string(), quat),
            ("robot0_gripper_qpos".to_string(), vec![0.039, -0.038]),
        ]);
        Observation {
            episode: EpisodeKey { suite: "libero_goal".into(), task_index: 3, trial: 0, init_state_index: 2, seed: 7 },
            step: 0,
            instruction: "put the bowl on the plate".into(),
            images,
            proprio,
        }
    }

    fn conventions(state: bool) -> Conventions {
        let hello = str_map(vec![(
            "observation_params",
            str_map(vec![("send_wrist_image", Value::Boolean(true)), ("send_state", Value::Boolean(state))]),
        )]);
        settle(&hello).unwrap()
    }

    #[test]
    fn messages_are_byte_identical_to_vla_evals_own_codec() {
        let obs = observation();
        let at = |kind, payload, seq| codec::encode(&envelope(kind, payload, seq, 1.5));
        let payload = observation_payload(&conventions(true), &obs).unwrap();
        let (ours, theirs) = (at("observation", payload, 3), peers::bytes("vlaeval", "observation.msgpack"));
        if let Some(i) = (0..ours.len().min(theirs.len())).find(|&i| ours[i] != theirs[i]).or((ours.len() != theirs.len()).then_some(0)) {
            let at = |b: &[u8]| b[i.saturating_sub(8)..(i + 24).min(b.len())].to_vec();
            panic!(
                "observation bytes differ at {i} (lengths {} / {}): ours {:?}, vla-eval's {:?}",
                ours.len(),
                theirs.len(),
                at(&ours),
                at(&theirs)
            );
        }
        assert_eq!(at("episode_start", episode_start_payload(&obs), 2), peers::bytes("vlaeval", "episode_start.msgpack"));
        let end = EpisodeEnd { success: true, steps: 41, wall_s: 2.2504 };
        assert_eq!(at("episode_end", episode_end_payload(&end), 4), peers::bytes("vlaeval", "episode_end.msgpack"));
        let hello = str_map(vec![("harness_version", Value::from("fomo-eval 0.1.0")), ("protocol_version", Value::from(1u64))]);
        assert_eq!(at("hello", hello, 1), peers::bytes("vlaeval", "hello.msgpack"));
    }

    #[test]
    fn the_state_matches_vla_evals_axis_angle_both_ways() {
        let expected = peers::expected("vlaeval");
        let want = |k: &str| serde_json::from_value::<Vec<f64>>(expected[k].clone()).unwrap();
        let obs = observation();
        assert_eq!(state(&obs, false).unwrap(), want("states"));
        assert_eq!(state(&obs, true).unwrap(), want("states_quat_no_antipodal"));
    }

    #[test]
    fn a_duplicated_action_reply_is_skipped_and_the_next_request_gets_its_own() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("ws://{}", listener.local_addr().unwrap());
        std::thread::spawn(move || {
            let (tcp, _) = listener.accept().unwrap();
            let mut ws = tungstenite::accept(tcp).unwrap();
            let mut answered = 0;
            while let Ok(Message::Binary(b)) = ws.read() {
                let m = codec::decode(&b).unwrap();
                let (kind, seq) = (get(&m, "type").unwrap().as_str().unwrap().to_string(), get(&m, "seq").unwrap().as_u64().unwrap());
                let reply = match kind.as_str() {
                    "hello" => envelope("hello", str_map(vec![("protocol_version", Value::from(PROTOCOL_VERSION))]), seq, 0.0),
                    _ => envelope("action", str_map(vec![("actions", Value::Array(vec![Value::F64(seq as f64); 7]))]), seq, 0.0),
                };
                let bytes = codec::encode(&reply);
                ws.send(Message::Binary(bytes.clone().into())).unwrap();
                answered += 1;
                if answered == 2 {
                    ws.send(Message::Binary(bytes.into())).unwrap(); // the first ACTION, twice
                }
            }
        });
        let t = Timeouts { connect: Duration::from_secs(5), request: Duration::from_secs(5) };
        let (mut session, _) = Session::open(&url, &t).unwrap();
        let payload = || str_map(vec![]);
        let first = session.act(payload(), t.request).unwrap();
        let second = session.act(payload(), t.request).unwrap();
        assert_eq!((first[0][0], second[0][0]), (2.0, 3.0), "each observation gets the ACTION of its own seq");
    }

    #[test]
    fn specs_parse() {
        assert_eq!(parse_spec("vlaeval+ws://127.0.0.1:8000/").unwrap().unwrap(), "ws://127.0.0.1:8000");
        assert!(parse_spec("vlaeval+http://x:1").unwrap().unwrap_err().to_string().contains("speak websocket"));
        assert!(parse_spec("vlaeval+ws://nohost").unwrap().is_err());
        assert!(parse_spec("openpi+ws://x:1").is_none());
    }

    #[test]
    fn replies_decode_as_vla_eval_wrote_them() {
        let action = codec::decode(&peers::bytes("vlaeval", "action.msgpack")).unwrap();
        assert_eq!(get(&action, "type").and_then(Value::as_str), Some("action"));
        let chunk = reply_actions(get(&action, "payload").unwrap()).unwrap();
        assert_eq!(chunk, vec![[0.1f32, -0.2, 0.3, 0.01, -0.02, 0.03, -1.0].map(f64::from).to_vec()]);
        let error = codec::decode(&peers::bytes("vlaeval", "error.msgpack")).unwrap();
        let text = get(get(&error, "payload").unwrap(), "error").and_then(Value::as_str).unwrap();
        assert!(text.starts_with("observation_failed: RuntimeError"), "{text}");
        let two = str_map(vec![("actions", Value::Array((0..14).map(|i| Value::from(i as f64)).collect()))]);
        assert!(reply_actions(&two).unwrap_err().to_string().contains("shape [14]"));
    }

    fn spec(entries: Vec<(&str, &str, u64)>) -> Value {
        Value::Map(
            entries
                .into_iter()
                .map(|(k, format, dims)| {
                    (Value::from(k), str_map(vec![("name", Value::from(k)), ("dims", Value::from(dims)), ("format", Value::from(format))]))
                })
                .collect(),
        )
    }

    #[test]
    fn conventions_fomo_eval_cannot_satisfy_are_refused_in_one_line() {
        let hello = |action: Value, obs: Value| {
            str_map(vec![("protocol_version", Value::from(1u64)), ("action_spec", action), ("observation_spec", obs)])
        };
        let libero_obs = spec(vec![("agentview", "rgb_hwc_uint8", 0), ("language", "language", 0)]);
        let ok = settle(&hello(
            spec(vec![("position", "delta_xyz", 3), ("rotation", "axis_angle", 3), ("gripper", "binary_close_negative", 1)]),
            libero_obs.clone(),
        ))
        .unwrap();
        assert_eq!((ok.gripper, ok.cameras.len(), ok.send_state), (Gripper::NegatedSignToEnv, 1, false));
        let euler = settle(&hello(
            spec(vec![("position", "delta_xyz", 3), ("rotation", "euler_xyz", 3), ("gripper", "binary_close_positive", 1)]),
            libero_obs.clone(),
        ));
        assert!(euler.unwrap_err().to_string().contains("rotation is \"euler_xyz\""));
        let grip01 = settle(&hello(
            spec(vec![("position", "delta_xyz", 3), ("rotation", "axis_angle", 3), ("gripper", "continuous_01", 1)]),
            libero_obs.clone(),
        ));
        assert!(grip01.unwrap_err().to_string().contains("gripper is \"continuous_01\""));
        let short = settle(&hello(spec(vec![("position", "delta_xyz", 3), ("rotation", "axis_angle", 3)]), libero_obs.clone()));
        assert!(short.unwrap_err().to_string().contains("adds up to 6"));
        let rot6d = settle(&hello(spec(vec![("actions", "raw", 0)]), spec(vec![("state", "rot6d_interleaved_proprio_20d", 20)])));
        assert!(rot6d.unwrap_err().to_string().contains("rot6d_interleaved_proprio_20d"));
        let raw = settle(&hello(
            spec(vec![("actions", "raw", 0)]),
            spec(vec![("image", "rgb_hwc_uint8", 0), ("state", "raw", 0), ("wrist_image", "rgb_hwc_uint8", 0)]),
        ))
        .unwrap();
        assert_eq!((raw.gripper, raw.cameras.len()), (Gripper::SignToEnv, 2));
        let v2 = settle(&str_map(vec![("protocol_version", Value::from(2u64))]));
        assert!(v2.unwrap_err().to_string().contains("protocol 2"));
        let abs = settle(&str_map(vec![("observation_params", str_map(vec![("absolute_action", Value::Boolean(true))]))]));
        assert!(abs.unwrap_err().to_string().contains("absolute actions"));
        let seeded = settle(&str_map(vec![("observation_params", str_map(vec![("seed", Value::from(0u64))]))])).unwrap();
        assert_eq!(seeded.ignored_params.get("seed").map(String::as_str), Some("0"));
    }
}
