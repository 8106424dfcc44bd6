//! Built-in policies that need no model: a no-op baseline, a seeded random policy and the
//! privileged expert (which acts from inside the worker).

use anyhow::Result;

pub use crate::rng::{fnv1a, SplitMix64};

use super::{ActionChunk, EpisodeKey, Observation, Policy, PolicySpec};

/// The two LIBERO cameras every published LIBERO VLA reads.
fn libero_cameras() -> Vec<String> {
    vec!["agentview".into(), "robot0_eye_in_hand".into()]
}

const CHUNK: usize = 8;
const ACTION_DIM: usize = 7;

/// Holds still with the gripper open: the floor any real policy must beat.
pub struct ZeroPolicy {
    spec: PolicySpec,
}

impl Default for ZeroPolicy {
    fn default() -> Self {
        Self::new()
    }
}

impl ZeroPolicy {
    pub fn new() -> Self {
        Self {
            spec: PolicySpec {
                name: "zero".into(),
                cameras: libero_cameras(),
                image_size: [224, 224],
                chunk_len: CHUNK,
                action_dim: ACTION_DIM,
                max_batch: 64,
                resize: None,
                training_data: Vec::new(),
                training_scenes: Vec::new(),
                runs_in_worker: false,
            },
        }
    }
}

impl Policy for ZeroPolicy {
    fn spec(&self) -> &PolicySpec {
        &self.spec
    }
    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        let noop = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
        batch.iter().map(|_| Ok(vec![noop.clone(); CHUNK])).collect()
    }
}

/// The privileged scripted expert (docs/expert.md). Its actions are chosen in the worker, which
/// sees the simulator's state; `act` is never called for it and says so if it is.
pub struct ExpertPolicy {
    spec: PolicySpec,
}

impl Default for ExpertPolicy {
    fn default() -> Self {
        Self::new()
    }
}

impl ExpertPolicy {
    pub fn new() -> Self {
        let mut spec = ZeroPolicy::new().spec;
        spec.name = "expert".into();
        // Renders (only made when recording) at LIBERO's dataset resolution.
        spec.image_size = [256, 256];
        spec.runs_in_worker = true;
        Self { spec }
    }
}

impl Policy for ExpertPolicy {
    fn spec(&self) -> &PolicySpec {
        &self.spec
    }
    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        batch.iter().map(|_| Err(anyhow::anyhow!("the expert runs in the simulator worker, not in the policy runtime"))).collect()
    }
}

/// Uniform random arm deltas in [-1, 1] and a random gripper sign. The stream depends only on
/// (seed, episode, step), never on batching or scheduling, so runs stay comparable.
pub struct RandomPolicy {
    seed: u64,
    spec: PolicySpec,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        let mut spec = ZeroPolicy::new().spec;
        spec.name = format!("random:{seed}");
        Self { seed, spec }
    }

    fn chunk(&self, episode: &EpisodeKey, step: usize) -> ActionChunk {
        let mut rng = observation_rng(self.seed, episode, step);
        (0..CHUNK)
            .map(|_| {
                let mut a: Vec<f64> = (0..ACTION_DIM - 1).map(|_| rng.next_f64() * 2.0 - 1.0).collect();
                a.push(if rng.next_f64() < 0.5 { -1.0 } else { 1.0 });
                a
            })
            .collect()
    }
}

impl Policy for RandomPolicy {
    fn spec(&self) -> &PolicySpec {
        &self.spec
    }
    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        batch.iter().map(|o| Ok(self.chunk(&o.episode, o.step))).collect()
    }
}

/// A random stream for one policy call that depends only on (seed, episode, step), never on
/// batching or scheduling: the random policy's actions and FoMoVLA's flow-matching noise use it.
pub fn observation_rng(seed: u64, episode: &EpisodeKey, step: usize) -> SplitMix64 {
    SplitMix64::new(mix(&[
        seed,
        fnv1a(episode.suite.as_bytes()),
        episode.task_index as u64,
        episode.trial as u64,
        episode.seed,
        step as u64,
    ]))
}

fn mix(parts: &[u64]) -> u64 {
    parts.iter().fold(0u64, |h, &p| SplitMix64::new(h ^ p).next_u64())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn obs(task: usize, step: usize) -> Observation {
        Observation {
            episode: EpisodeKey { suite: "libero_goal".into(), task_index: task, trial: 0, init_state_index: 0, seed: 7 },
            step,
            instruction: String::new(),
            images: BTreeMap::new(),
            proprio: BTreeMap::new(),
        }
    }

    #[test]
    fn random_is_independent_of_batching() {
        let p = RandomPolicy::new(3);
        let batched: Vec<ActionChunk> = p.act(&[obs(0, 0), obs(1, 8)]).into_iter().map(Result::unwrap).collect();
        assert_eq!(batched[0], p.act(&[obs(0, 0)]).remove(0).unwrap());
        assert_eq!(batched[1], p.act(&[obs(1, 8)]).remove(0).unwrap());
        assert_ne!(batched[0], batched[1]);
        assert_ne!(RandomPolicy::new(4).act(&[obs(0, 0)]).remove(0).unwrap(), batched[0]);
    }

    #[test]
    fn random_actions_are_in_range() {
        for chunk in RandomPolicy::new(1).act(&[obs(2, 16)]).into_iter().map(Result::unwrap) {
            for a in chunk {
                assert_eq!(a.len(), 7);
                assert!(a[..6].iter().all(|v| (-1.0..=1.0).contains(v)));
                assert!(a[6] == -1.0 || a[6] == 1.0);
            }
        }
    }
}
