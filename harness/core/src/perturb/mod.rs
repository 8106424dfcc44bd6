//! Perturbation families: the seven robustness axes of LIBERO-Plus, shared by the official
//! LIBERO-Plus instances ([`liberoplus`]), the harness's own seeded engine ([`native`]: parameters
//! drawn here, applied by the worker or, for [`noise`] and [`language`], here) and selection /
//! sampling over instances ([`sample`]); and the five of LIBERO-PRO ([`liberopro`]).

pub mod language;
pub mod liberoplus;
pub mod liberopro;
pub mod native;
pub mod noise;
pub mod sample;
pub mod sensor;

/// The harness's generator (crate::rng), named for what it does here.
pub use crate::rng::SplitMix64 as Rng;

use serde::{Deserialize, Serialize};

/// The exact perturbation of an instance, recorded with every episode (journal, recordings, `list
/// tasks --json`); a native one is also what the worker's `reset` applies.
#[derive(Debug, Clone, PartialEq, Deserialize, schemars::JsonSchema)]
#[serde(tag = "source")]
pub enum Perturbation {
    /// Drawn by the harness's own engine (suite fomo-plus).
    #[serde(rename = "fomo-plus")]
    Native(native::Instance),
    /// Encoded in an official LIBERO-Plus instance's name.
    #[serde(rename = "liberoplus")]
    Liberoplus(liberoplus::Encoded),
    /// A LIBERO-PRO instance: the perturbed folder its files come from.
    #[serde(rename = "liberopro")]
    Liberopro(liberopro::Perturbed),
}

impl Perturbation {
    pub fn family(&self) -> Family {
        match self {
            Perturbation::Native(n) => n.drawn.family,
            Perturbation::Liberoplus(e) => e.family,
            Perturbation::Liberopro(p) => p.family,
        }
    }

    /// Records what the worker reported doing to apply it.
    pub fn set_applied(&mut self, applied: serde_json::Value) {
        match self {
            Perturbation::Native(n) => n.applied = Some(applied),
            Perturbation::Liberoplus(e) => e.applied = Some(applied),
            // Nothing is applied on top of LIBERO-PRO's files.
            Perturbation::Liberopro(_) => {}
        }
    }
}

/// Written as one JSON object with its keys sorted, `source` among them: the bytes journals have
/// held since perturbations were recorded (serde_json's own map sorts its keys), so old and new
/// episode records and digests agree.
impl Serialize for Perturbation {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::Error;
        let (source, fields) = match self {
            Perturbation::Native(n) => ("fomo-plus", serde_json::to_value(n)),
            Perturbation::Liberoplus(e) => ("liberoplus", serde_json::to_value(e)),
            Perturbation::Liberopro(p) => ("liberopro", serde_json::to_value(p)),
        };
        let mut v = fields.map_err(S::Error::custom)?;
        v["source"] = source.into();
        v.serialize(s)
    }
}

/// One robustness axis: LIBERO-Plus' seven, then LIBERO-PRO's five, each in its paper's table order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Camera,
    Robot,
    Language,
    Light,
    Background,
    Noise,
    Layout,
    /// LIBERO-PRO: objects of another appearance (color, texture, scale).
    Object,
    /// LIBERO-PRO: objects at swapped or moved positions.
    Position,
    /// LIBERO-PRO: a paraphrased instruction.
    Semantic,
    /// LIBERO-PRO: another task in the same scene.
    Task,
    /// LIBERO-PRO: another workspace (table, room).
    Environment,
}

impl Family {
    pub const ALL: [Family; 12] = [
        Family::Camera,
        Family::Robot,
        Family::Language,
        Family::Light,
        Family::Background,
        Family::Noise,
        Family::Layout,
        Family::Object,
        Family::Position,
        Family::Semantic,
        Family::Task,
        Family::Environment,
    ];
    /// The LIBERO-Plus families (also the ones the harness's own engine draws).
    pub const LIBERO_PLUS: [Family; 7] =
        [Family::Camera, Family::Robot, Family::Language, Family::Light, Family::Background, Family::Noise, Family::Layout];
    /// LIBERO-PRO's five generalisation dimensions, in its leaderboard's column order.
    pub const LIBERO_PRO: [Family; 5] = [Family::Object, Family::Position, Family::Semantic, Family::Task, Family::Environment];

