//! Builds a policy from its `--policy` spec: the one place that knows every kind of policy (the
//! remote clients of `fomo_policy::remote`, FoMoVLA in tch, the built-ins).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Result};

#[cfg(feature = "native")]
use crate::fomovla;
use crate::policy::{builtin, remote, Policy};

/// What building a policy may depend on besides its spec.
pub struct PolicyOptions<'a> {
    pub workers: usize,
    /// `--policy-config`: a TOML that overrides a remote client's preset.
    pub config: Option<&'a std::path::Path>,
    pub connect_timeout: std::time::Duration,
    pub request_timeout: std::time::Duration,
    /// In-process models: device and compute dtype (None: cpu, f32).
    pub device: Option<fomo_core::compute::Device>,
    pub dtype: Option<fomo_core::compute::Dtype>,
    /// In-process models: time every call's stages (`policy bench --stages`).
    #[cfg_attr(not(feature = "native"), allow(dead_code))]
    pub log_stages: bool,
}

/// A `--policy` spec, parsed once where it enters (the command line, a nightly job, a stored
/// run.json): the spec as written, which the manifest records, and the policy it names.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyRef {
    spec: String,
    kind: PolicyKind,
}

#[derive(Debug, Clone, PartialEq)]
pub enum PolicyKind {
    Zero,
    Random {
        seed: u64,
    },
    /// The privileged expert, which acts inside the worker (docs/expert.md).
    Expert,
    /// A FoMoVLA checkpoint directory, run in process (docs/fomovla.md).
    FomoVla {
        dir: PathBuf,
    },
    /// A FoMoVLA of random weights from a config file (`policy bench` of a preset).
    FomoVlaRandom {
        config: PathBuf,
    },
    /// A policy server speaking one of the protocols of `fomo_policy::remote`, at `url`.
    Remote {
        protocol: remote::Protocol,
        url: String,
    },
    /// A vla-eval server, which announces its own conventions.
    VlaEval {
        url: String,
    },
}

const KNOWN: &str = "zero, random:SEED, expert, fomovla:DIR, openpi+ws://HOST:PORT (or wss://), starvla+ws://HOST:PORT, \
                     gr00t+zmq://HOST:PORT, openvla+http://HOST:PORT, vlaeval+ws://HOST:PORT";

impl std::str::FromStr for PolicyRef {
    type Err = anyhow::Error;

    fn from_str(spec: &str) -> Result<Self> {
        let kind = if let Some(url) = remote::vlaeval::parse_spec(spec) {
            PolicyKind::VlaEval { url: url? }
        } else if let Some(parsed) = remote::parse_spec(spec) {
            let (protocol, url) = parsed?;
            PolicyKind::Remote { protocol, url }
        } else if let Some(dir) = spec.strip_prefix("fomovla:") {
            PolicyKind::FomoVla { dir: dir.into() }
        } else if let Some(config) = spec.strip_prefix("fomovla-random:") {
            PolicyKind::FomoVlaRandom { config: config.into() }
        } else {
            match spec.split_once(':').map_or((spec, None), |(k, a)| (k, Some(a))) {
                ("zero", None) => PolicyKind::Zero,
                ("expert", None) => PolicyKind::Expert,
                ("random", None) => PolicyKind::Random { seed: 0 },
                ("random", Some(s)) => PolicyKind::Random {
                    seed: s.parse::<u64>().map_err(|_| anyhow::anyhow!("random:SEED needs an integer seed, got {s:?}"))?,
                },
                _ => bail!("unknown policy {spec:?}; known: {KNOWN}"),
            }
        };
        Ok(PolicyRef { spec: spec.to_string(), kind })
    }
}

impl std::fmt::Display for PolicyRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.spec)
    }
}

impl PolicyRef {
    pub fn expert() -> Self {
        PolicyRef { spec: "expert".into(), kind: PolicyKind::Expert }
    }

    pub fn is_expert(&self) -> bool {
        self.kind == PolicyKind::Expert
    }

    /// The checkpoint directory the policy loads, whose files run.json pins.
    pub fn checkpoint_dir(&self) -> Option<&Path> {
        match &self.kind {
            PolicyKind::FomoVla { dir } => Some(dir),
            _ => None,
        }
    }

    /// The same policy with its checkpoint directory made absolute, so `--resume` works from any
    /// directory.
    pub fn absolute(self) -> Self {
        match &self.kind {
            PolicyKind::FomoVla { dir } => {
                let dir = std::path::absolute(dir).unwrap_or_else(|_| dir.clone());
                PolicyRef { spec: format!("fomovla:{}", dir.display()), kind: PolicyKind::FomoVla { dir } }
            }
            _ => self,
        }
    }
}

