//! Test inputs shared by the golden tests against the peers' own code (tests/fixtures/peers/): the
//! observations those bytes were made from, rebuilt here from the same formulas and values.

use std::collections::BTreeMap;

use crate::image::Image;
use crate::{EpisodeKey, Observation};

fn dir(peer: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/peers").join(peer)
}

pub fn bytes(peer: &str, file: &str) -> Vec<u8> {
    std::fs::read(dir(peer).join(file)).unwrap_or_else(|e| panic!("{peer}/{file}: {e}"))
}

pub fn expected(peer: &str) -> serde_json::Value {
    serde_json::from_slice(&bytes(peer, "expected.json")).unwrap()
}

/// The 256×256 policy views (already rotated) of batch element `b`, as expected.json's `images` says.
fn pattern(b: u32, value: impl Fn(u32, u32, u32, u32) -> u32) -> Image {
    let mut data = Vec::with_capacity(256 * 256 * 3);
    for y in 0..256u32 {
        for x in 0..256u32 {
            for c in 0..3u32 {
                data.push((value(x, y, c, b) & 255) as u8);
            }
        }
    }
    Image::from_bytes(256, 256, data)
}

pub fn agentview(b: u32) -> Image {
    pattern(b, |x, y, c, b| 7 * x + 13 * y + 59 * c + 31 * b + ((x ^ y) & 15) * 9)
}

pub fn wrist(b: u32) -> Image {
    pattern(b, |x, y, c, b| 5 * x + 3 * y * y + 17 * c + 11 * b + ((x * y) >> 3))
}

/// float64 values stored as little-endian hex, so no decimal round trip can change a bit.
pub fn f64s(hex_le: &str) -> Vec<f64> {
    hex::decode(hex_le).unwrap().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
}

pub fn f32s(hex_le: &str) -> Vec<f32> {
    hex::decode(hex_le).unwrap().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

pub fn proprio_zero() -> BTreeMap<String, Vec<f64>> {
    BTreeMap::new()
}

pub fn observation(b: u32, instruction: &str, proprio: BTreeMap<String, Vec<f64>>) -> Observation {
    Observation {
        episode: EpisodeKey { suite: "libero_goal".into(), task_index: 0, trial: b, init_state_index: 0, seed: 7 },
        step: 0,
        instruction: instruction.into(),
        images: BTreeMap::from([("agentview".to_string(), agentview(b)), ("robot0_eye_in_hand".to_string(), wrist(b))]),
        proprio,
    }
}
