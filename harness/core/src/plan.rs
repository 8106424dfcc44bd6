//! The run planner: a resolved, serializable run configuration and the episode list it implies.

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::catalog::TaskEntry;
use crate::image::ResizeMethod;
use crate::journal::{episode_id, EpisodeRecord, Outcome};
use crate::perturb::sample::{self, Stratum};
use crate::perturb::Family;
use crate::suite::{Member, SuiteDef};

/// Identifies an episode independently of which worker runs it.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct EpisodeKey {
    pub suite: String,
    pub task_index: usize,
    pub trial: u32,
    pub init_state_index: usize,
    pub seed: u64,
}

/// Everything that determines a run's episodes and their outcomes; stored in run.json and reused
/// verbatim by `--resume`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunConfig {
    pub suite: SuiteDef,
    /// Task indices to run; None = all tasks of every member suite.
    pub tasks: Option<Vec<usize>>,
    /// `--members`: the member suites kept (`suite` holds only those); None = all of them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub members: Option<Vec<String>>,
    pub trials: u32,
    /// Overrides every member's step budget (a deviation from the protocol).
    pub max_steps: Option<u32>,
    pub seed: u64,
    pub policy: String,
    pub replan_every: Option<usize>,
    /// `--resize`; None = the policy's own convention, else the suite's default.
    pub resize: Option<ResizeMethod>,
    /// `--policy-config`: overrides of a policy-server client's preset.
    #[serde(default)]
    pub policy_config: Option<PathBuf>,
    /// Replaces the official init states by the rows of this JSON file (an array of flattened MuJoCo
    /// states; trial k uses row k mod rows): a deviation, used to construct known outcomes.
    pub init_states_file: Option<PathBuf>,
    /// Permutes the episode schedule with this seed; outcomes must not depend on it.
    pub shuffle: Option<u64>,
    /// `--dtype` for in-process models (f32, bf16, f16); None = f32.
    #[serde(default)]
    pub policy_dtype: Option<String>,
    /// `--record` / `--record-episodes`; None = no recording.
    #[serde(default)]
    pub record: Option<crate::outputs::RecordConfig>,
    /// `--families`: only instances of these perturbation families (LIBERO-Plus).
    #[serde(default)]
    pub families: Option<Vec<Family>>,
    /// `--sample N`: a stratified subset of N instances (suite x family x difficulty), drawn with `seed`.
    #[serde(default)]
    pub sample: Option<usize>,
    /// `--zero-shot`: the policy is evaluated without adaptation on perturbed data.
    #[serde(default)]
    pub zero_shot: bool,
    /// `--upstream-prompts`: send LIBERO-Plus' file-name instructions (suffix included), as the
    /// leaderboard scripts do, instead of the clean instruction.
    #[serde(default)]
    pub upstream_prompts: bool,
    /// `--classification`: the upstream instance -> category + difficulty file.
    #[serde(default)]
    pub classification: Option<PathBuf>,
    /// `fomo-eval demos`: successful expert episodes become LIBERO-layout demonstrations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demos: Option<crate::outputs::DemosConfig>,
    /// `--reset-schedule`: which scene each trial of a task starts in. A run.json written before
    /// the option existed holds none: those runs were made with `rebuild` and resume with it.
    #[serde(default = "ResetSchedule::before_it_was_recorded")]
    pub reset_schedule: ResetSchedule,
    /// How sensor noise is seeded (crate::perturb::sensor). A run.json written before it was
    /// recorded holds none: those runs used the earlier seeding, which is no longer computed.
    #[serde(default = "crate::perturb::sensor::Seeding::before_it_was_recorded")]
    pub sensor_noise: crate::perturb::sensor::Seeding,
    /// How LIBERO-Plus Robot instances start (crate::perturb::liberoplus::RobotStart). A run.json
    /// written before it was recorded holds none: those runs set the variant's joints again.
    #[serde(default = "crate::perturb::liberoplus::RobotStart::before_it_was_recorded")]
    pub robot_start: crate::perturb::liberoplus::RobotStart,
    /// `--shard I/N`: this run holds shard I of the plan's N (crate::shard); None = the whole plan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<crate::shard::Shard>,
}

/// Which scene trial k of a task starts in (docs/evaluation.md, "Reset schedule").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum ResetSchedule {
    /// The reference loop's: the scene of the (k+1)-th reset after seeding the task's env (LIBERO
    /// re-places its fixtures on every reset); reached the same way whichever worker runs trial k.
    Reference,
    /// A freshly built and seeded env for every episode: every trial in trial 0's scene.
    Rebuild,
}

impl ResetSchedule {
    fn before_it_was_recorded() -> Self {
        ResetSchedule::Rebuild
    }

