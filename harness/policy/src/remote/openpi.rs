//! `openpi+ws://HOST:PORT`: openpi's websocket policy server (`openpi_client.websocket_client_policy`),
//! one msgpack observation per request ([`messages::openpi_request`]), each worker on its own
//! connection, the `actions` chunk back.

use anyhow::Result;
use rmpv::Value;

use super::messages;
use super::preset::Preset;
use super::Link;
use crate::{ActionChunk, Observation};

struct Client;

pub(super) fn start(_link: &Link, _preset: &Preset, _metadata: &Value) -> Result<Box<dyn super::Client>> {
    Ok(Box::new(Client))
}

impl super::Client for Client {
    fn act(&self, link: &Link, preset: &Preset, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        link.act_each(batch, |slot, obs| {
            let reply = link.call(slot, &messages::openpi_request(preset, obs)?)?;
            messages::openpi_reply(preset, &reply)
        })
    }
}
