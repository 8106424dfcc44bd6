//! Which pending episode a worker runs next. A worker keeps the env of the task it ran last, and
//! under the reference reset schedule its next trial of that task costs one reset, while any other
//! choice costs a rebuild and k+1 resets (docs/evaluation.md, "Reset schedule"). So a worker stays
//! on its task, a free worker takes a task nobody runs, and only when none is left does it join the
//! task with the most pending episodes, in the middle of them (the owner keeps the first half).
//! Outcomes never depend on this choice (tests/e2e.rs runs one plan under two schedules); only
//! the time does.

use std::collections::{BTreeMap, VecDeque};

use crate::plan::EpisodePlan;

/// (suite, task index): the unit a worker holds an env for.
pub type TaskKey = (String, usize);

pub fn task_of(plan: &EpisodePlan) -> TaskKey {
    (plan.key.suite.clone(), plan.key.task_index)
}

pub struct Dispatch {
    pending: VecDeque<EpisodePlan>,
    /// How many workers hold each task's env.
    holders: BTreeMap<TaskKey, usize>,
}

impl Dispatch {
    pub fn new(pending: VecDeque<EpisodePlan>) -> Self {
        Dispatch { pending, holders: BTreeMap::new() }
    }

    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The next episode for a worker that last ran an episode of `held` (None: a fresh worker).
    pub fn next(&mut self, held: Option<&TaskKey>) -> Option<EpisodePlan> {
        if let Some(task) = held {
            if let Some(i) = self.pending.iter().position(|p| &task_of(p) == task) {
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
    fn workers_stay_on_their_task_and_split_the_last_one() {
        // Two tasks of four trials, two workers taking turns.
        let mut d = Dispatch::new(plan_of(&[0, 1], 4).into());
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let (mut ha, mut hb) = (None, None);
        while !d.is_empty() {
            if let Some(p) = d.next(ha.as_ref()) {
                ha = Some(task_of(&p));
                a.push(p);
            }
            if let Some(p) = d.next(hb.as_ref()) {
                hb = Some(task_of(&p));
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
        let held = task_of(&second);
        assert_eq!(d.next(Some(&held)).unwrap().key.trial, 1, "a holder takes the next pending trial of its task");
    }

    #[test]
    fn every_episode_is_handed_out_once() {
        let plans = plan_of(&[0, 1, 2], 5);
        let mut d = Dispatch::new(plans.clone().into());
        let mut held: Vec<Option<TaskKey>> = vec![None; 4];
        let mut out = Vec::new();
        for turn in 0.. {
            let w = turn % held.len();
            match d.next(held[w].as_ref()) {
                Some(p) => {
                    held[w] = Some(task_of(&p));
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