    pub fn as_str(self) -> &'static str {
        match self {
            ResetSchedule::Reference => "reference",
            ResetSchedule::Rebuild => "rebuild",
        }
    }
}

/// A selected instance that cannot run here because assets are missing: reported, never run,
/// never counted as a failure.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Unavailable {
    pub suite: String,
    pub task_index: usize,
    pub task_name: String,
    pub family: Option<Family>,
    pub difficulty: Option<u8>,
    pub missing_assets: Vec<String>,
}

#[derive(Debug, Clone)]
pub struct EpisodePlan {
    pub key: EpisodeKey,
    pub member: Member,
    pub task: TaskEntry,
    pub max_steps: u32,
    /// The instruction the policy receives.
    pub prompt: String,
}

impl EpisodePlan {
    pub fn id(&self) -> String {
        episode_id(&self.key.suite, self.key.task_index, self.key.trial)
    }

    /// The journal record of this episode with its identity filled in and no measurements yet.
    pub fn record(&self, outcome: Outcome, attempts: u32, worker: String) -> EpisodeRecord {
        EpisodeRecord {
            suite: self.key.suite.clone(),
            task_index: self.key.task_index,
            task_name: self.task.name.clone(),
            instruction: self.prompt.clone(),
            family: self.task.family,
            difficulty: self.task.difficulty,
            perturbation: self.task.perturbation.clone(),
            expert_phase: None,
            env_built: None,
            drawn_scene: None,
            start_state_sha256: None,
            worker_cpu_s: None,
            policy_s: None,
            goal: None,
            failure: None,
            trial: self.key.trial,
            init_state_index: self.key.init_state_index,
            seed: self.key.seed,
            outcome,
            success: outcome == Outcome::Success,
            steps: 0,
            max_steps: self.max_steps,
            wall_s: 0.0,
            error: None,
            frames_sha256: String::new(),
            final_state_sha256: String::new(),
            attempts,
            worker,
        }
    }
}

impl RunConfig {
    /// The resize filter episodes use: the user's, else the policy's convention, else the suite's.
    pub fn effective_resize(&self, policy: Option<ResizeMethod>) -> ResizeMethod {
        self.resize.or(policy).unwrap_or(self.suite.defaults.resize)
    }

    /// The keys whose values differ from `other`'s, with both values as JSON (the suite is compared
    /// by name: its definition is stored with the run and wins on resume).
    pub fn differences(&self, other: &RunConfig) -> Vec<(String, String, String)> {
        let (a, b) = (serde_json::to_value(self).unwrap_or_default(), serde_json::to_value(other).unwrap_or_default());
        let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else { return Vec::new() };
        let null = serde_json::Value::Null;
        let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
        keys.sort();
        keys.dedup();
        keys.into_iter()
            .filter_map(|k| {
                let (x, y) =
                    if k == "suite" { (&a[k]["name"], &b[k]["name"]) } else { (a.get(k).unwrap_or(&null), b.get(k).unwrap_or(&null)) };
                (x != y).then(|| (k.clone(), x.to_string(), y.to_string()))
            })
            .collect()
    }

