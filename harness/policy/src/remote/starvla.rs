//! What a StarVLA server announces in its handshake metadata (`deployment/model_server/
//! policy_wrapper.py::metadata`) and what fomo-eval does with it, settled before any episode:
//! the chunk length to replan at, and which dataset's statistics un-normalize the actions.

use anyhow::{anyhow, bail, Result};
use rmpv::Value;
use serde::Serialize;

use super::codec::get;
use super::preset::{Preset, StarvlaSettings};
use super::{fan_out, messages, Link};
use crate::actions::{ActionStats, NormMode, Unnormalizer};
use crate::{ActionChunk, Observation};

#[derive(Debug, Clone, Serialize)]
pub struct Session {
    /// A current server (its metadata lists `available_unnorm_keys`) un-normalizes itself and takes
    /// `unnorm_key` in every request; an older one answers `normalized_actions`.
    pub server_unnormalizes: bool,
    /// `action_chunk_size` from the metadata: the replanning period unless `--replan-every` is given.
    pub action_chunk_size: Option<usize>,
    /// The `unnorm_key` field of every request (None: not sent; Nil: sent empty, the server's default).
    #[serde(serialize_with = "value_as_string")]
    pub unnorm_key_sent: Option<Value>,
    /// The dataset whose statistics un-normalize the actions, wherever that happens.
    pub unnorm_key: Option<String>,
}

fn value_as_string<S: serde::Serializer>(v: &Option<Value>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        None => s.serialize_none(),
        Some(v) => s.serialize_some(&v.to_string()),
    }
}

impl Session {
    /// The key comes from the preset / `--policy-config` (`[starvla] unnorm_key`), else from the
    /// server's `default_unnorm_key` (or its only dataset), as StarVLA's own client leaves it to
    /// the server; a server with several datasets and no default is refused here, not per request.
    pub fn from_metadata(metadata: &Value, preset: &Preset) -> Result<Session> {
        let configured = preset.starvla.as_ref().map(|s| s.unnorm_key.clone()).filter(|k| !k.is_empty());
        let action_chunk_size = get(metadata, "action_chunk_size").and_then(Value::as_u64).filter(|&n| n > 0).map(|n| n as usize);
        let Some(available) = get(metadata, "available_unnorm_keys").and_then(Value::as_array) else {
            return Ok(Session { server_unnormalizes: false, action_chunk_size, unnorm_key_sent: None, unnorm_key: configured });
        };
        let available: Vec<String> = available.iter().filter_map(|k| k.as_str().map(str::to_string)).collect();
        let default = get(metadata, "default_unnorm_key").and_then(Value::as_str).map(str::to_string);
        let (sent, key) = match configured {
            Some(k) => {
                if !available.is_empty() && !available.contains(&k) {
                    bail!("[starvla] unnorm_key {k:?} is not one the StarVLA server serves ({})", available.join(", "));
                }
                (Value::from(k.as_str()), Some(k))
            }
            None => match default.or_else(|| (available.len() == 1).then(|| available[0].clone())) {
                Some(d) => (Value::Nil, Some(d)),
                None => bail!(
                    "the StarVLA server serves several datasets ({}) and announces no default_unnorm_key: name one as [starvla] unnorm_key in --policy-config",
                    available.join(", ")
                ),
            },
        };
        Ok(Session { server_unnormalizes: true, action_chunk_size, unnorm_key_sent: Some(sent), unnorm_key: key })
    }
}

/// The StarVLA client: the whole batch in one request, the session settled from the server's
/// metadata, actions un-normalized here when an older server answers `normalized_actions`.
struct Client {
    session: Session,
    unnormalize: Option<Unnormalizer>,
}

pub(super) fn start(_link: &Link, preset: &Preset, metadata: &Value) -> Result<Box<dyn super::Client>> {
    let unnormalize = match &preset.starvla {
        Some(s) if !s.statistics.is_empty() => Some(unnormalizer(s)?),
        _ => None,
    };
    Ok(Box::new(Client { session: Session::from_metadata(metadata, preset)?, unnormalize }))
}

/// StarVLA's client-side un-normalization (`BaseModelClient.unnormalize_actions`).
fn unnormalizer(s: &StarvlaSettings) -> Result<Unnormalizer> {
    let stats = ActionStats::load(std::path::Path::new(&s.statistics), Some(&s.unnorm_key))?;
    let mode: NormMode = s.normalization.parse()?;
    Unnormalizer::starvla(&stats, mode)
}

impl Client {
    fn act_batch(&self, link: &Link, preset: &Preset, batch: &[Observation]) -> Result<Vec<ActionChunk>> {
        let request = messages::starvla_request(preset, batch, self.session.unnorm_key_sent.as_ref())?;
        let reply = link.call(0, &request)?;
        let (chunks, normalized) = messages::starvla_reply(preset, &reply, batch.len())?;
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
                Ok(chunk)
            })
            .collect()
    }
}

impl super::Client for Client {
    fn act(&self, link: &Link, preset: &Preset, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        fan_out(batch, self.act_batch(link, preset, batch))
    }

    fn chunk_len(&self) -> Option<usize> {
        self.session.action_chunk_size
    }

    fn details(&self) -> Option<(&'static str, serde_json::Value)> {
        Some(("starvla", serde_json::to_value(&self.session).expect("a session serializes")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::remote::codec;
    use crate::remote::peer_fixtures as peers;
    use crate::remote::preset::Protocol;

    fn meta(entries: Vec<(&str, Value)>) -> Value {
        codec::str_map(entries)
    }

    fn preset_with_key(key: &str) -> Preset {
        let mut p = Preset::load(Protocol::Starvla, None).unwrap();
        p.starvla.as_mut().unwrap().unnorm_key = key.into();
        p
    }

    #[test]
    fn the_peer_servers_metadata_sets_chunk_and_key() {
        let metadata = codec::decode(&peers::bytes("starvla", "metadata.msgpack")).unwrap();
        let s = Session::from_metadata(&metadata, &preset_with_key("")).unwrap();
        assert_eq!((s.server_unnormalizes, s.action_chunk_size), (true, Some(8)));
        assert_eq!((s.unnorm_key_sent, s.unnorm_key.as_deref()), (Some(Value::Nil), Some("libero_goal_no_noops")));
        let s = Session::from_metadata(&metadata, &preset_with_key("libero_goal_no_noops")).unwrap();
        assert_eq!(s.unnorm_key_sent, Some(Value::from("libero_goal_no_noops")));
    }

    #[test]
    fn ambiguous_or_unknown_keys_are_refused() {
        let several = meta(vec![
            ("available_unnorm_keys", Value::Array(vec![Value::from("a"), Value::from("b")])),
            ("default_unnorm_key", Value::Nil),
        ]);
        let err = Session::from_metadata(&several, &preset_with_key("")).unwrap_err().to_string();
        assert!(err.contains("several datasets (a, b)"), "{err}");
        assert!(Session::from_metadata(&several, &preset_with_key("c"))
            .unwrap_err()
            .to_string()
            .contains("not one the StarVLA server serves"));
        assert_eq!(Session::from_metadata(&several, &preset_with_key("b")).unwrap().unnorm_key.as_deref(), Some("b"));
    }

    #[test]
    fn older_servers_get_no_key_and_keep_the_preset_chunk() {
        let s = Session::from_metadata(&Value::Nil, &preset_with_key("x")).unwrap();
        assert_eq!((s.server_unnormalizes, s.action_chunk_size, s.unnorm_key_sent), (false, None, None));
    }
}
