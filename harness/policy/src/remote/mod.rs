//! Clients for the policy servers the field already runs, each a [`Policy`]:
//! `openpi+ws://HOST:PORT`, `starvla+ws://HOST:PORT`, `gr00t+zmq://HOST:PORT`,
//! `openvla+http://HOST:PORT` (OpenVLA's and OpenVLA-OFT's REST server, [`openvla`]), and
//! `vlaeval+ws://HOST:PORT` (its own module, [`vlaeval`]: the server announces its conventions).
//!
//! What each sends and how its actions map to the env comes from a [`preset::Preset`] that mirrors
//! that project's own LIBERO client (docs/policy-servers.md). Connections: one per worker for
//! servers that take one observation per request (openpi, OpenVLA), one batched request otherwise.

pub mod codec;
pub mod gr00t;
pub mod messages;
pub mod openpi;
pub mod openvla;
#[cfg(test)]
mod peer_fixtures;
pub mod preset;
pub mod starvla;
pub mod transport;
pub mod vlaeval;

use std::sync::Mutex;
use std::time::Duration;

use anyhow::{anyhow, bail, Result};
use rmpv::Value;

use self::preset::Preset;
pub use self::preset::Protocol;
use self::transport::{CallError, Http, Timeouts, Ws, ZmqReq};
use super::actions;
use super::{ActionChunk, Observation, Policy, PolicySpec};

/// One policy-server protocol on top of its [`Link`]: the requests it sends for a batch and how
/// its replies become action chunks, still in the server's own conventions ([`to_env`] then
/// checks them and applies the env's gripper convention, the same for every protocol).
trait Client: Send + Sync {
    /// One result per observation of the batch.
    fn act(&self, link: &Link, preset: &Preset, batch: &[Observation]) -> Vec<Result<ActionChunk>>;
    /// The chunk length when the server announced one (the preset's `replan_every` otherwise).
    fn chunk_len(&self) -> Option<usize> {
        None
    }
    /// What the client settled with the server before any episode, recorded in run.json under
    /// `policy_details.<key>`.
    fn details(&self) -> Option<(&'static str, serde_json::Value)> {
        None
    }
}

/// How a protocol's requests travel.
#[derive(Debug, Clone, Copy)]
enum Transport {
    Ws,
    Zmq,
    Http { route: &'static str },
}

/// What the registry knows of a protocol: its transport, whether each worker keeps a connection of
/// its own (servers that take one observation per request) or one batched request serves all, and
/// how its client starts once the first connection is up (`metadata`: what a websocket server
/// announced on connecting, Nil otherwise).
struct Kind {
    transport: Transport,
    per_worker: bool,
    start: fn(&Link, &Preset, &Value) -> Result<Box<dyn Client>>,
}

/// The one place a protocol is registered (with its preset in preset.rs and its module here).
fn kind(protocol: Protocol) -> Kind {
    match protocol {
        Protocol::Openpi => Kind { transport: Transport::Ws, per_worker: true, start: openpi::start },
        Protocol::Starvla => Kind { transport: Transport::Ws, per_worker: false, start: starvla::start },
        Protocol::Gr00t => Kind { transport: Transport::Zmq, per_worker: false, start: gr00t::start },
        Protocol::Openvla => Kind { transport: Transport::Http { route: openvla::ROUTE }, per_worker: true, start: openvla::start },
    }
}

enum Conn {
    // Boxed: a websocket is several times the size of the others.
    Ws(Box<Ws>),
    Zmq(ZmqReq),
    Http(Http),
}

/// The connections to one server: a pool of slots, each opened on first use and reopened after
/// any failure.
struct Link {
    transport: Transport,
    url: String,
    api_key: Option<String>,
    timeouts: Timeouts,
    pool: Vec<Mutex<Option<Conn>>>,
}

impl Link {
    fn open(&self) -> Result<Conn, CallError> {
        let t = &self.timeouts;
        Ok(match self.transport {
            Transport::Ws => Conn::Ws(Box::new(Ws::connect(&self.url, self.api_key.as_deref(), t)?)),
            Transport::Zmq => Conn::Zmq(ZmqReq::connect(&self.url, t)?),
            Transport::Http { .. } => Conn::Http(Http::connect(&self.url, t)?),
        })
    }

    /// One msgpack request on pool slot `slot`, its reply decoded.
    fn call(&self, slot: usize, request: &Value) -> Result<Value, CallError> {
        let bytes = self.call_raw(slot, &codec::encode(request))?;
        codec::decode(&bytes).map_err(|e| CallError::Server(format!("unreadable reply: {e:#}")))
    }