    pub fn deviations(&self, policy_chunk: usize) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(m) = self.max_steps {
            let official: Vec<String> = self.suite.members.iter().map(|x| format!("{} {}", x.suite, x.max_steps)).collect();
            out.push(format!("max_steps overridden to {m} (official: {})", official.join(", ")));
        }
        if self.trials != self.suite.defaults.trials {
            out.push(format!("{} trials per task (official: {})", self.trials, self.suite.defaults.trials));
        }
        if let Some(m) = &self.members {
            out.push(format!("member subset {}", m.join(",")));
        }
        if let Some(t) = &self.tasks {
            out.push(format!("task subset {t:?}"));
        }
        if let Some(n) = self.sample {
            out.push(format!("stratified sample of {n} instances (seed {})", self.seed));
        }
        if let Some(f) = &self.families {
            out.push(format!("families {}", f.iter().map(|f| f.key()).collect::<Vec<_>>().join(",")));
        }
        if self.upstream_prompts {
            out.push("upstream prompts: the policy gets LIBERO-Plus' file-name instructions (suffixes included)".into());
        }
        if let Some(f) = &self.init_states_file {
            out.push(format!("init states replaced from {}", f.display()));
        }
        if let Some(k) = self.replan_every {
            if k != policy_chunk {
                out.push(format!("replan every {k} steps (policy chunk length {policy_chunk})"));
            }
        }
        if self.reset_schedule == ResetSchedule::Rebuild && self.trials > 1 {
            out.push("reset schedule `rebuild`: every trial of a task starts in trial 0's scene (the reference loop re-places fixtures per trial)".into());
        }
        out
    }

    /// The tasks this run selects, in canonical order (member, task): `--tasks`, then `--families`,
    /// then `--sample`. Unavailable tasks are still in it (the sample must not depend on which
    /// assets a machine has installed).
    fn select<'a>(&self, catalogs: &'a [(Member, Vec<TaskEntry>)]) -> Result<Vec<(&'a Member, &'a TaskEntry)>> {
        let mut out = Vec::new();
        for (member, tasks) in catalogs {
            let chosen: Vec<&TaskEntry> = match &self.tasks {
                None => tasks.iter().collect(),
                Some(ids) => {
                    let mut v = Vec::new();
                    for &i in ids {
                        match tasks.get(i) {
                            Some(t) => v.push(t),
                            None => bail!("task {i} does not exist in {}: it has tasks 0..{}", member.suite, tasks.len() - 1),
                        }
                    }
                    v
                }
            };
            for task in chosen {
                if let Some(families) = &self.families {
                    if !task.family.is_some_and(|f| families.contains(&f)) {
                        continue;
                    }
                }
                out.push((member, task));
            }
        }
        if let Some(families) = &self.families {
            if out.is_empty() {
                let names: Vec<&str> = families.iter().map(|f| f.key()).collect();
                bail!("no task of suite {} belongs to the families {}", self.suite.name, names.join(","));
            }
        }
        if let Some(n) = self.sample {
            let strata: Vec<Stratum> =
                out.iter().map(|(m, t)| Stratum { family: t.family, suite: m.suite.clone(), difficulty: t.difficulty }).collect();
            let keep = sample::stratified(&strata, n, self.seed);
            out = keep.into_iter().map(|i| out[i]).collect();
        }
        Ok(out)
    }

    /// Selected tasks whose assets are missing.
    pub fn unavailable(&self, catalogs: &[(Member, Vec<TaskEntry>)]) -> Result<Vec<Unavailable>> {
        Ok(self
            .select(catalogs)?
            .into_iter()
            .filter(|(_, t)| !t.missing_assets.is_empty())
            .map(|(m, t)| Unavailable {
                suite: m.suite.clone(),
                task_index: t.index,
                task_name: t.name.clone(),
                family: t.family,
                difficulty: t.difficulty,
                missing_assets: t.missing_assets.clone(),
            })
            .collect())
    }

    /// This run's episodes: the full plan, cut to `shard`, then permuted by `shuffle`.
    pub fn plan(&self, catalogs: &[(Member, Vec<TaskEntry>)]) -> Result<Vec<EpisodePlan>> {
        let full = self.full_plan(catalogs)?;
        // The shard's episodes are chosen on the canonical order and kept in the full plan's
        // (shuffled) order, so a shard runs them as the unsharded run would.
        let owners: Vec<usize> = match self.shard {
            Some(shard) => crate::shard::assign(&full, shard.count),
            None => vec![0; full.len()],
        };
        let mut out: Vec<(EpisodePlan, usize)> = full.into_iter().zip(owners).collect();
        if let Some(seed) = self.shuffle {
            shuffle(&mut out, seed);
        }
        let mine = self.shard.map_or(0, |s| s.index);
        Ok(out.into_iter().filter(|(_, owner)| *owner == mine).map(|(p, _)| p).collect())
    }

    /// Every episode of the protocol in canonical order (member, task, trial), whatever the shard
    /// and the shuffle.
    pub fn full_plan(&self, catalogs: &[(Member, Vec<TaskEntry>)]) -> Result<Vec<EpisodePlan>> {
        let mut out = Vec::new();
        for (member, task) in self.select(catalogs)? {
            if !task.missing_assets.is_empty() {
                continue;
            }
            if task.n_init_states == 0 {
                bail!("task {} of {} has no init states", task.index, member.suite);
            }
            let prompt = match (&task.prompt, &task.upstream_instruction, self.upstream_prompts) {
                (Some(rewritten), _, _) => rewritten.clone(),
                (None, Some(leaky), true) => leaky.clone(),
                _ => task.instruction.clone(),
            };
            for trial in 0..self.trials {
                out.push(EpisodePlan {
                    key: EpisodeKey {
                        suite: member.suite.clone(),
                        task_index: task.index,
                        trial,
                        // LIBERO's convention: trial k uses the k-th fixed init state.
                        init_state_index: trial as usize % task.n_init_states,
                        seed: self.seed,
                    },
                    member: member.clone(),
                    task: task.clone(),
                    max_steps: self.max_steps.unwrap_or(member.max_steps),
                    prompt: prompt.clone(),
                });
            }
        }
        Ok(out)
    }
}

