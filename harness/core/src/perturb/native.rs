//! The harness's own perturbation engine (suite `fomo-plus`): every LIBERO task x family x severity
//! 1-5 is one instance, whose exact parameters are drawn here from the run seed and the instance's
//! name, recorded with every episode, and applied by the worker (camera, robot, light, background,
//! layout: bridge_py/fomo_bridge/perturb.py) or in the harness (noise: [`super::noise`], language:
//! [`super::language`]). docs/perturbations.md describes each family and its severity scale.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::noise::NoiseKind;
use super::{language, Family, Perturbation, Rng};
use crate::catalog::TaskEntry;

/// `[perturbations]` of a suite file.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PerturbationSpec {
    /// Families to instantiate, in table order.
    pub families: Vec<Family>,
    /// Severity levels (1 mild .. 5 severe) to instantiate per family.
    pub severities: Vec<u8>,
    /// The camera the Camera family moves (the wrist camera moves with the arm and is left alone).
    #[serde(default = "agentview")]
    pub camera: String,
}

/// Small graspable LIBERO objects (all in the registry's asset tree). A category the scene already
/// has is skipped by the worker, so an instruction never becomes ambiguous.
const DISTRACTORS: &[&str] = &[
    "alphabet_soup",
    "bbq_sauce",
    "butter",
    "chocolate_pudding",
    "cookies",
    "cream_cheese",
    "ketchup",
    "milk",
    "orange_juice",
    "salad_dressing",
    "tomato_sauce",
];

fn agentview() -> String {
    "agentview".into()
}

impl PerturbationSpec {
    pub fn validate(&self) -> anyhow::Result<()> {
        if self.families.is_empty() || self.severities.is_empty() {
            anyhow::bail!("[perturbations] needs at least one family and one severity");
        }
        if let Some(s) = self.severities.iter().find(|s| !(1..=5).contains(*s)) {
            anyhow::bail!("[perturbations] severity {s} is not in 1..5");
        }
        if let Some(f) = self.families.iter().find(|f| !Family::LIBERO_PLUS.contains(f)) {
            anyhow::bail!(
                "[perturbations] family {f} is LIBERO-PRO's (its instances are its files); the engine draws {}",
                Family::LIBERO_PLUS.map(Family::key).join(", ")
            );
        }
        Ok(())
    }
}

fn round(x: f64, digits: i32) -> f64 {
    let m = 10f64.powi(digits);
    (x * m).round() / m
}

/// One instance of the engine: its family and severity and the parameters drawn for them. The
/// worker applies camera, robot, light, background and layout; the harness noise and language.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Drawn {
    pub family: Family,
    pub severity: u8,
    /// The parameters, under the family's key (`{"camera": {...}}`).
    #[serde(flatten)]
    pub params: Params,
}

/// The parameters of one family (docs/perturbations.md says what each one does).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Params {
    Camera(Camera),
    Robot(Robot),
    Language(Language),
    Light(Light),
    Background(Background),
    Noise(Noise),
    Layout(Layout),
}

/// Moves one camera about its look-at point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Camera {
    pub name: String,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    pub distance_scale: f64,
    pub fovy_delta_deg: f64,
}

/// Offsets the robot's initial joint angles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Robot {
    pub joint_offset: Vec<f64>,
    pub norm_rad: f64,
}

/// Rewrites the instruction (applied by the harness: the policy's prompt).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Language {
    pub instruction: String,
    pub rules: Vec<String>,
}

/// Scales, tints and turns the scene's lights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Light {
    pub diffuse_scale: f64,
    pub color: Vec<f64>,
    pub direction_deg: f64,
    pub ambient_delta: f64,
    pub shadows: bool,
}

/// Tints floor, wall and table, with a procedural texture from severity 3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Background {
    pub floor_rgba: Vec<f64>,
    pub wall_rgba: Vec<f64>,
    pub table_rgba: Vec<f64>,
    /// checker | stripes | noise; null below severity 3.
    pub texture: Option<String>,
    pub texture_mix: f64,
    pub texture_seed: u64,
}

/// Sensor noise on the policy's images (applied by the harness, [`super::noise`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Noise {
    pub kind: NoiseKind,
    pub severity: u8,
    pub seed: u64,
}

/// Displaces the task's objects and adds distractors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Layout {
    pub displacement_m: f64,
    pub direction_deg: f64,
    pub fallback_index: u64,
    // The distractors came a few commits after the engine (ef748d3): runs made before read as none.
    #[serde(default)]
    pub distractors: u8,
    #[serde(default)]
    pub distractor_categories: Vec<String>,
    #[serde(default)]
    pub distractor_points: Vec<[f64; 2]>,
}

