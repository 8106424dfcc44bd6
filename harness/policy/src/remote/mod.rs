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
pub mod openvla;
#[cfg(test)]
mod peer_fixtures;
pub mod preset;
pub mod starvla;
pub mod transport;
pub mod vlaeval;

use std::sync::Mutex;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use rmpv::Value;

use self::preset::{Preset, Protocol};
use self::transport::{CallError, Http, Timeouts, Ws, ZmqReq};
use super::actions::{self, ActionStats, NormMode, Unnormalizer};
use super::{ActionChunk, Observation, Policy, PolicySpec};

enum Conn {
    Ws(Ws),
    Zmq(ZmqReq),
    Http(Http),
}

pub struct RemotePolicy {
    spec: PolicySpec,
    preset: Preset,
    url: String,
    timeouts: Timeouts,
    pool: Vec<Mutex<Option<Conn>>>,
    unnormalize: Option<Unnormalizer>,
    server_metadata: Value,
    /// GR00T: the array wire and modality config settled before any episode.
    gr00t: Option<gr00t::Handshake>,
    /// StarVLA: what its metadata announced (chunk size, un-normalization keys).
    starvla: Option<starvla::Session>,
}

/// Recognizes `KIND+SCHEME://HOST:PORT`; None when the spec is not a remote policy.
pub fn parse_spec(spec: &str) -> Option<Result<(Protocol, String)>> {
    if let Some(parsed) = openvla::parse_spec(spec) {
        return Some(parsed.map(|url| (Protocol::Openvla, url)));
    }
    let (kind, url) = spec.split_once('+')?;
    let parsed = match kind {
        "openpi" | "starvla" => url
            .strip_prefix("ws://")
            .map(|hp| (if kind == "openpi" { Protocol::Openpi } else { Protocol::Starvla }, format!("ws://{hp}")))
            .ok_or_else(|| anyhow!("{kind} servers speak websocket: use {kind}+ws://HOST:PORT, not {spec:?}")),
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
    /// Loads the preset and connects once, so a wrong address fails the run before any episode.
    pub fn connect(spec: &str, protocol: Protocol, url: String, opts: &RemoteOptions) -> Result<Self> {
        let preset = Preset::load(protocol, opts.config)?;
        let unnormalize = match (&preset.starvla, protocol) {
            (Some(s), Protocol::Starvla) if !s.statistics.is_empty() => Some(starvla_unnormalizer(s)?),
            _ => None,
        };
        let timeouts = Timeouts { connect: opts.connect_timeout, request: opts.request_timeout };
        let one_per_request = matches!(protocol, Protocol::Openpi | Protocol::Openvla);
        let pool_size = if one_per_request { opts.workers.max(1) } else { 1 };
        let pool: Vec<Mutex<Option<Conn>>> = (0..pool_size).map(|_| Mutex::new(None)).collect();
        let mut first = open(protocol, &url, preset.api_key.as_deref(), &timeouts).map_err(|e| anyhow!("{e}"))?;
        let server_metadata = match &first {
            Conn::Ws(ws) => ws.metadata.clone(),
            Conn::Zmq(_) | Conn::Http(_) => Value::Nil,
        };
        let gr00t = match &mut first {
            Conn::Zmq(z) => {
                let asked =
                    z.call(codec::encode(&gr00t::modality_config_request(&preset)), timeouts.request).map_err(|e| anyhow!("{e}"))?;
                let reply = codec::decode(&asked).context("the GR00T server's answer to get_modality_config")?;
                Some(gr00t::handshake(&preset, &reply)?)
            }
            Conn::Ws(_) | Conn::Http(_) => None,
        };
        let starvla = (protocol == Protocol::Starvla).then(|| starvla::Session::from_metadata(&server_metadata, &preset)).transpose()?;
        *pool[0].lock().unwrap() = Some(first);
        let chunk_len = starvla.as_ref().and_then(|s| s.action_chunk_size).unwrap_or(preset.replan_every);
        let spec = PolicySpec {
            name: spec.to_string(),
            cameras: preset.cameras.iter().map(|(cam, _)| cam.clone()).collect(),
            image_size: preset.image_size,
            chunk_len,
            action_dim: preset.action_dim,
            max_batch: opts.workers.max(1),
            resize: Some(preset.resize),
            training_data: preset.training_data.clone(),
            runs_in_worker: false,
        };
        Ok(RemotePolicy { spec, preset, url, timeouts, pool, unnormalize, server_metadata, gr00t, starvla })
    }

    /// One msgpack request on pool slot `slot`, its reply decoded.
    fn call(&self, slot: usize, payload: &[u8]) -> Result<Value, CallError> {
        let bytes = self.call_raw(slot, payload)?;
        codec::decode(&bytes).map_err(|e| CallError::Server(format!("unreadable reply: {e:#}")))
    }

    /// One request on pool slot `slot`; a broken connection is reopened and the request sent once more.
    fn call_raw(&self, slot: usize, payload: &[u8]) -> Result<Vec<u8>, CallError> {
        let mut guard = self.pool[slot].lock().unwrap();
        for attempt in 0..2 {
            if guard.is_none() {
                *guard = Some(open(self.preset.protocol, &self.url, self.preset.api_key.as_deref(), &self.timeouts)?);
            }
            let result = match guard.as_mut().expect("connected above") {
                Conn::Ws(ws) => ws.call(payload.to_vec(), self.timeouts.request),
                Conn::Zmq(z) => z.call(payload.to_vec(), self.timeouts.request),
                Conn::Http(h) => {
                    let reply = h.post_json(openvla::ROUTE, payload, self.timeouts.request);
                    if h.is_closed() {
                        *guard = None;
                    }
                    reply.and_then(|r| match r.status {
                        200 => Ok(r.body),
                        status => Err(CallError::Server(format!("HTTP {status}: {}", openvla::snippet(&r.body)))),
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

    fn act_openpi(&self, slot: usize, obs: &Observation) -> Result<ActionChunk> {
        let request = messages::openpi_request(&self.preset, obs)?;
        let reply = self.call(slot, &codec::encode(&request))?;
        self.finish(messages::openpi_reply(&self.preset, &reply)?)
    }

    fn act_openvla(&self, slot: usize, obs: &Observation) -> Result<ActionChunk> {
        let body = self.call_raw(slot, &openvla::request(&self.preset, obs)?)?;
        self.finish(openvla::reply(&self.preset, &body)?)
    }

    fn act_starvla(&self, batch: &[Observation]) -> Result<Vec<ActionChunk>> {
        let session = self.starvla.as_ref().expect("a StarVLA client has its session");
        let request = messages::starvla_request(&self.preset, batch, session.unnorm_key_sent.as_ref())?;
        let reply = self.call(0, &codec::encode(&request))?;
        let (chunks, normalized) = messages::starvla_reply(&self.preset, &reply, batch.len())?;
        chunks
            .into_iter()
            .map(|chunk| {
                let mut chunk = if normalized {
                    let u = self.unnormalize.as_ref().ok_or_else(|| {
                        anyhow!("the server returns normalized_actions; give its dataset_statistics.json as [starvla] statistics in --policy-config")
                    })?;
                    u.apply(chunk)?
                } else {
                    chunk
                };
                messages::starvla_as_float32(&mut chunk);
                self.finish(chunk)
            })
            .collect()
    }

    fn act_gr00t(&self, batch: &[Observation]) -> Result<Vec<ActionChunk>> {
        let wire = self.gr00t.as_ref().expect("a GR00T client has its handshake").wire;
        let request = gr00t::request(&self.preset, batch, wire)?;
        let reply = self.call(0, &codec::encode(&request))?;
        gr00t::reply(&self.preset, &reply, batch.len())?.into_iter().map(|c| self.finish(c)).collect()
    }

    fn finish(&self, chunk: ActionChunk) -> Result<ActionChunk> {
        to_env(&self.preset, chunk)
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
        let fan_out = |r: Result<Vec<ActionChunk>>| match r {
            Ok(chunks) => chunks.into_iter().map(Ok).collect(),
            Err(e) => batch.iter().map(|_| Err(anyhow!("{e:#}"))).collect(),
        };
        match self.preset.protocol {
            Protocol::Openpi => self.act_each(batch, |slot, obs| self.act_openpi(slot, obs)),
            Protocol::Openvla => self.act_each(batch, |slot, obs| self.act_openvla(slot, obs)),
            Protocol::Starvla => fan_out(self.act_starvla(batch)),
            Protocol::Gr00t => fan_out(self.act_gr00t(batch)),
        }
    }

    fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "server": self.url,
            "preset": self.preset,
            "server_metadata": self.server_metadata.to_string(),
            "gr00t": self.gr00t,
            "starvla": self.starvla,
            "connections": self.pool.len(),
            "connect_timeout_s": self.timeouts.connect.as_secs_f64(),
            "request_timeout_s": self.timeouts.request.as_secs_f64(),
        })
    }
}

fn open(protocol: Protocol, url: &str, api_key: Option<&str>, t: &Timeouts) -> Result<Conn, CallError> {
    Ok(match protocol {
        Protocol::Openpi | Protocol::Starvla => Conn::Ws(Ws::connect(url, api_key, t)?),
        Protocol::Gr00t => Conn::Zmq(ZmqReq::connect(url, t)?),
        Protocol::Openvla => Conn::Http(Http::connect(url, t)?),
    })
}

/// StarVLA's client-side un-normalization (`BaseModelClient.unnormalize_actions`).
fn starvla_unnormalizer(s: &preset::StarvlaSettings) -> Result<Unnormalizer> {
    let stats = ActionStats::load(std::path::Path::new(&s.statistics), Some(&s.unnorm_key))?;
    let mode: NormMode = s.normalization.parse()?;
    Unnormalizer::starvla(&stats, mode)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        assert_eq!(parse_spec("openpi+ws://127.0.0.1:8000").unwrap().unwrap(), (Protocol::Openpi, "ws://127.0.0.1:8000".into()));
        assert_eq!(parse_spec("gr00t+zmq://localhost:5555").unwrap().unwrap(), (Protocol::Gr00t, "tcp://localhost:5555".into()));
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