    pub fn key(self) -> &'static str {
        match self {
            Family::Camera => "camera",
            Family::Robot => "robot",
            Family::Language => "language",
            Family::Light => "light",
            Family::Background => "background",
            Family::Noise => "noise",
            Family::Layout => "layout",
            Family::Object => "object",
            Family::Position => "position",
            Family::Semantic => "semantic",
            Family::Task => "task",
            Family::Environment => "environment",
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
            Family::Object => "Object",
            Family::Position => "Position",
            Family::Semantic => "Semantic",
            Family::Task => "Task",
            Family::Environment => "Environment",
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

/// `--zero-shot` on `benchmark` (its name as written, e.g. "LIBERO-Plus"): refused for a policy whose
/// metadata declares training data of it. Entries are matched on their letters and digits, so
/// `libero_plus_mixdata` and "LIBERO-Plus" both count for LIBERO-Plus.
pub fn check_zero_shot(benchmark: &str, policy: &str, training_data: &[String]) -> anyhow::Result<()> {
    let letters = |s: &str| s.to_ascii_lowercase().chars().filter(char::is_ascii_alphanumeric).collect::<String>();
    let key = letters(benchmark);
    if let Some(d) = training_data.iter().find(|d| letters(d).contains(&key)) {
        anyhow::bail!(
            "--zero-shot: policy {policy} declares {benchmark} training data ({d:?}), so its {benchmark} numbers would not be zero-shot; \
             run without --zero-shot to evaluate it anyway (the manifest then says so)"
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_shot_refuses_the_benchmarks_own_training_data_by_its_letters() {
        let check = |b: &str, d: &[&str]| check_zero_shot(b, "p", &d.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert!(check("LIBERO-Plus", &["libero_spatial", "LIBERO-10"]).is_ok());
        let err = check("LIBERO-Plus", &["libero_plus_mixdata"]).unwrap_err().to_string();
        assert!(err.contains("declares LIBERO-Plus training data (\"libero_plus_mixdata\")"), "{err}");
        assert!(check("LIBERO-Plus", &["LIBERO-Plus"]).is_err());
        assert!(check("LIBERO-PRO", &["LIBERO-PRO object"]).is_err());
        assert!(check("LIBERO-PRO", &["libero_spatial", "LIBERO-Plus"]).is_ok());
    }

    /// Perturbations as journals recorded them before the type existed (one per fomo-plus family
    /// and four LIBERO-Plus instances, cut from episodes.jsonl of `run fomo-plus --sample 7` and
    /// `run libero-plus --zero-shot --sample 7` made with bf39879): each reads into its typed form
    /// and is written back byte for byte.
    #[test]
    fn recorded_perturbations_read_and_write_back_byte_for_byte() {
        let recorded = include_str!("../../../../tests/fixtures/perturbations.jsonl");
        let mut families = std::collections::BTreeSet::new();
        let mut sources = std::collections::BTreeSet::new();
        for line in recorded.lines() {
            let p: Perturbation = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
            assert_eq!(serde_json::to_string(&p).unwrap(), line);
            families.insert(p.family());
            sources.insert(match p {
                Perturbation::Native(n) => {
                    assert!(n.applied.is_some() || n.drawn.family == Family::Noise || n.drawn.family == Family::Language);
                    "fomo-plus"
                }
                Perturbation::Liberoplus(_) => "liberoplus",
                Perturbation::Liberopro(_) => "liberopro",
            });
        }
        assert_eq!(families.len(), 7);
        assert_eq!(sources.len(), 2);
        // A record of an unknown source is refused.
        let bad = recorded.lines().next().unwrap().replace("\"source\":\"fomo-plus\"", "\"source\":\"other\"");
        assert!(serde_json::from_str::<Perturbation>(&bad).is_err());
    }
}