/// The parameters of one (family, severity), drawn from `rng`. Severity scales are linear in s.
pub fn draw(family: Family, severity: u8, spec: &PerturbationSpec, instruction: &str, rng: &mut Rng) -> Params {
    let s = severity as f64;
    match family {
        Family::Camera => Params::Camera(Camera {
            name: spec.camera.clone(),
            azimuth_deg: round(rng.sign() * 4.0 * s * rng.range(0.75, 1.25), 3),
            elevation_deg: round(rng.sign() * 1.5 * s * rng.range(0.5, 1.0), 3),
            distance_scale: round(1.0 + rng.sign() * 0.04 * s * rng.range(0.5, 1.0), 4),
            fovy_delta_deg: round(rng.sign() * 1.5 * s * rng.range(0.5, 1.0), 3),
        }),
        Family::Robot => {
            // A random direction in joint space, 0.03 s rad long (s = 3 is the 0.1 rad of upstream's
            // variants 1-100; its 101-500 are 0.2-0.5 rad).
            let v: Vec<f64> = (0..7).map(|_| rng.next_normal()).collect();
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
            Params::Robot(Robot { joint_offset: v.iter().map(|x| round(0.03 * s * x / n, 6)).collect(), norm_rad: round(0.03 * s, 4) })
        }
        Family::Language => {
            let (instruction, rules) = language::rewrite(instruction, severity, rng);
            Params::Language(Language { instruction, rules })
        }
        Family::Light => {
            let brighter = rng.sign() > 0.0;
            let scale = if brighter { 1.0 + 0.2 * s } else { 1.0 / (1.0 + 0.3 * s) };
            let color: Vec<f64> = (0..3).map(|_| round(1.0 + 0.06 * s * rng.range(-1.0, 1.0), 4)).collect();
            Params::Light(Light {
                diffuse_scale: round(scale, 4),
                color,
                direction_deg: round(rng.sign() * 6.0 * s * rng.range(0.5, 1.0), 3),
                ambient_delta: round(rng.sign() * 0.03 * s, 4),
                shadows: severity >= 3,
            })
        }
        Family::Background => {
            let mut tint = || {
                let target: Vec<f64> = (0..3).map(|_| rng.next_f64()).collect();
                let mix = 0.15 * s;
                let mut rgba: Vec<f64> = target.iter().map(|t| round(1.0 - mix + mix * t, 4)).collect();
                rgba.push(1.0);
                rgba
            };
            let (floor_rgba, wall_rgba, table_rgba) = (tint(), tint(), tint());
            let texture = (severity >= 3).then(|| rng.pick(&["checker", "stripes", "noise"]).to_string());
            Params::Background(Background {
                floor_rgba,
                wall_rgba,
                table_rgba,
                texture,
                texture_mix: round(0.15 * (s - 2.0).max(0.0), 3),
                texture_seed: rng.next_u64() % (1 << 31),
            })
        }
        Family::Noise => {
            let kind = *rng.pick(&NoiseKind::ALL);
            Params::Noise(Noise { kind, severity, seed: rng.next_u64() % (1 << 53) })
        }
        Family::Layout => {
            let mut categories = DISTRACTORS.to_vec();
            rng.shuffle(&mut categories);
            let points: Vec<[f64; 2]> = (0..24).map(|_| [round(rng.next_f64(), 4), round(rng.next_f64(), 4)]).collect();
            Params::Layout(Layout {
                displacement_m: round(0.015 * s, 4),
                direction_deg: round(rng.range(0.0, 360.0), 3),
                fallback_index: rng.next_u64() % 64,
                // Distractors from LIBERO's own object set: none at s1-2, one at s3-4, two at s5.
                distractors: [0, 0, 1, 1, 2][severity.clamp(1, 5) as usize - 1],
                distractor_categories: categories.into_iter().map(str::to_string).collect(),
                distractor_points: points,
            })
        }
        other => unreachable!("PerturbationSpec::validate admits the LIBERO-Plus families only, not {other}"),
    }
}

