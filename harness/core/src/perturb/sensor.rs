//! Sensor noise, one pipeline for every benchmark that has it (fomo-plus' Noise family and
//! LIBERO-Plus' `_noise_N` instances): which cameras an episode's noise corrupts, where in the image
//! flow it happens and how every corrupted frame is seeded.
//!
//! - **Where**: on a camera's image as rendered, before the 180° rotation and before the policy's
//!   resize: the point at which LIBERO-Plus' own env wrapper corrupts it. The simulator state and
//!   the frames hash (`frames_sha256`, the worker's hash of its renders) never see it.
//! - **Which cameras**: LIBERO-Plus corrupts the agentview image only (as upstream does); fomo-plus
//!   every camera the policy gets.
//! - **Seeding**: an episode's noise seed is `stream(instance seed, "trial/{trial}")`; frame `step`
//!   of `camera` (the policy step the observation is for, 0 right after the warm-up) draws from
//!   `stream(episode seed, "{camera}/{step}")` ([`crate::rng`]). The instance seed is the one drawn
//!   with fomo-plus' other parameters, and `stream(run seed, "liberoplus-noise/{suite}/{name}")` for a
//!   LIBERO-Plus instance. A frame's corruption is therefore a function of (instance, run seed,
//!   trial, camera, step), whichever worker runs it and whatever ran before.
//! - **Who computes it**: the harness's own kinds here ([`super::noise`]); LIBERO-Plus' by upstream's
//!   functions, which exist in Python only, in the worker (`corrupt` request): they draw from numpy's
//!   global RNG, which the worker seeds with [`Corruption::Upstream`]'s `numpy_seed` of the frame.

use super::{Perturbation, Rng};
use crate::catalog::TaskEntry;
use crate::perturb::native::{Drawn, Instance, Params};
use crate::perturb::noise::NoiseKind;

/// How runs seed their sensor noise (run.json `config.sensor_noise`): one seeding is computed; the
/// other value names what runs made before it did, so that they are never resumed or compared as
/// if they had been made with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Seeding {
    /// This module's: per (instance, run seed, trial, camera, step), on the image as rendered.
    FrameStream,
    /// fomo-eval before protocol 8: LIBERO-Plus seeded numpy with (seed, init state, render count),
    /// fomo-plus drew per (instance, camera, step) after the rotation. No longer computed.
    #[serde(rename = "before_protocol_8")]
    BeforeProtocol8,
}

impl Seeding {
    /// A run.json written before the seeding was recorded.
    pub fn before_it_was_recorded() -> Self {
        Seeding::BeforeProtocol8
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Seeding::FrameStream => "frame_stream",
            Seeding::BeforeProtocol8 => "before_protocol_8",
        }
    }
}

/// What corrupts a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Corruption {
    /// fomo-plus: computed by the harness ([`super::noise::apply`]).
    Native { kind: NoiseKind, severity: u8 },
    /// LIBERO-Plus' noise id (1-50): computed by upstream's function in the worker.
    Upstream { id: u32 },
}

/// One episode's sensor noise.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorNoise {
    pub corruption: Corruption,
    episode_seed: u64,
}

impl SensorNoise {
    /// The noise of trial `trial` of `task` (of member suite `suite`) in a run seeded `run_seed`;
    /// None for a task without sensor noise.
    pub fn of(suite: &str, task: &TaskEntry, run_seed: u64, trial: u32) -> Option<Self> {
        let (corruption, instance_seed) = match task.perturbation.as_ref()? {
            Perturbation::Native(Instance { drawn: Drawn { params: Params::Noise(n), .. }, .. }) => {
                (Corruption::Native { kind: n.kind, severity: n.severity }, n.seed)
            }
            Perturbation::Liberoplus(e) => {
                let id = e.noise.as_ref()?.id;
                let seed = Rng::for_stream(run_seed, &format!("liberoplus-noise/{suite}/{}", task.name)).next_u64();
                (Corruption::Upstream { id }, seed)
            }
            _ => return None,
        };
        let episode_seed = Rng::for_stream(instance_seed, &format!("trial/{trial}")).next_u64();
        Some(SensorNoise { corruption, episode_seed })
    }

