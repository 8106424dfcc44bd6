//! The sequential check of a run against an accepted baseline (`nightly` with `until_decided`):
//! the run is handed out in rounds of trials, and after each round the dispatcher asks the check
//! whether the paired episodes so far decide (fomo_core::sequential). Deciding drops the episodes
//! not handed out yet; those in flight still finish and are journaled.

use std::collections::BTreeMap;

use anyhow::{Context, Result};

use crate::journal::EpisodeRecord;
use crate::plan::EpisodePlan;
use crate::sequential::{self, Bets, Check, Decision, Evidence, UntilDecided};

/// The check's state while the run goes on.
pub struct Checker {
    asked: UntilDecided,
    baseline: BTreeMap<String, EpisodeRecord>,
    trials: u32,
    planned_episodes: usize,
    looks: u32,
    decision: Option<Decision>,
    evidence: Option<Evidence>,
    saved: usize,
}

impl Checker {
    /// Reads the baseline's journal; `trials` per task and the plan's size fix the rounds.
    pub fn new(asked: UntilDecided, trials: u32, planned_episodes: usize) -> Result<Self> {
        let journal = asked.baseline.join("episodes.jsonl");
        let baseline = crate::journal::read(&journal).with_context(|| format!("the baseline's journal {}", journal.display()))?;
        Ok(Checker { asked, baseline, trials, planned_episodes, looks: 0, decision: None, evidence: None, saved: 0 })
    }

    /// The round an episode belongs to (one look after each).
    pub fn round(&self, plan: &EpisodePlan) -> u32 {
        sequential::round_of(plan.key.trial, self.trials, self.asked.looks)
    }

    pub fn planned_looks(&self) -> u32 {
        self.trials.div_ceil(sequential::block(self.trials, self.asked.looks))
    }

    pub fn decided(&self) -> bool {
        self.decision.is_some()
    }

    /// Looks at every journaled episode (the wealth does not depend on their order); a line for
    /// the terminal, and the decision, if the evidence has reached one.
    pub fn look(&mut self, records: &BTreeMap<String, EpisodeRecord>) -> (String, Option<Decision>) {
        let mut bets = Bets::new(self.asked.design.min_effect);
        for (key, r) in records {
            if let Some(d) = sequential::paired_difference(self.baseline.get(key), r) {
                bets.observe(d);
            }
        }
        let e = bets.evidence();
        self.looks += 1;
        self.evidence = Some(e);
        self.decision = e.decision(&self.asked.design);
        let what = self.decision.map_or_else(|| "not decided: the next round runs".to_string(), |d| format!("decided: {}", d.as_str()));
        let line = format!(
            "check {} of {}: {} pairs on identical scenes, baseline won {}, candidate won {}; evidence of a regression {:.2} \
             (decides at {:.0}), of none {:.2} (decides at {:.0}): {what}",
            self.looks,
            self.planned_looks(),
            e.pairs,
            e.baseline_won,
            e.candidate_won,
            e.e_regressed,
            1.0 / self.asked.design.alpha,
            e.e_no_regression,
            1.0 / self.asked.design.beta,
        );
        (line, self.decision)
    }

    /// Episodes dropped when the check decided.
    pub fn saved(&mut self, n: usize) {
        self.saved = n;
    }

    /// What run.json records of the check.
    pub fn outcome(&self, episodes_run: usize) -> Check {
        Check {
            baseline: self.asked.baseline.display().to_string(),
            design: self.asked.design,
            decision: self.decision,
            looks: self.looks,
            planned_looks: self.planned_looks(),
            episodes_run,
            episodes_planned: self.planned_episodes,
            episodes_saved: self.saved,
            evidence: self.evidence.unwrap_or_else(|| Bets::new(self.asked.design.min_effect).evidence()),
        }
    }
}