/// The instances of one member suite: base task i, family f (position fi in the spec), severity
/// position si get index `(i * families + fi) * severities + si`, and the name
/// `BASE__FAMILY_sS`. Parameters depend on (seed, suite, base task, family, severity) only.
pub fn expand(suite: &str, base: &[TaskEntry], spec: &PerturbationSpec, seed: u64) -> Vec<TaskEntry> {
    let (nf, ns) = (spec.families.len(), spec.severities.len());
    let mut out = Vec::with_capacity(base.len() * nf * ns);
    for t in base {
        for (fi, &family) in spec.families.iter().enumerate() {
            for (si, &severity) in spec.severities.iter().enumerate() {
                let mut rng = Rng::for_stream(seed, &format!("{suite}/{}/{}/{severity}", t.index, family.key()));
                let params = draw(family, severity, spec, &t.instruction, &mut rng);
                let mut e = t.clone();
                e.index = (t.index * nf + fi) * ns + si;
                e.name = format!("{}__{}_s{severity}", t.name, family.key());
                e.family = Some(family);
                e.difficulty = Some(severity);
                e.prompt = match &params {
                    Params::Language(l) => Some(l.instruction.clone()),
                    _ => None,
                };
                e.base = Some(crate::catalog::BaseTask { index: t.index, name: t.name.clone() });
                e.perturbation = Some(Perturbation::Native(Instance { drawn: Drawn { family, severity, params }, applied: None }));
                out.push(e);
            }
        }
    }
    out
}

/// A native instance as the journal records it: what was drawn, and what the worker reported
/// doing to apply it (objects moved, camera pose, ...), in its own words.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Instance {
    #[serde(flatten)]
    pub drawn: Drawn,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub applied: Option<serde_json::Value>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> PerturbationSpec {
        PerturbationSpec { families: Family::LIBERO_PLUS.to_vec(), severities: vec![1, 2, 3, 4, 5], camera: agentview() }
    }

    fn base() -> Vec<TaskEntry> {
        vec![
            TaskEntry::new(0, "put_the_bowl_on_the_plate", "put the bowl on the plate", 50),
            TaskEntry::new(1, "turn_on_the_stove", "turn on the stove", 50),
        ]
    }

    #[test]
    fn expansion_indexes_names_and_is_seeded() {
        let a = expand("libero_goal", &base(), &spec(), 7);
        assert_eq!(a.len(), 2 * 7 * 5);
        assert!(a.iter().enumerate().all(|(i, t)| t.index == i), "indices are positions");
        assert_eq!(a[36].name, "turn_on_the_stove__camera_s2");
        assert_eq!(a[36].base.as_ref().unwrap().index, 1);
        assert_eq!(a, expand("libero_goal", &base(), &spec(), 7), "same seed, same parameters");
        let b = expand("libero_goal", &base(), &spec(), 8);
        assert_ne!(a[36].perturbation, b[36].perturbation, "another seed draws other parameters");
        // Parameters of an instance do not depend on which other families the suite lists.
        let only = PerturbationSpec { families: vec![Family::Camera], ..spec() };
        let c = expand("libero_goal", &base(), &only, 7);
        assert_eq!(c[6].perturbation, a[36].perturbation);
    }

    #[test]
    fn severity_scales_the_parameters() {
        let t = &base()[0];
        let drawn = |f: Family, s: u8| draw(f, s, &spec(), &t.instruction, &mut Rng::for_stream(1, "x"));
        let at = |f: Family, s: u8| serde_json::to_value(drawn(f, s)).unwrap();
        let az = |s| at(Family::Camera, s)["camera"]["azimuth_deg"].as_f64().unwrap().abs();
        assert!(az(5) > az(1));
        assert_eq!(at(Family::Robot, 5)["robot"]["norm_rad"], 0.15);
        assert!(
            at(Family::Layout, 4)["layout"]["displacement_m"].as_f64().unwrap()
                > at(Family::Layout, 1)["layout"]["displacement_m"].as_f64().unwrap()
        );
        assert!(
            at(Family::Background, 2)["background"]["texture"].is_null() && at(Family::Background, 5)["background"]["texture"].is_string()
        );
        assert_ne!(at(Family::Language, 3)["language"]["instruction"], "put the bowl on the plate");
        let noise = Perturbation::Native(Instance {
            drawn: Drawn { family: Family::Noise, severity: 2, params: drawn(Family::Noise, 2) },
            applied: None,
        });
        let robot = Perturbation::Native(Instance {
            drawn: Drawn { family: Family::Robot, severity: 2, params: drawn(Family::Robot, 2) },
            applied: None,
        });
        let noise_of = |p: Perturbation| {
            let mut task = t.clone();
            task.perturbation = Some(p);
            crate::perturb::sensor::SensorNoise::of("libero_goal", &task, 7, 0).map(|n| n.corruption)
        };
        assert!(matches!(noise_of(noise), Some(crate::perturb::sensor::Corruption::Native { severity: 2, .. })));
        assert_eq!(noise_of(robot), None);
    }
}
