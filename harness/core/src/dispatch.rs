//! Which pending episode a worker runs next. A worker keeps the env of the task it ran last (or of
//! the LIBERO-Plus env group: the instances one env serves, [`TaskKey`]), and
//! under the reference reset schedule its next trial of that task costs one reset, while any other
//! choice costs a rebuild and k+1 resets (docs/evaluation.md, "Reset schedule"). So a worker stays
//! on its task, a free worker takes a task nobody runs, and only when none is left does it join the
//! task with the most pending episodes, in the middle of them (the owner keeps the first half).
//! Outcomes never depend on this choice (tests/e2e.rs runs one plan under two schedules); only
//! the time does.

use std::collections::{BTreeMap, VecDeque};

use crate::plan::EpisodePlan;

/// The unit a worker holds an env for: (suite, task index), or for LIBERO-Plus instances that one
/// env serves (their `env_group`: one scene and view, any robot variant and noise) (suite, group).
/// A worker on a group takes its instances one after another, each at the cost of one reset.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum TaskKey {
    Task(String, usize),
    EnvGroup(String, String),
}

pub fn task_of(plan: &EpisodePlan) -> TaskKey {
    let group = matches!(plan.task.perturbation, Some(crate::perturb::Perturbation::Liberoplus(_)))
        .then(|| crate::perturb::liberoplus::env_group(&plan.task.name))
        .flatten();
    match group {
        Some(g) => TaskKey::EnvGroup(plan.key.suite.clone(), g.to_string()),
        None => TaskKey::Task(plan.key.suite.clone(), plan.key.task_index),
    }
}

/// What a worker holds after an episode: the task's env, reset as far as that trial.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Held {
    pub task: TaskKey,
    pub trial: u32,
}

impl Held {
    pub fn after(plan: &EpisodePlan) -> Self {
        Held { task: task_of(plan), trial: plan.key.trial }
    }
}

pub struct Dispatch {
    /// The episodes workers may take now: all of them, or those of the open round.
    pending: VecDeque<EpisodePlan>,
    /// Later rounds' episodes, by round, held back until a check has looked at the open one
    /// (`nightly` with `until_decided`: crate::sequential).
    later: BTreeMap<u32, VecDeque<EpisodePlan>>,
    /// How many workers hold each task's env.
    holders: BTreeMap<TaskKey, usize>,
}

impl Dispatch {
    pub fn new(pending: VecDeque<EpisodePlan>) -> Self {
        Dispatch { pending, later: BTreeMap::new(), holders: BTreeMap::new() }
    }

    /// Episodes handed out round by round (`round` of each), the lowest round open first.
    pub fn in_rounds(pending: VecDeque<EpisodePlan>, round: impl Fn(&EpisodePlan) -> u32) -> Self {
        let mut later: BTreeMap<u32, VecDeque<EpisodePlan>> = BTreeMap::new();
        for plan in pending {
            later.entry(round(&plan)).or_default().push_back(plan);
        }
        let mut d = Dispatch { pending: VecDeque::new(), later, holders: BTreeMap::new() };
        d.open_next_round();
        d
    }

