//! Perturbation families: the seven robustness axes of LIBERO-Plus, shared by the official
//! LIBERO-Plus instances ([`liberoplus`]), the harness's own seeded engine ([`native`]: parameters
//! drawn here, applied by the worker or, for [`noise`] and [`language`], here) and selection /
//! sampling over instances ([`sample`]).

pub mod language;
pub mod liberoplus;
pub mod native;
pub mod noise;
pub mod sample;

/// splitmix64: tiny, and its sequence is fixed forever (samples and perturbation parameters must not
/// change with a crate bump).
pub struct Rng(pub u64);

impl Rng {
    /// A generator for one named stream (e.g. "libero_goal/3/camera/2") of a run seed.
    pub fn for_stream(seed: u64, stream: &str) -> Rng {
        // FNV-1a over the stream name, mixed with the seed.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in stream.bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
        let mut r = Rng(seed ^ h);
        r.next();
        r
    }

    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// -1 or +1.
    pub fn sign(&mut self) -> f64 {
        if self.next() & 1 == 0 {
            -1.0
        } else {
            1.0
        }
    }

    /// Standard normal (Box-Muller).
    pub fn gauss(&mut self) -> f64 {
        let u = self.f64().max(1e-300);
        let v = self.f64();
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[(self.next() % items.len() as u64) as usize]
    }

    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = (self.next() % (i as u64 + 1)) as usize;
            v.swap(i, j);
        }
    }
}

use serde::{Deserialize, Serialize};

/// One robustness axis. The order is the paper's table order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Camera,
    Robot,
    Language,
    Light,
    Background,
    Noise,
    Layout,
}

impl Family {
    pub const ALL: [Family; 7] =
        [Family::Camera, Family::Robot, Family::Language, Family::Light, Family::Background, Family::Noise, Family::Layout];

    pub fn key(self) -> &'static str {
        match self {
            Family::Camera => "camera",
            Family::Robot => "robot",
            Family::Language => "language",
            Family::Light => "light",
            Family::Background => "background",
            Family::Noise => "noise",
            Family::Layout => "layout",
        }
    }

    /// The column header used in the paper's table.
    pub fn label(self) -> &'static str {
        match self {
            Family::Camera => "Camera",
            Family::Robot => "Robot",
            Family::Language => "Language",
            Family::Light => "Light",
            Family::Background => "Background",
            Family::Noise => "Noise",
            Family::Layout => "Layout",
        }
    }
}

impl std::str::FromStr for Family {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Family::ALL.into_iter().find(|f| f.key() == s.trim().to_ascii_lowercase()).ok_or_else(|| {
            format!("unknown perturbation family {s:?}; known: {}", Family::ALL.map(Family::key).join(", "))
        })
    }
}

impl std::fmt::Display for Family {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}
