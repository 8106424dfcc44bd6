//! The policy boundary: a batch of observations in, one action chunk per observation out.
//!
//! Every policy (built-ins here, FoMoVLA in tch, remote policy servers) implements [`Policy`]. The
//! runtime in [`runtime`] batches requests from all workers waiting at the same time and checks
//! every returned chunk before it reaches a simulator.

pub mod actions;
pub mod builtin;
pub mod fomovla;
pub mod remote;
pub mod runtime;

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::image::{Image, ResizeMethod};

/// What the harness must provide to a policy and what it gets back.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PolicySpec {
    /// The `--policy` spec string that built it.
    pub name: String,
    /// Simulator cameras the policy reads; only these are rendered.
    pub cameras: Vec<String>,
    /// Policy input size (height, width); renders are resized to it.
    pub image_size: [u32; 2],
    /// Actions per chunk (T); `--replan-every` defaults to it.
    pub chunk_len: usize,
    /// Action dimension (D) in the environment's convention.
    pub action_dim: usize,
    /// Largest batch the policy accepts in one call.
    pub max_batch: usize,
    /// The resize filter the policy's own client uses, if it has a convention (`--resize` wins).
    #[serde(default)]
    pub resize: Option<ResizeMethod>,
    /// Datasets the policy says it was trained on (checkpoint config / preset `training_data`);
    /// `--zero-shot` refuses a policy trained on LIBERO-Plus.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub training_data: Vec<String>,
    /// The privileged expert: it runs inside the worker next to the simulator (it reads state no
    /// observation carries), so episodes ask the worker for its actions instead of calling `act`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub runs_in_worker: bool,
}

/// Identifies an episode independently of which worker runs it.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct EpisodeKey {
    pub suite: String,
    pub task_index: usize,
    pub trial: u32,
    pub init_state_index: usize,
    pub seed: u64,
}

/// One observation as the policy sees it: images already rotated and resized.
/// (The built-in policies ignore the content; model policies read all of it.)
#[derive(Debug, Clone)]
#[allow(dead_code)]
pub struct Observation {
    pub episode: EpisodeKey,
    /// Policy steps executed so far in this episode (warm-up excluded).
    pub step: usize,
    pub instruction: String,
    pub images: BTreeMap<String, Image>,
    pub proprio: BTreeMap<String, Vec<f64>>,
}

/// T × D actions in the environment's convention (LIBERO: OSC_POSE deltas, gripper -1 open / +1 closed).
pub type ActionChunk = Vec<Vec<f64>>;

/// What a model predicts beside its actions, for recorders to draw (FoMoVLA's optional heads):
/// one entry per camera the model read, in its camera order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PolicyVisuals {
    pub cameras: Vec<CameraVisuals>,
}

/// Per-token predictions on one camera's image. Coordinates are fractions of the width and height
/// of the image the policy saw (x right, y down, origin at its top-left corner), so they scale to
/// any rendering of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraVisuals {
    pub camera: String,
    /// (rows, cols) of the image-token grid; per-token values are listed row by row.
    pub grid: [usize; 2],
    pub tracks: Option<PointTracks>,
    /// Predicted change per token: the cosine distance (0 = no change, up to 2) between the
    /// token's current features and the foresight decoder's prediction of its future features.
    pub change: Option<Vec<f32>>,
}

/// N point tracks, one from the centre of each image token, over T future frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointTracks {
    pub queries: Vec<[f32; 2]>,
    /// N × T positions.
    pub points: Vec<Vec<[f32; 2]>>,
    /// N × T probabilities that the point is visible, when the model has a visibility head.
    pub visibility: Option<Vec<Vec<f32>>>,
}