/// `--shuffle SEED`: the schedule's permutation, from the one generator (its own stream).
fn shuffle<T>(items: &mut [T], seed: u64) {
    crate::rng::SplitMix64::for_stream(seed, "schedule").shuffle(items);
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::suite::SuiteDefaults;

    /// A plan of `trials` trials for each of `tasks` (libero_goal), in plan order.
    pub(crate) fn plan_of(tasks: &[usize], trials: u32) -> Vec<EpisodePlan> {
        config(Some(tasks.to_vec()), trials, None).plan(&catalog()).unwrap()
    }

    fn config(tasks: Option<Vec<usize>>, trials: u32, shuffle: Option<u64>) -> RunConfig {
        RunConfig {
            suite: SuiteDef {
                name: "t".into(),
                description: String::new(),
                defaults: SuiteDefaults {
                    trials: 50,
                    seed: 7,
                    warmup_steps: 10,
                    warmup_action: vec![0.0; 7],
                    render_size: [256, 256],
                    rotate_180: true,
                    resize: ResizeMethod::Bilinear,
                },
                members: vec![],
                perturbations: None,
            },
            tasks,
            members: None,
            trials,
            max_steps: None,
            seed: 7,
            policy: "zero".into(),
            replan_every: None,
            reset_schedule: ResetSchedule::Reference,
            sensor_noise: crate::perturb::sensor::Seeding::FrameStream,
            robot_start: crate::perturb::liberoplus::RobotStart::PublishedLoop,
            shard: None,
            resize: None,
            policy_config: None,
            policy_dtype: None,
            record: None,
            init_states_file: None,
            shuffle,
            families: None,
            sample: None,
            zero_shot: false,
            upstream_prompts: false,
            classification: None,
            demos: None,
        }
    }

    fn catalog() -> Vec<(Member, Vec<TaskEntry>)> {
        let member = Member { benchmark: crate::suite::Benchmark::Libero, suite: "libero_goal".into(), max_steps: 300 };
        let tasks = (0..3).map(|i| TaskEntry::new(i, &format!("t{i}"), "", 50)).collect();
        vec![(member, tasks)]
    }

    #[test]
    fn differences_name_each_key_with_both_values_and_compare_the_suite_by_name() {
        let a = config(Some(vec![0, 3]), 2, None);
        assert!(a.differences(&a.clone()).is_empty());
        let mut b = a.clone();
        b.trials = 5;
        b.shuffle = Some(9);
        b.suite.description = "edited since".into();
        assert_eq!(a.differences(&b), vec![("shuffle".into(), "null".into(), "9".into()), ("trials".into(), "2".into(), "5".into())]);
        b.suite.name = "other".into();
        assert_eq!(a.differences(&b)[0], ("shuffle".into(), "null".into(), "9".into()));
        assert!(a.differences(&b).contains(&("suite".into(), "\"t\"".into(), "\"other\"".into())));
    }

    #[test]
    fn trials_map_to_init_states_in_order() {
        let plan = config(Some(vec![2]), 52, None).plan(&catalog()).unwrap();
        assert_eq!(plan.len(), 52);
        assert_eq!(plan[0].key.init_state_index, 0);
        assert_eq!(plan[49].key.init_state_index, 49);
        assert_eq!(plan[50].key.init_state_index, 0);
        assert!(plan.iter().all(|p| p.key.task_index == 2 && p.max_steps == 300));
    }

    #[test]
    fn shuffle_permutes_but_keeps_the_set() {
        let a = config(None, 4, None).plan(&catalog()).unwrap();
        let b = config(None, 4, Some(1)).plan(&catalog()).unwrap();
        let ids = |p: &[EpisodePlan]| p.iter().map(EpisodePlan::id).collect::<Vec<_>>();
        assert_ne!(ids(&a), ids(&b));
        let (mut x, mut y) = (ids(&a), ids(&b));
        x.sort();
        y.sort();
        assert_eq!(x, y);
    }

    #[test]
    fn shards_hold_the_plan_between_them_in_its_shuffled_order() {
        let full = config(None, 4, Some(3)).plan(&catalog()).unwrap();
        let mut seen = Vec::new();
        for index in 0..5 {
            let mut c = config(None, 4, Some(3));
            c.shard = Some(crate::shard::Shard { index, count: 5 });
            let part: Vec<String> = c.plan(&catalog()).unwrap().iter().map(EpisodePlan::id).collect();
            // A shard keeps the full plan's (shuffled) order.
            let order: Vec<String> = full.iter().map(EpisodePlan::id).filter(|id| part.contains(id)).collect();
            assert_eq!(part, order);
            seen.extend(part);
        }
        seen.sort();
        let mut all: Vec<String> = full.iter().map(EpisodePlan::id).collect();
        all.sort();
        assert_eq!(seen, all);
    }

    #[test]
    fn unknown_task_is_a_clear_error() {
        let err = config(Some(vec![7]), 1, None).plan(&catalog()).unwrap_err().to_string();
        assert!(err.contains("task 7 does not exist in libero_goal"), "{err}");
    }
}
