//! Builds a policy from its `--policy` spec: the one place that knows every kind of policy (the
//! remote clients of `fomo_policy::remote`, FoMoVLA in tch, the built-ins).

use std::sync::Arc;

use anyhow::{bail, Result};

use crate::fomovla;
use crate::policy::{builtin, remote, Policy};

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

/// The checkpoint directory a `--policy` spec loads (`fomovla:DIR`), whose files run.json pins.
pub fn checkpoint_dir(spec: &str) -> Option<&std::path::Path> {
    spec.strip_prefix("fomovla:").map(std::path::Path::new)
}

/// Builds a policy from its `--policy` spec. Remote clients connect here (blocking), so call it
/// off the async threads.
pub fn from_spec(spec: &str, opts: &PolicyOptions) -> Result<Arc<dyn Policy>> {
    if let Some(url) = remote::vlaeval::parse_spec(spec) {
        if opts.config.is_some() {
            bail!("a vla-eval server announces its own conventions (its HELLO): --policy-config does not apply to {spec:?}");
        }
        let timeouts = remote::transport::Timeouts { connect: opts.connect_timeout, request: opts.request_timeout };
        return Ok(Arc::new(remote::vlaeval::VlaEvalPolicy::connect(spec, url?, opts.workers, timeouts)?));
    }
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
    let native =
        checkpoint_dir(spec).map(|d| (d, false)).or_else(|| spec.strip_prefix("fomovla-random:").map(|f| (std::path::Path::new(f), true)));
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
        _ => bail!("unknown policy {spec:?}; known: zero, random:SEED, expert, fomovla:DIR, openpi+ws://HOST:PORT, starvla+ws://HOST:PORT, gr00t+zmq://HOST:PORT, openvla+http://HOST:PORT, vlaeval+ws://HOST:PORT"),
    }
}
