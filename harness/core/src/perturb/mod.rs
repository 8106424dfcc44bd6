//! Perturbation families: the seven robustness axes of LIBERO-Plus, shared by the official
//! LIBERO-Plus instances ([`liberoplus`]), the harness's own seeded engine ([`native`]: parameters
//! drawn here, applied by the worker or, for [`noise`] and [`language`], here) and selection /
//! sampling over instances ([`sample`]).

pub mod language;
pub mod liberoplus;
pub mod native;
pub mod noise;
pub mod sample;

/// The harness's generator (crate::rng), named for what it does here.
pub use crate::rng::SplitMix64 as Rng;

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
        Family::ALL
            .into_iter()
            .find(|f| f.key() == s.trim().to_ascii_lowercase())
            .ok_or_else(|| format!("unknown perturbation family {s:?}; known: {}", Family::ALL.map(Family::key).join(", ")))
    }
}

impl std::fmt::Display for Family {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}
