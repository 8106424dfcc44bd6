//! The harness's own perturbation engine (suite `fomo-plus`): every LIBERO task x family x severity
//! 1-5 is one instance, whose exact parameters are drawn here from the run seed and the instance's
//! name, recorded with every episode, and applied by the worker (camera, robot, light, background,
//! layout: bridge_py/fomo_bridge/perturb.py) or in the harness (noise: [`super::noise`], language:
//! [`super::language`]). docs/perturbations.md describes each family and its severity scale.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::noise::NoiseKind;
use super::{language, Family, Rng};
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
        Ok(())
    }
}

fn round(x: f64, digits: i32) -> f64 {
    let m = 10f64.powi(digits);
    (x * m).round() / m
}

/// The parameters of one (family, severity), drawn from `rng`. Severity scales are linear in s.
pub fn draw(family: Family, severity: u8, spec: &PerturbationSpec, instruction: &str, rng: &mut Rng) -> Value {
    let s = severity as f64;
    match family {
        Family::Camera => json!({ "camera": {
            "name": spec.camera,
            "azimuth_deg": round(rng.sign() * 4.0 * s * rng.range(0.75, 1.25), 3),
            "elevation_deg": round(rng.sign() * 1.5 * s * rng.range(0.5, 1.0), 3),
            "distance_scale": round(1.0 + rng.sign() * 0.04 * s * rng.range(0.5, 1.0), 4),
            "fovy_delta_deg": round(rng.sign() * 1.5 * s * rng.range(0.5, 1.0), 3),
        }}),
        Family::Robot => {
            // A random direction in joint space, 0.03 s rad long (s = 3 is upstream's 0.1 rad).
            let v: Vec<f64> = (0..7).map(|_| rng.next_normal()).collect();
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
            json!({ "robot": { "joint_offset": v.iter().map(|x| round(0.03 * s * x / n, 6)).collect::<Vec<_>>(), "norm_rad": round(0.03 * s, 4) } })
        }
        Family::Language => {
            let (text, rules) = language::rewrite(instruction, severity, rng);
            json!({ "language": { "instruction": text, "rules": rules } })
        }
        Family::Light => {
            let brighter = rng.sign() > 0.0;
            let scale = if brighter { 1.0 + 0.2 * s } else { 1.0 / (1.0 + 0.3 * s) };
            let color: Vec<f64> = (0..3).map(|_| round(1.0 + 0.06 * s * rng.range(-1.0, 1.0), 4)).collect();
            json!({ "light": {
                "diffuse_scale": round(scale, 4),
                "color": color,
                "direction_deg": round(rng.sign() * 6.0 * s * rng.range(0.5, 1.0), 3),
                "ambient_delta": round(rng.sign() * 0.03 * s, 4),
                "shadows": severity >= 3,
            }})
        }
        Family::Background => {
            let mut tint = || {
                let target: Vec<f64> = (0..3).map(|_| rng.next_f64()).collect();
                let mix = 0.15 * s;
                let mut rgba: Vec<f64> = target.iter().map(|t| round(1.0 - mix + mix * t, 4)).collect();
                rgba.push(1.0);
                rgba
            };
            let (floor, wall, table) = (tint(), tint(), tint());
            let texture = (severity >= 3).then(|| *rng.pick(&["checker", "stripes", "noise"]));
            json!({ "background": {
                "floor_rgba": floor, "wall_rgba": wall, "table_rgba": table,
                "texture": texture, "texture_mix": round(0.15 * (s - 2.0).max(0.0), 3), "texture_seed": rng.next_u64() % (1 << 31),
            }})
        }
        Family::Noise => {
            let kind = *rng.pick(&NoiseKind::ALL);
            json!({ "noise": { "kind": kind, "severity": severity, "seed": rng.next_u64() % (1 << 53) } })
        }
        Family::Layout => {
            let mut categories = DISTRACTORS.to_vec();
            rng.shuffle(&mut categories);
            let points: Vec<[f64; 2]> = (0..24).map(|_| [round(rng.next_f64(), 4), round(rng.next_f64(), 4)]).collect();
            let distractors = [0, 0, 1, 1, 2][severity.clamp(1, 5) as usize - 1];
            json!({ "layout": {
                "displacement_m": round(0.015 * s, 4),
                "direction_deg": round(rng.range(0.0, 360.0), 3),
                "fallback_index": rng.next_u64() % 64,
                // Distractors from LIBERO's own object set: none at s1-2, one at s3-4, two at s5.
                "distractors": distractors,
                "distractor_categories": categories,
                "distractor_points": points,
            }})
        }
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
                let mut params = draw(family, severity, spec, &t.instruction, &mut rng);
                params["source"] = json!("fomo-plus");
                params["family"] = json!(family.key());
                params["severity"] = json!(severity);
                let mut e = t.clone();
                e.index = (t.index * nf + fi) * ns + si;
                e.name = format!("{}__{}_s{severity}", t.name, family.key());
                e.family = Some(family);
                e.difficulty = Some(severity);
                e.prompt = params["language"]["instruction"].as_str().map(str::to_string);
                e.base = Some(crate::catalog::BaseTask { index: t.index, name: t.name.clone() });
                e.perturbation = Some(params);
                out.push(e);
            }
        }
    }
    out
}

/// The sensor-noise settings of an instance, if it has any.
pub fn noise_of(perturbation: Option<&Value>) -> Option<(NoiseKind, u8, u64)> {
    let n = perturbation?.get("noise")?;
    let kind: NoiseKind = serde_json::from_value(n.get("kind")?.clone()).ok()?;
    Some((kind, n.get("severity")?.as_u64()? as u8, n.get("seed")?.as_u64()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> PerturbationSpec {
        PerturbationSpec { families: Family::ALL.to_vec(), severities: vec![1, 2, 3, 4, 5], camera: agentview() }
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
        let at = |f: Family, s: u8| draw(f, s, &spec(), &t.instruction, &mut Rng::for_stream(1, "x"));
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
        assert!(noise_of(Some(&at(Family::Noise, 2))).is_some());
    }
}