    /// One request on pool slot `slot`; a broken connection is reopened and the request sent once more.
    fn call_raw(&self, slot: usize, payload: &[u8]) -> Result<Vec<u8>, CallError> {
        // A request that panicked left its connection in an unknown state: start afresh rather
        // than fail every later request on the poisoned lock.
        let mut guard = self.pool[slot].lock().unwrap_or_else(|poisoned| {
            let mut g = poisoned.into_inner();
            *g = None;
            g
        });
        for attempt in 0..2 {
            if guard.is_none() {
                *guard = Some(self.open()?);
            }
            let result = match guard.as_mut().expect("connected above") {
                Conn::Ws(ws) => ws.call(payload.to_vec(), self.timeouts.request),
                Conn::Zmq(z) => z.call(payload.to_vec(), self.timeouts.request),
                Conn::Http(h) => {
                    let Transport::Http { route } = self.transport else { unreachable!("an HTTP connection has an HTTP transport") };
                    let reply = h.post_json(route, payload, self.timeouts.request);
                    if h.is_closed() {
                        *guard = None;
                    }
                    reply.and_then(|r| match r.status {
                        200 => Ok(r.body),
                        status => Err(CallError::Server(format!("HTTP {status}: {}", transport::snippet(&r.body)))),
                    })
                }
            };
            match result {
                Ok(bytes) => return Ok(bytes),
                Err(e) => {
                    // Any failure leaves the connection in an unknown state (a REQ socket waiting for
                    // a reply, a websocket the server closed after its error frame): start afresh.
                    *guard = None;
                    if !(e.retryable() && attempt == 0) {
                        return Err(e);
                    }
                }
            }
        }
        unreachable!("the loop returns on its second attempt")
    }

    /// Servers that take one observation per request: the batch's requests go out side by side,
    /// one connection each.
    fn act_each(&self, batch: &[Observation], one: impl Fn(usize, &Observation) -> Result<ActionChunk> + Sync) -> Vec<Result<ActionChunk>> {
        std::thread::scope(|scope| {
            let one = &one;
            let handles: Vec<_> = batch.iter().enumerate().map(|(i, obs)| scope.spawn(move || one(i % self.pool.len(), obs))).collect();
            handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow!("policy client thread panicked")))).collect()
        })
    }
}

/// A batched request's one outcome, given to every observation of the batch.
fn fan_out(batch: &[Observation], r: Result<Vec<ActionChunk>>) -> Vec<Result<ActionChunk>> {
    match r {
        Ok(chunks) => chunks.into_iter().map(Ok).collect(),
        Err(e) => batch.iter().map(|_| Err(anyhow!("{e:#}"))).collect(),
    }
}

pub struct RemotePolicy {
    spec: PolicySpec,
    preset: Preset,
    link: Link,
    client: Box<dyn Client>,
    server_metadata: Value,
}

/// Recognizes `KIND+SCHEME://HOST:PORT`; None when the spec is not a remote policy.
pub fn parse_spec(spec: &str) -> Option<Result<(Protocol, String)>> {
    if let Some(parsed) = openvla::parse_spec(spec) {
        return Some(parsed.map(|url| (Protocol::Openvla, url)));
    }
    let (kind, url) = spec.split_once('+')?;
    let parsed = match kind {
        // wss://: TLS with the system's roots (openpi's client takes either scheme).
        "openpi" | "starvla" => url
            .strip_prefix("ws://")
            .map(|hp| format!("ws://{hp}"))
            .or_else(|| url.strip_prefix("wss://").map(|hp| format!("wss://{hp}")))
            .map(|u| (if kind == "openpi" { Protocol::Openpi } else { Protocol::Starvla }, u))
            .ok_or_else(|| anyhow!("{kind} servers speak websocket: use {kind}+ws://HOST:PORT (or wss://), not {spec:?}")),
        "gr00t" => url
            .strip_prefix("zmq://")
            .or_else(|| url.strip_prefix("tcp://"))
            .map(|hp| (Protocol::Gr00t, format!("tcp://{hp}")))
            .ok_or_else(|| anyhow!("GR00T servers speak ZeroMQ: use gr00t+zmq://HOST:PORT, not {spec:?}")),
        _ => return None,
    };
    Some(parsed.and_then(|(p, u)| {
        let hostport = u.split("://").nth(1).unwrap_or_default().trim_end_matches('/');
        if hostport.rsplit_once(':').and_then(|(_, port)| port.parse::<u16>().ok()).is_none() {
            bail!("{spec:?} needs a HOST:PORT");
        }
        Ok((p, u))
    }))
}

pub struct RemoteOptions<'a> {
    pub workers: usize,
    pub config: Option<&'a std::path::Path>,
    pub connect_timeout: Duration,
    pub request_timeout: Duration,
}