/// Builds the policy. Remote clients connect here (blocking), so call it off the async threads.
pub fn from_ref(policy: &PolicyRef, opts: &PolicyOptions) -> Result<Arc<dyn Policy>> {
    let spec = policy.spec.as_str();
    let in_process = matches!(policy.kind, PolicyKind::FomoVla { .. } | PolicyKind::FomoVlaRandom { .. });
    if !in_process && (opts.device.is_some() || opts.dtype.is_some()) {
        // A server computes where it was started; a silently ignored --device would be recorded
        // in run.json as if it had been used.
        bail!("--device and --dtype apply to in-process models (fomovla:DIR), not {spec:?}");
    }
    match &policy.kind {
        PolicyKind::VlaEval { url } => {
            if opts.config.is_some() {
                bail!("a vla-eval server announces its own conventions (its HELLO): --policy-config does not apply to {spec:?}");
            }
            let timeouts = remote::transport::Timeouts { connect: opts.connect_timeout, request: opts.request_timeout };
            Ok(Arc::new(remote::vlaeval::VlaEvalPolicy::connect(spec, url.clone(), opts.workers, timeouts)?))
        }
        PolicyKind::Remote { protocol, url } => {
            let ropts = remote::RemoteOptions {
                workers: opts.workers,
                config: opts.config,
                connect_timeout: opts.connect_timeout,
                request_timeout: opts.request_timeout,
            };
            Ok(Arc::new(remote::RemotePolicy::connect(spec, *protocol, url.clone(), &ropts)?))
        }
        #[cfg(not(feature = "native"))]
        PolicyKind::FomoVla { .. } | PolicyKind::FomoVlaRandom { .. } => Err(without_native(&format!("--policy {spec}"))),
        #[cfg(feature = "native")]
        PolicyKind::FomoVla { dir: path } | PolicyKind::FomoVlaRandom { config: path } => {
            if opts.config.is_some() {
                bail!("--policy-config applies to policy-server clients; a FoMoVLA checkpoint carries its own config.json");
            }
            let ropts = fomovla::policy::RuntimeOptions {
                device: fomovla::policy::tch_device(opts.device.unwrap_or(fomo_core::compute::Device::Cpu))?,
                kind: fomovla::policy::tch_kind(opts.dtype.unwrap_or(fomo_core::compute::Dtype::F32)),
                max_batch: opts.workers.max(1),
                log_stages: opts.log_stages,
                ..Default::default()
            };
            Ok(Arc::new(match policy.kind {
                PolicyKind::FomoVlaRandom { .. } => fomovla::policy::FomoVlaPolicy::random(path, ropts)?,
                _ => fomovla::policy::FomoVlaPolicy::load(path, ropts)?,
            }))
        }
        PolicyKind::Zero | PolicyKind::Expert | PolicyKind::Random { .. } if opts.config.is_some() => {
            bail!("--policy-config applies to policy-server clients (openpi+ws://, starvla+ws://, gr00t+zmq://), not {spec:?}")
        }
        PolicyKind::Zero => Ok(Arc::new(builtin::ZeroPolicy::new())),
        PolicyKind::Expert => Ok(Arc::new(builtin::ExpertPolicy::new())),
        PolicyKind::Random { seed } => Ok(Arc::new(builtin::RandomPolicy::new(*seed))),
    }
}

/// Why a FoMoVLA checkpoint cannot run here: this binary was built without the `native` feature.
#[cfg(not(feature = "native"))]
pub fn without_native(what: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{what}: FoMoVLA runs in process, and this fomo-eval was built without it (--no-default-features: no libtorch); \
         build the default one: cargo build --release --locked"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--device` / `--dtype` with a policy that does not compute here is refused before anything
    /// connects (it used to be ignored for policy servers, and recorded in run.json).
    #[test]
    fn device_and_dtype_are_refused_where_nothing_computes_in_process() {
        let opts = |device, dtype| PolicyOptions {
            workers: 1,
            config: None,
            connect_timeout: std::time::Duration::from_secs(1),
            request_timeout: std::time::Duration::from_secs(1),
            device,
            dtype,
            log_stages: false,
        };
        for spec in ["openpi+ws://127.0.0.1:1", "vlaeval+ws://127.0.0.1:1", "gr00t+zmq://127.0.0.1:1", "zero", "expert"] {
            let p: PolicyRef = spec.parse().unwrap();
            for o in [opts(Some(fomo_core::compute::Device::Cuda(0)), None), opts(None, Some(fomo_core::compute::Dtype::Bf16))] {
                let err = from_ref(&p, &o).err().expect("refused").to_string();
                assert!(err.contains("apply to in-process models") && err.contains(spec), "{spec}: {err}");
            }
        }
    }

    #[test]
    fn a_spec_is_parsed_once_into_what_it_names_and_keeps_its_text() {
        let parse = |s: &str| s.parse::<PolicyRef>().unwrap();
        assert_eq!(parse("zero").kind, PolicyKind::Zero);
        assert_eq!(parse("random").kind, PolicyKind::Random { seed: 0 });
        assert_eq!(parse("random:7").kind, PolicyKind::Random { seed: 7 });
        assert!(parse("expert").is_expert() && PolicyRef::expert() == parse("expert"));
        assert_eq!(parse("fomovla:runs/x").checkpoint_dir(), Some(Path::new("runs/x")));
        assert_eq!(parse("fomovla-random:p.json").checkpoint_dir(), None, "a config file, not a checkpoint");
        let gr00t = parse("gr00t+zmq://h:5555");
        assert_eq!(gr00t.kind, PolicyKind::Remote { protocol: remote::Protocol::Gr00t, url: "tcp://h:5555".into() });
        assert_eq!(gr00t.to_string(), "gr00t+zmq://h:5555", "the manifest records the spec as written");
        assert_eq!(parse("vlaeval+ws://h:1/").kind, PolicyKind::VlaEval { url: "ws://h:1".into() });

        let abs = parse("fomovla:runs/x").absolute();
        assert!(
            abs.checkpoint_dir().unwrap().is_absolute()
                && abs.to_string() == format!("fomovla:{}", abs.checkpoint_dir().unwrap().display())
        );
        assert_eq!(parse("zero").absolute(), parse("zero"));

        let bad = |s: &str| s.parse::<PolicyRef>().unwrap_err().to_string();
        assert!(bad("telepathy").contains("unknown policy \"telepathy\"; known: zero, random:SEED, expert"), "{}", bad("telepathy"));
        assert!(bad("random:x").contains("random:SEED needs an integer seed"));
        assert!(bad("expert:1").contains("unknown policy"));
        assert!(bad("openpi+http://x:1").contains("openpi servers speak websocket"));
    }
}
