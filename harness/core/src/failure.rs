//! Why an episode failed, from the simulator's truth. The worker observes, after every env step,
//! which of the task's BDDL goal predicates hold and what the gripper touched, grasped and lifted
//! (`bridge_py/fomo_bridge/goal_facts.py`, privileged state the policy never sees); the classes
//! that follow from those facts are defined here, once (docs/reports.md, "Why episodes failed").

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::journal::Outcome;

/// One goal predicate of the task's BDDL, e.g. `(on akita_black_bowl_1 plate_1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PredicateFacts {
    pub predicate: String,
    /// In the scene the reset left (before any action).
    pub held_at_start: bool,
    /// After any step of the episode.
    pub held_ever: bool,
    pub held_at_end: bool,
}

/// What an episode did towards its goal, from its reset to its last step (warm-up included: its
/// no-ops move nothing but the settling scene).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GoalFacts {
    pub predicates: Vec<PredicateFacts>,
    /// What the goal moves (on / in) or operates (the fixture of open, close, turnon, turnoff).
    pub goal_objects: Vec<String>,
    pub touched_goal_object: bool,
    /// An object that is neither a goal object nor where one goes.
    pub touched_other_object: bool,
    pub grasped_goal_object: bool,
    /// Grasped and raised above its starting height by 3 cm.
    pub lifted_goal_object: bool,
    /// Lifted, then no longer grasped.
    pub dropped_after_lift: bool,
    /// Pick-and-place goals: the nearest the moved object came to its target (m, body to body or
    /// region centre; the largest over the goal's moved objects). None when the goal moves nothing.
    pub closest_distance_m: Option<f64>,
    pub distance_at_end_m: Option<f64>,
    /// Env steps observed.
    pub steps: u64,
    /// The last step of progress: the goal object first touched, grasped or lifted, the moved
    /// object 1 cm nearer its target than ever, or a goal predicate newly held.
    pub last_progress_step: u64,
}

/// An episode progressing within this many final steps (or its last tenth, if longer) was still progressing.
pub const PROGRESS_WINDOW_STEPS: u64 = 20;

/// A moved object released this near its target (m) was placed short, not dropped on the way.
pub const NEAR_TARGET_M: f64 = 0.10;

/// Why an episode is not a success. The first class whose condition holds, in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FailureClass {
    /// Not evaluated (worker crash after retries, simulator exception, policy error): the
    /// harness's or the server's failure, never the policy's.
    HarnessError,
    /// A goal predicate that did not hold at the start held during the episode but not at its end.
    GoalUndone,
    /// The gripper touched nothing: no goal object, no other object.
    NeverReached,
    /// The gripper touched other objects, never a goal object.
    WrongObject,
    /// A pick-and-place goal: it touched the object but never grasped it.
    NeverGrasped,
    /// Grasped the object but never lifted it.
    NotLifted,
    /// Lifted the object and let go of it farther than `NEAR_TARGET_M` from its target.
    GraspLost,
    /// Lifted the object and released it within `NEAR_TARGET_M` of its target, the goal not holding.
    PlacedShort,
    /// Still making progress near the end (within its last tenth, at least its last
    /// `PROGRESS_WINDOW_STEPS` steps): the step budget ran out first.
    TimedOutWhileProgressing,
    /// Anything else: it reached the goal object (or the fixture) and stopped making progress.
    Stalled,
}

impl FailureClass {
    pub const ALL: [FailureClass; 10] = [
        FailureClass::HarnessError,
        FailureClass::GoalUndone,
        FailureClass::NeverReached,
        FailureClass::WrongObject,
        FailureClass::NeverGrasped,
        FailureClass::NotLifted,
        FailureClass::GraspLost,
        FailureClass::PlacedShort,
        FailureClass::TimedOutWhileProgressing,
        FailureClass::Stalled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            FailureClass::HarnessError => "harness_error",
            FailureClass::GoalUndone => "goal_undone",
            FailureClass::NeverReached => "never_reached",
            FailureClass::WrongObject => "wrong_object",
            FailureClass::NeverGrasped => "never_grasped",
            FailureClass::NotLifted => "not_lifted",
            FailureClass::GraspLost => "grasp_lost",
            FailureClass::PlacedShort => "placed_short",
            FailureClass::TimedOutWhileProgressing => "timed_out_while_progressing",
            FailureClass::Stalled => "stalled",
        }
    }
}