pub trait Policy: Send + Sync {
    fn spec(&self) -> &PolicySpec;
    /// Must return exactly one result per observation, in order. A failed observation fails only
    /// its own episode (a remote server may reject one request and answer the others).
    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>>;
    /// `act` plus what the model can show about its prediction; called instead of `act` only for
    /// batches with a recorded episode, so a model's extra outputs cost nothing otherwise. The
    /// actions must be exactly those `act` returns.
    fn act_with_visuals(&self, batch: &[Observation]) -> Vec<Result<(ActionChunk, Option<PolicyVisuals>)>> {
        self.act(batch).into_iter().map(|r| r.map(|c| (c, None))).collect()
    }
    /// Per call since the last ask, each stage's wall time in ms (`policy bench --stages`); empty
    /// for policies that do not time their stages.
    fn take_stage_times(&self) -> Vec<Vec<(&'static str, f64)>> {
        Vec::new()
    }
    /// What the run manifest should record about this policy beyond its spec (presets, servers).
    fn describe(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

/// What building a policy may depend on besides its spec.
pub struct PolicyOptions<'a> {
    pub workers: usize,
    /// `--policy-config`: a TOML that overrides a remote client's preset.
    pub config: Option<&'a std::path::Path>,
    pub connect_timeout: std::time::Duration,
    pub request_timeout: std::time::Duration,
    /// In-process models: device (cpu, cuda, cuda:N, auto) and compute dtype (f32, bf16, f16).
    pub device: Option<&'a str>,
    pub dtype: Option<&'a str>,
    /// In-process models: time every call's stages (`policy bench --stages`).
    pub log_stages: bool,
}

/// Builds a policy from its `--policy` spec. Remote clients connect here (blocking), so call it
/// off the async threads.
pub fn from_spec(spec: &str, opts: &PolicyOptions) -> Result<Arc<dyn Policy>> {
    if let Some(remote) = remote::parse_spec(spec) {
        let (protocol, url) = remote?;
        let ropts = remote::RemoteOptions {
            workers: opts.workers,
            config: opts.config,
            connect_timeout: opts.connect_timeout,
            request_timeout: opts.request_timeout,
        };
        return Ok(Arc::new(remote::RemotePolicy::connect(spec, protocol, url, &ropts)?));
    }
    let native = spec.strip_prefix("fomovla:").map(|d| (d, false)).or_else(|| spec.strip_prefix("fomovla-random:").map(|f| (f, true)));
    if let Some((path, random)) = native {
        if opts.config.is_some() {
            bail!("--policy-config applies to policy-server clients; a FoMoVLA checkpoint carries its own config.json");
        }
        let ropts = fomovla::policy::RuntimeOptions {
            device: fomovla::policy::parse_device(opts.device.unwrap_or("cpu"))?,
            kind: fomovla::policy::parse_dtype(opts.dtype.unwrap_or("f32"))?,
            max_batch: opts.workers.max(1),
            log_stages: opts.log_stages,
            ..Default::default()
        };
        let path = std::path::Path::new(path);
        return Ok(Arc::new(if random {
            fomovla::policy::FomoVlaPolicy::random(path, ropts)?
        } else {
            fomovla::policy::FomoVlaPolicy::load(path, ropts)?
        }));
    }
    if opts.device.is_some() || opts.dtype.is_some() {
        bail!("--device and --dtype apply to in-process models (fomovla:DIR), not {spec:?}");
    }
    if opts.config.is_some() {
        bail!("--policy-config applies to policy-server clients (openpi+ws://, starvla+ws://, gr00t+zmq://), not {spec:?}");
    }
    let (kind, arg) = spec.split_once(':').map_or((spec, None), |(k, a)| (k, Some(a)));
    match kind {
        "zero" if arg.is_none() => Ok(Arc::new(builtin::ZeroPolicy::new())),
        "expert" if arg.is_none() => Ok(Arc::new(builtin::ExpertPolicy::new())),
        "random" => {
            let seed = match arg {
                None => 0,
                Some(s) => s.parse::<u64>().map_err(|_| anyhow::anyhow!("random:SEED needs an integer seed, got {s:?}"))?,
            };
            Ok(Arc::new(builtin::RandomPolicy::new(seed)))
        }
        _ => bail!("unknown policy {spec:?}; known: zero, random:SEED, expert, fomovla:DIR, openpi+ws://HOST:PORT, starvla+ws://HOST:PORT, gr00t+zmq://HOST:PORT"),
    }
}