    /// Whether this noise corrupts `camera`'s images.
    pub fn corrupts(&self, camera: &str) -> bool {
        match self.corruption {
            Corruption::Native { .. } => true,
            Corruption::Upstream { .. } => camera == "agentview",
        }
    }

    /// The generator of `camera`'s frame at policy step `step`.
    pub fn frame_rng(&self, camera: &str, step: usize) -> Rng {
        Rng::for_stream(self.episode_seed, &format!("{camera}/{step}"))
    }

    /// The seed numpy's legacy global RNG gets for upstream's function on that frame (`np.random.seed`
    /// takes 32 bits): the frame generator's first draw, its high half.
    pub fn numpy_seed(&self, camera: &str, step: usize) -> u32 {
        (self.frame_rng(camera, step).next_u64() >> 32) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perturb::liberoplus;

    fn task(name: &str, perturbation: Option<Perturbation>) -> TaskEntry {
        let mut t: TaskEntry =
            serde_json::from_value(serde_json::json!({"index": 0, "name": name, "instruction": "x", "n_init_states": 1})).unwrap();
        t.perturbation = perturbation;
        t
    }

    fn liberoplus_task(name: &str) -> TaskEntry {
        task(name, Some(Perturbation::Liberoplus(liberoplus::perturbation_of(name))))
    }

    #[test]
    fn a_frame_is_seeded_by_instance_run_seed_trial_camera_and_step_only() {
        let t = liberoplus_task("pick_up_the_bowl_view_0_0_100_0_0_initstate_0_noise_37");
        let n = SensorNoise::of("libero_goal", &t, 7, 0).expect("a noise instance");
        assert_eq!(n.corruption, Corruption::Upstream { id: 37 });
        assert_eq!(n, SensorNoise::of("libero_goal", &t, 7, 0).unwrap(), "a pure function");
        let s = |n: &SensorNoise, cam: &str, step: usize| n.numpy_seed(cam, step);
        let others = [
            s(&SensorNoise::of("libero_goal", &t, 8, 0).unwrap(), "agentview", 0),
            s(&SensorNoise::of("libero_goal", &t, 7, 1).unwrap(), "agentview", 0),
            s(&SensorNoise::of("libero_10", &t, 7, 0).unwrap(), "agentview", 0),
            s(&n, "agentview", 8),
            s(&n, "robot0_eye_in_hand", 0),
        ];
        for (i, o) in others.iter().enumerate() {
            assert_ne!(*o, s(&n, "agentview", 0), "case {i} draws its own noise");
        }
        assert!(n.corrupts("agentview") && !n.corrupts("robot0_eye_in_hand"), "upstream corrupts the agentview image only");
        assert_eq!(SensorNoise::of("libero_goal", &liberoplus_task("pick_up_the_bowl_view_0_0_100_0_0_initstate_0"), 7, 0), None);
        assert_eq!(SensorNoise::of("libero_goal", &task("pick_up_the_bowl", None), 7, 0), None);
    }

    #[test]
    fn runs_without_the_field_were_made_with_the_earlier_seeding() {
        #[derive(serde::Deserialize)]
        struct C {
            #[serde(default = "Seeding::before_it_was_recorded")]
            s: Seeding,
        }
        let c: C = serde_json::from_str("{}").unwrap();
        assert_eq!(c.s, Seeding::BeforeProtocol8);
        assert_eq!(serde_json::to_value(Seeding::FrameStream).unwrap(), Seeding::FrameStream.as_str());
        assert_eq!(serde_json::to_value(Seeding::BeforeProtocol8).unwrap(), Seeding::BeforeProtocol8.as_str());
    }
}
