//! What a policy needs from the harness (cameras, image size, chunk, batch), as run.json stores it,
//! and what crosses the policy boundary (an observation in, an action chunk and what the model can
//! show about it out). The policies themselves are `fomo_policy`; these live here because the
//! plan and the manifest are built from the spec, and the recorders read the rest.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::image::{Image, ResizeMethod};
use crate::plan::EpisodeKey;

/// One observation as the policy sees it: images already rotated and resized.
/// (The built-in policies ignore the content; model policies read all of it.)
#[derive(Debug, Clone)]
#[allow(dead_code)]
pub struct Observation {
    pub episode: EpisodeKey,
    /// Policy steps executed so far in this episode (warm-up excluded).
    pub step: usize,
    pub instruction: String,
    pub images: BTreeMap<String, Image>,
    pub proprio: BTreeMap<String, Vec<f64>>,
}

/// T × D actions in the environment's convention (LIBERO: OSC_POSE deltas, gripper -1 open / +1 closed).
pub type ActionChunk = Vec<Vec<f64>>;

/// A chunk and what the model can show about it (`Policy::act_with_visuals`).
pub type ChunkWithVisuals = (ActionChunk, Option<PolicyVisuals>);

/// What a model predicts beside its actions, for recorders to draw (FoMoVLA's optional heads):
/// one entry per camera the model read, in its camera order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PolicyVisuals {
    pub cameras: Vec<CameraVisuals>,
}

/// Per-token predictions on one camera's image. Coordinates are fractions of the width and height
/// of the image the policy saw (x right, y down, origin at its top-left corner), so they scale to
/// any rendering of it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraVisuals {
    pub camera: String,
    /// (rows, cols) of the image-token grid; per-token values are listed row by row.
    pub grid: [usize; 2],
    pub tracks: Option<PointTracks>,
    /// Predicted change per token: the cosine distance (0 = no change, up to 2) between the
    /// token's current features and the foresight decoder's prediction of its future features.
    pub change: Option<Vec<f32>>,
}

/// N point tracks, one from the centre of each image token, over T future frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointTracks {
    pub queries: Vec<[f32; 2]>,
    /// N × T positions.
    pub points: Vec<Vec<[f32; 2]>>,
    /// N × T probabilities that the point is visible, when the model has a visibility head.
    pub visibility: Option<Vec<Vec<f32>>>,
}

/// What the harness must provide to a policy and what it gets back.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PolicySpec {
    /// The `--policy` spec string that built it.
    pub name: String,
    /// Simulator cameras the policy reads; only these are rendered.
    pub cameras: Vec<String>,
    /// Policy input size (height, width); renders are resized to it.
    pub image_size: [u32; 2],
    /// Actions per chunk (T); `--replan-every` defaults to it.
    pub chunk_len: usize,
    /// Action dimension (D) in the environment's convention.
    pub action_dim: usize,
    /// Largest batch the policy accepts in one call.
    pub max_batch: usize,
    /// The resize filter the policy's own client uses, if it has a convention (`--resize` wins).
    #[serde(default)]
    pub resize: Option<ResizeMethod>,
    /// Datasets the policy says it was trained on (checkpoint config / preset `training_data`);
    /// `--zero-shot` refuses a policy trained on LIBERO-Plus.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub training_data: Vec<String>,
    /// The scenes of each task the policy was trained on, where it knows them (a checkpoint of
    /// `policy train` on `fomo-eval demos` data); `run` records a deviation for every episode
    /// that starts from one of them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub training_scenes: Vec<TrainingScenes>,
    /// The privileged expert: it runs inside the worker next to the simulator (it reads state no
    /// observation carries), so episodes ask the worker for its actions instead of calling `act`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub runs_in_worker: bool,
}

/// The scenes of one task a policy was trained on (`demos.json` of its data, copied into the
/// checkpoint by `policy train`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainingScenes {
    /// Member suite and task name, as `fomo-eval list tasks` names them.
    pub suite: String,
    pub task_name: String,
    pub scenes: crate::outputs::Scenes,
    /// The env seed the scenes were reached with (None: not recorded).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Official scenes: the init-state indices; drawn scenes: the trials (the env's resets).
    pub trials: Vec<u32>,
}

impl TrainingScenes {
    /// Whether an episode of `suite`/`task_name` starting from official init state `init_state`
    /// starts from a scene of this training data.
    pub fn holds(&self, suite: &str, task_name: &str, init_state: usize) -> bool {
        self.scenes == crate::outputs::Scenes::Official
            && self.suite == suite
            && self.task_name == task_name
            && self.trials.iter().any(|&k| k as usize == init_state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_official_training_scenes_of_the_same_task_and_state_are_held() {
        let official = TrainingScenes {
            suite: "libero_object".into(),
            task_name: "t".into(),
            scenes: crate::outputs::Scenes::Official,
            seed: Some(7),
            trials: vec![0, 3],
        };
        assert!(official.holds("libero_object", "t", 3));
        assert!(!official.holds("libero_object", "t", 1), "another init state");
        assert!(!official.holds("libero_object", "u", 3) && !official.holds("libero_goal", "t", 3), "another task");
        let drawn = TrainingScenes { scenes: crate::outputs::Scenes::Drawn, ..official };
        assert!(!drawn.holds("libero_object", "t", 3), "drawn scenes are no official init state");
    }
}