/// "12 never_reached, 3 grasp_lost": counts of failure classes, the most frequent first (ties
/// in the classes' order); empty when nothing was classified.
pub fn summary(counts: &std::collections::BTreeMap<FailureClass, u64>) -> String {
    let mut v: Vec<(&FailureClass, &u64)> = counts.iter().collect();
    v.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
    v.iter().map(|(c, n)| format!("{n} {}", c.as_str())).collect::<Vec<_>>().join(", ")
}

/// The failure class of an episode; None for a success, and for a failure without facts (a
/// journal written before they were recorded).
pub fn classify(outcome: Outcome, facts: Option<&GoalFacts>) -> Option<FailureClass> {
    use FailureClass::*;
    match outcome {
        Outcome::Success => return None,
        Outcome::Error => return Some(HarnessError),
        Outcome::Failure => {}
    }
    let f = facts?;
    let class = if f.predicates.iter().any(|p| p.held_ever && !p.held_at_start && !p.held_at_end) {
        GoalUndone
    } else if !f.touched_goal_object {
        if f.touched_other_object {
            WrongObject
        } else {
            NeverReached
        }
    } else if f.closest_distance_m.is_some() && !f.grasped_goal_object {
        NeverGrasped
    } else if f.closest_distance_m.is_some() && !f.lifted_goal_object {
        NotLifted
    } else if f.dropped_after_lift && f.distance_at_end_m.is_some_and(|d| d > NEAR_TARGET_M) {
        GraspLost
    } else if f.dropped_after_lift {
        PlacedShort
    } else if f.last_progress_step > 0 && f.last_progress_step + (f.steps / 10).max(PROGRESS_WINDOW_STEPS) > f.steps {
        TimedOutWhileProgressing
    } else {
        Stalled
    };
    Some(class)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pick-and-place episode that did nothing: the zero policy's facts.
    fn idle() -> GoalFacts {
        GoalFacts {
            predicates: vec![PredicateFacts {
                predicate: "(on bowl_1 plate_1)".into(),
                held_at_start: false,
                held_ever: false,
                held_at_end: false,
            }],
            goal_objects: vec!["bowl_1".into()],
            touched_goal_object: false,
            touched_other_object: false,
            grasped_goal_object: false,
            lifted_goal_object: false,
            dropped_after_lift: false,
            closest_distance_m: Some(0.3),
            distance_at_end_m: Some(0.3),
            steps: 100,
            last_progress_step: 2,
        }
    }

    #[test]
    fn each_class_follows_from_its_facts() {
        let class = |f: &GoalFacts| classify(Outcome::Failure, Some(f)).unwrap();
        let mut f = idle();
        assert_eq!(class(&f), FailureClass::NeverReached);
        f.touched_other_object = true;
        assert_eq!(class(&f), FailureClass::WrongObject);
        f.touched_goal_object = true;
        assert_eq!(class(&f), FailureClass::NeverGrasped);
        f.grasped_goal_object = true;
        assert_eq!(class(&f), FailureClass::NotLifted);
        f.lifted_goal_object = true;
        assert_eq!(class(&f), FailureClass::Stalled, "lifted, still holding, no progress at the end");
        f.last_progress_step = 80;
        assert_eq!(class(&f), FailureClass::Stalled, "20 steps without progress at the end of 100");
        f.last_progress_step = 81;
        assert_eq!(class(&f), FailureClass::TimedOutWhileProgressing);
        f.dropped_after_lift = true;
        assert_eq!(class(&f), FailureClass::GraspLost, "released 30 cm away");
        f.distance_at_end_m = Some(0.05);
        assert_eq!(class(&f), FailureClass::PlacedShort);
        f.predicates[0].held_ever = true;
        assert_eq!(class(&f), FailureClass::GoalUndone);
        f.predicates[0].held_at_start = true;
        assert_eq!(class(&f), FailureClass::PlacedShort, "held from the start: nothing was undone");
        // An articulated goal moves nothing: touching the fixture and stopping is stalling.
        let mut open = idle();
        (open.closest_distance_m, open.distance_at_end_m, open.touched_goal_object) = (None, None, true);
        assert_eq!(class(&open), FailureClass::Stalled);
    }

    #[test]
    fn successes_errors_and_episodes_without_facts() {
        assert_eq!(classify(Outcome::Success, Some(&idle())), None);
        assert_eq!(classify(Outcome::Error, None), Some(FailureClass::HarnessError));
        assert_eq!(classify(Outcome::Failure, None), None, "a journal from before the facts");
        for c in FailureClass::ALL {
            assert_eq!(serde_json::to_value(c).unwrap(), c.as_str(), "one name per class");
        }
    }
}