impl RemotePolicy {
    /// Loads the preset, connects once and lets the protocol's client settle what it needs
    /// (handshakes, announced conventions), so a wrong address or an incompatible server fails the
    /// run before any episode.
    pub fn connect(spec: &str, protocol: Protocol, url: String, opts: &RemoteOptions) -> Result<Self> {
        let preset = Preset::load(protocol, opts.config)?;
        let kind = kind(protocol);
        let pool_size = if kind.per_worker { opts.workers.max(1) } else { 1 };
        let link = Link {
            transport: kind.transport,
            url,
            api_key: preset.api_key.clone(),
            timeouts: Timeouts { connect: opts.connect_timeout, request: opts.request_timeout },
            pool: (0..pool_size).map(|_| Mutex::new(None)).collect(),
        };
        let first = link.open().map_err(|e| anyhow!("{e}"))?;
        let server_metadata = match &first {
            Conn::Ws(ws) => ws.metadata.clone(),
            Conn::Zmq(_) | Conn::Http(_) => Value::Nil,
        };
        *link.pool[0].lock().unwrap() = Some(first);
        let client = (kind.start)(&link, &preset, &server_metadata)?;
        let spec = PolicySpec {
            name: spec.to_string(),
            cameras: preset.cameras.iter().map(|(cam, _)| cam.clone()).collect(),
            image_size: preset.image_size,
            chunk_len: client.chunk_len().unwrap_or(preset.replan_every),
            action_dim: preset.action_dim,
            max_batch: opts.workers.max(1),
            resize: Some(preset.resize),
            training_data: preset.training_data.clone(),
            training_scenes: Vec::new(),
            runs_in_worker: false,
        };
        Ok(RemotePolicy { spec, preset, link, client, server_metadata })
    }
}

/// A server's chunk checked (not empty, the preset's width, finite) and then given the env's
/// gripper convention, last, so every client hands the env the same convention. The check comes
/// first: a binarizing rule would turn a NaN gripper into a valid open or close.
fn to_env(preset: &Preset, chunk: ActionChunk) -> Result<ActionChunk> {
    let mut chunk = crate::runtime::check_chunk(preset.action_dim, chunk, "the server").map_err(|e| anyhow!(e))?;
    actions::gripper_to_env(&mut chunk, preset.action_dim - 1, preset.gripper);
    Ok(chunk)
}

impl Policy for RemotePolicy {
    fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        self.client.act(&self.link, &self.preset, batch).into_iter().map(|r| r.and_then(|c| to_env(&self.preset, c))).collect()
    }

    fn describe(&self) -> serde_json::Value {
        let mut d = serde_json::json!({
            "server": self.link.url,
            "preset": self.preset,
            "server_metadata": self.server_metadata.to_string(),
            "connections": self.link.pool.len(),
            "connect_timeout_s": self.link.timeouts.connect.as_secs_f64(),
            "request_timeout_s": self.link.timeouts.request.as_secs_f64(),
        });
        if let Some((key, details)) = self.client.details() {
            d[key] = details;
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        assert_eq!(parse_spec("openpi+ws://127.0.0.1:8000").unwrap().unwrap(), (Protocol::Openpi, "ws://127.0.0.1:8000".into()));
        assert_eq!(parse_spec("gr00t+zmq://localhost:5555").unwrap().unwrap(), (Protocol::Gr00t, "tcp://localhost:5555".into()));
        assert_eq!(parse_spec("openpi+wss://h.example:443").unwrap().unwrap(), (Protocol::Openpi, "wss://h.example:443".into()));
        assert!(parse_spec("openpi+http://x:1").unwrap().is_err());
        assert!(parse_spec("starvla+ws://nohost").unwrap().is_err());
        assert!(parse_spec("zero").is_none());
        assert_eq!(parse_spec("openvla+http://h:8000").unwrap().unwrap(), (Protocol::Openvla, "http://h:8000".into()));
    }

    #[test]
    fn a_non_finite_gripper_is_an_error_not_a_binarized_command() {
        // StarVLA's rule 1 - 2 * (v > 0.5) would make NaN an "open" command.
        let preset = Preset::load(Protocol::Starvla, None).unwrap();
        let err = to_env(&preset, vec![vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f64::NAN]]).unwrap_err().to_string();
        assert!(err.contains("the server returned a non-finite action") && err.contains("dim 6"), "{err}");
        assert!(to_env(&preset, vec![vec![0.0; 6]]).unwrap_err().to_string().contains("dimension 6"));
        assert!(to_env(&preset, vec![]).is_err());
        assert_eq!(to_env(&preset, vec![vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.9]]).unwrap()[0][6], -1.0);
    }
}