    /// Nothing is left to run, in the open round or any later one.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty() && self.later.is_empty()
    }

    pub fn len(&self) -> usize {
        self.pending.len() + self.later.values().map(VecDeque::len).sum::<usize>()
    }

    /// The open round has nothing left to hand out, and a later round waits.
    pub fn round_drained(&self) -> bool {
        self.pending.is_empty() && !self.later.is_empty()
    }

    /// Opens the next round; false when none is left.
    pub fn open_next_round(&mut self) -> bool {
        match self.later.pop_first() {
            Some((_, plans)) => {
                self.pending.extend(plans);
                true
            }
            None => false,
        }
    }

    /// Drops every episode not handed out yet (the check has decided); how many.
    pub fn drop_remaining(&mut self) -> usize {
        let n = self.len();
        self.pending.clear();
        self.later.clear();
        n
    }

    /// The next episode for a worker that last ran `held` (None: a fresh worker). On its task it
    /// takes the first pending trial after the one it ran (its env is reset that far; a worker that
    /// joined the task in the middle keeps to its half), else the task's first pending one.
    pub fn next(&mut self, held: Option<&Held>) -> Option<EpisodePlan> {
        if let Some(Held { task, trial }) = held {
            let of_task = |p: &EpisodePlan| &task_of(p) == task;
            let ahead =
                self.pending.iter().enumerate().filter(|(_, p)| of_task(p) && p.key.trial > *trial).min_by_key(|(_, p)| p.key.trial);
            let at = ahead.map(|(i, _)| i).or_else(|| self.pending.iter().position(of_task));
            if let Some(i) = at {
                return self.pending.remove(i);
            }
            if let Some(n) = self.holders.get_mut(task) {
                *n = n.saturating_sub(1);
            }
        }
        let free = self.pending.iter().position(|p| self.holders.get(&task_of(p)).copied().unwrap_or(0) == 0);
        let i = match free {
            Some(i) => i,
            None => {
                let mut count: BTreeMap<TaskKey, Vec<usize>> = BTreeMap::new();
                for (i, p) in self.pending.iter().enumerate() {
                    count.entry(task_of(p)).or_default().push(i);
                }
                let (_, at) = count.into_iter().max_by_key(|(_, at)| at.len())?;
                at[at.len() / 2]
            }
        };
        let plan = self.pending.remove(i)?;
        *self.holders.entry(task_of(&plan)).or_insert(0) += 1;
        Some(plan)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::tests::plan_of;

    fn ids(v: &[EpisodePlan]) -> Vec<String> {
        v.iter().map(|p| format!("{}/{}", p.key.task_index, p.key.trial)).collect()
    }

    #[test]
    fn rounds_are_handed_out_one_after_another() {
        let mut d = Dispatch::in_rounds(plan_of(&[0, 1], 4).into(), |p| p.key.trial / 2);
        assert_eq!((d.len(), d.round_drained()), (8, false));
        let mut got = Vec::new();
        while let Some(p) = d.next(None) {
            got.push(p);
        }
        let mut got = ids(&got);
        got.sort();
        assert_eq!(got, ["0/0", "0/1", "1/0", "1/1"], "the first round only");
        assert!(d.round_drained() && !d.is_empty());
        assert!(d.open_next_round());
        assert_eq!(d.next(None).map(|p| p.key.trial / 2), Some(1), "then the second");
        assert_eq!(d.drop_remaining(), 3);
        assert!(d.is_empty() && !d.round_drained() && !d.open_next_round());
    }

    #[test]
    fn workers_stay_on_their_task_and_split_the_last_one() {
        // Two tasks of four trials, two workers taking turns.
        let mut d = Dispatch::new(plan_of(&[0, 1], 4).into());
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let (mut ha, mut hb) = (None, None);
        while !d.is_empty() {
            if let Some(p) = d.next(ha.as_ref()) {
                ha = Some(Held::after(&p));
                a.push(p);
            }
            if let Some(p) = d.next(hb.as_ref()) {
                hb = Some(Held::after(&p));
                b.push(p);
            }
        }
        assert_eq!(ids(&a), ["0/0", "0/1", "0/2", "0/3"]);
        assert_eq!(ids(&b), ["1/0", "1/1", "1/2", "1/3"]);

        // One task left for three workers: the newcomers join in the middle of what is pending.
        let mut d = Dispatch::new(plan_of(&[0], 8).into());
        let first = d.next(None).unwrap();
        let second = d.next(None).unwrap();
        assert_eq!((first.key.trial, second.key.trial), (0, 4));
        // Each keeps to its half: the next pending trial after its own (one reset each), never a
        // trial behind it (a rebuild and a replay of resets).
        let (mut owner, mut joiner) = (Held::after(&first), Held::after(&second));
        let mut got = Vec::new();
        while !d.is_empty() {
            let p = d.next(Some(&owner)).unwrap();
            owner = Held::after(&p);
            got.push(format!("o{}", p.key.trial));
            if let Some(p) = d.next(Some(&joiner)) {
                joiner = Held::after(&p);
                got.push(format!("j{}", p.key.trial));
            }
        }
        assert_eq!(got, ["o1", "j5", "o2", "j6", "o3", "j7"]);
        // With nothing ahead, a holder goes back to its task's first pending trial.
        let mut d = Dispatch::new(plan_of(&[0], 3).into());
        let last = d.pending.remove(2).unwrap();
        assert_eq!(d.next(Some(&Held::after(&last))).unwrap().key.trial, 0);
    }

    #[test]
    fn a_worker_takes_the_instances_its_env_serves_one_after_another() {
        // LIBERO-Plus instances: x's Robot variant, y's Noise instance, x's Noise instance, x's Camera one.
        let names = [
            "x_view_0_0_100_0_0_initstate_5",
            "y_view_0_0_100_0_0_initstate_0_noise_2",
            "x_view_0_0_100_0_0_initstate_0_noise_7",
            "x_view_10_0_100_0_0_initstate_0",
        ];
        let mut plans = plan_of(&[0, 1, 2], 1);
        plans.push(plans[2].clone());
        for (i, (p, name)) in plans.iter_mut().zip(names).enumerate() {
            p.key.task_index = i;
            p.task.name = name.into();
            p.task.perturbation = Some(crate::perturb::Perturbation::Liberoplus(crate::perturb::liberoplus::perturbation_of(name)));
        }
        assert_eq!(task_of(&plans[0]), task_of(&plans[2]));
        assert_ne!(task_of(&plans[0]), task_of(&plans[3]), "another camera view is another env");
        let mut d = Dispatch::new(plans.into());
        let a = d.next(None).unwrap();
        let b = d.next(None).unwrap();
        assert_eq!((a.key.task_index, b.key.task_index), (0, 1));
        assert_eq!(d.next(Some(&Held::after(&a))).unwrap().key.task_index, 2, "x's env serves x's Noise instance next");
        assert_eq!(d.next(Some(&Held::after(&b))).unwrap().key.task_index, 3);
    }

    #[test]
    fn every_episode_is_handed_out_once() {
        let plans = plan_of(&[0, 1, 2], 5);
        let mut d = Dispatch::new(plans.clone().into());
        let mut held: Vec<Option<Held>> = vec![None; 4];
        let mut out = Vec::new();
        for turn in 0.. {
            let w = turn % held.len();
            match d.next(held[w].as_ref()) {
                Some(p) => {
                    held[w] = Some(Held::after(&p));
                    out.push(p);
                }
                None if d.is_empty() => break,
                None => {}
            }
        }
        let mut got = ids(&out);
        let mut want = ids(&plans);
        got.sort();
        want.sort();
        assert_eq!(got, want);
    }
}
