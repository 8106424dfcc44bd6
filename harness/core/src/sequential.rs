//! Stopping a regression check as soon as it has decided (`nightly` with `until_decided = true`,
//! docs/reports.md "Stopping when decided").
//!
//! The candidate's episodes are paired with the baseline's on identical scenes (same key, same
//! start-state digest), and each pair gives a difference D = candidate success - baseline success
//! in {-1, 0, +1}. Two bets run on the sequence of D (testing by betting: a nonnegative
//! supermartingale under its null, so by Ville's inequality it reaches 1/a with probability at
//! most a, however often it is looked at):
//! - against "no task got worse" (every pair's expected D >= 0): it gains when D < 0, and a
//!   regression is called when its wealth reaches 1/alpha;
//! - against "every task got worse by min_effect" (expected D <= -min_effect): it gains when
//!   D > -min_effect, and "no regression" is called when its wealth reaches 1/beta.
//!
//! Why bets and not Wald's SPRT or group-sequential boundaries: the effect a researcher names is a
//! drop in success rate, and how it shows in the paired data depends on how often the two runs
//! disagree, which nobody knows in advance; the SPRT needs it (on the discordant pairs alone, the
//! alternative's split is drop / discordance), and group-sequential boundaries need the variance.
//! A bet on the bounded D needs neither, holds with any number of looks, and is exact (no normal
//! approximation) at the small samples of a nightly job. The price is some power against a
//! fixed-sample test; the simulation below measures it.
//!
//! Each bet is the average of a grid of constant-fraction bets (an average of supermartingales
//! that start at 1 is one), so the wealth does not depend on the order of the pairs: a look over
//! the journal gives the same number whatever order the workers finished in.

use serde::{Deserialize, Serialize};

use crate::journal::{EpisodeRecord, Outcome};

/// What a check must tell apart, and how often it may be wrong.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Design {
    /// Chance of calling a regression when no task got worse.
    pub alpha: f64,
    /// Chance of calling "no regression" when every task dropped by `min_effect`.
    pub beta: f64,
    /// The drop in success rate (0-1] that must not pass unseen.
    pub min_effect: f64,
}

impl Design {
    /// A design the bets can run with: alpha and beta in (0, 1), min_effect in (0, 1].
    pub fn check(&self) -> Result<(), String> {
        let open = |x: f64| x > 0.0 && x < 1.0;
        if !open(self.alpha) || !open(self.beta) {
            return Err(format!("alpha ({}) and beta ({}) must be in (0, 1)", self.alpha, self.beta));
        }
        if !(self.min_effect > 0.0 && self.min_effect <= 1.0) {
            return Err(format!("min_effect ({}) must be in (0, 1]: stopping early needs the drop it must not miss", self.min_effect));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    Regressed,
    NoRegression,
}

impl Decision {
    pub fn as_str(self) -> &'static str {
        match self {
            Decision::Regressed => "regressed",
            Decision::NoRegression => "no regression",
        }
    }
}

/// The evidence of the paired episodes seen so far.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Evidence {
    /// Pairs on identical scenes, neither an error.
    pub pairs: usize,
    /// Pairs the candidate solved and the baseline did not.
    pub candidate_won: usize,
    /// Pairs the baseline solved and the candidate did not.
    pub baseline_won: usize,
    /// Wealth of the bet against "no task got worse" (a regression is called at 1/alpha).
    pub e_regressed: f64,
    /// Wealth of the bet against "every task dropped by min_effect" (called at 1/beta).
    pub e_no_regression: f64,
}

impl Evidence {
    /// What the evidence decides under `design`, if anything. A regression is checked first:
    /// both at once would need both nulls false, and missing a regression is the costlier error.
    pub fn decision(&self, design: &Design) -> Option<Decision> {
        if self.e_regressed >= 1.0 / design.alpha {
            Some(Decision::Regressed)
        } else if self.e_no_regression >= 1.0 / design.beta {
            Some(Decision::NoRegression)
        } else {
            None
        }
    }
}

/// Bets of each grid fraction, from 1/(2*GRID) to 1/2 of the largest safe stake.
const GRID: usize = 20;

/// The two bets, fed one paired difference at a time.
#[derive(Debug, Clone)]
pub struct Bets {
    min_effect: f64,
    /// ln wealth of each grid bet: against "no task got worse", then against "dropped by min_effect".
    log_regressed: [f64; GRID],
    log_no_regression: [f64; GRID],
    pairs: usize,
    candidate_won: usize,
    baseline_won: usize,
}

impl Bets {
    pub fn new(min_effect: f64) -> Self {
        Bets { min_effect, log_regressed: [0.0; GRID], log_no_regression: [0.0; GRID], pairs: 0, candidate_won: 0, baseline_won: 0 }
    }

    /// One pair's difference, candidate success minus baseline success (-1, 0 or +1).
    pub fn observe(&mut self, d: i8) {
        debug_assert!((-1..=1).contains(&d));
        let d = f64::from(d);
        self.pairs += 1;
        self.candidate_won += usize::from(d > 0.0);
        self.baseline_won += usize::from(d < 0.0);
        // Against E[D] >= 0: stake on D below 0; the factor 1 + l(0 - D) stays > 0 for l < 1.
        // Against E[D] <= -m: stake on D above -m; 1 + l(D + m) stays > 0 for l < 1/(1 - m).
        let safe_no_regression = if self.min_effect < 1.0 { 1.0 / (1.0 - self.min_effect) } else { f64::INFINITY };
        for j in 0..GRID {
            let fraction = (j + 1) as f64 / (2 * GRID) as f64;
            self.log_regressed[j] += (1.0 - fraction * d).ln();
            // With min_effect 1 no pair can count against the bet; any stake is safe, take 1/2.
            let stake = if safe_no_regression.is_finite() { fraction * safe_no_regression } else { fraction };
            self.log_no_regression[j] += (1.0 + stake * (d + self.min_effect)).ln();
        }
    }

    pub fn evidence(&self) -> Evidence {
        Evidence {
            pairs: self.pairs,
            candidate_won: self.candidate_won,
            baseline_won: self.baseline_won,
            e_regressed: mean_of_exp(&self.log_regressed),
            e_no_regression: mean_of_exp(&self.log_no_regression),
        }
    }
}

fn mean_of_exp(logs: &[f64]) -> f64 {
    let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let sum: f64 = logs.iter().map(|l| (l - top).exp()).sum();
    (top + (sum / logs.len() as f64).ln()).exp()
}

/// The paired difference of a candidate episode, when the baseline ran the same scene: same key,
/// same start-state digest, neither an error (an error says nothing about the policy).
pub fn paired_difference(baseline: Option<&EpisodeRecord>, candidate: &EpisodeRecord) -> Option<i8> {
    let b = baseline?;
    let same_scene = b.start_state_sha256.is_some() && b.start_state_sha256 == candidate.start_state_sha256;
    let completed = b.outcome != Outcome::Error && candidate.outcome != Outcome::Error;
    (same_scene && completed).then(|| i8::from(candidate.success) - i8::from(b.success))
}

/// What `nightly` asks of a run: pair with this accepted baseline, decide under this design,
/// look this often.
#[derive(Debug, Clone)]
pub struct UntilDecided {
    pub baseline: std::path::PathBuf,
    pub design: Design,
    pub looks: u32,
}

/// How a run with `until_decided` ended its check, in run.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// The accepted baseline run the episodes were paired with.
    pub baseline: String,
    pub design: Design,
    /// None: no look decided; every planned episode ran and the fixed-sample gate decides.
    pub decision: Option<Decision>,
    /// Looks made (one after each round of trials) and planned.
    pub looks: u32,
    pub planned_looks: u32,
    pub episodes_run: usize,
    pub episodes_planned: usize,
    /// Episodes not run because the check had decided.
    pub episodes_saved: usize,
    pub evidence: Evidence,
}

/// The trial rounds of a run checked `looks` times: round r holds trials [r*B, (r+1)*B) of every
/// task, B = ceil(trials / looks), so every look sees every task equally often.
pub fn round_of(trial: u32, trials: u32, looks: u32) -> u32 {
    trial / block(trials, looks)
}

pub fn block(trials: u32, looks: u32) -> u32 {
    trials.div_ceil(looks.clamp(1, trials.max(1))).max(1)
}

/// A simulated nightly: tasks with these baseline success rates, every task `effect` worse in the
/// candidate (negative: better), `trials` trials each, a look after every round.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub baseline_rates: Vec<f64>,
    pub effect: f64,
    pub trials: u32,
    pub looks: u32,
    /// Chance that a pair's two outcomes come from one draw (the same scene being as hard for both
    /// policies); otherwise they are drawn independently.
    pub shared: f64,
}

/// How often the check ended each way in a simulation, and what it ran.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OperatingPoint {
    pub regressed: f64,
    pub no_regression: f64,
    pub undecided: f64,
    /// Mean share of the planned episodes that ran.
    pub episodes_run: f64,
}

/// `reps` simulated runs of `scenario` under `design` (deterministic for a seed).
pub fn simulate(design: &Design, scenario: &Scenario, reps: u32, seed: u64) -> OperatingPoint {
    let mut rng = crate::rng::SplitMix64::new(seed);
    let (mut regressed, mut no_regression, mut ran) = (0u32, 0u32, 0u64);
    let planned = scenario.trials as u64 * scenario.baseline_rates.len() as u64;
    let b = block(scenario.trials, scenario.looks);
    for _ in 0..reps {
        let mut bets = Bets::new(design.min_effect);
        let mut episodes = 0u64;
        let mut start = 0;
        let mut decided = None;
        while start < scenario.trials && decided.is_none() {
            let end = (start + b).min(scenario.trials);
            for &p in &scenario.baseline_rates {
                let q = (p - scenario.effect).clamp(0.0, 1.0);
                for _ in start..end {
                    let u = rng.next_f64();
                    let v = if rng.next_f64() < scenario.shared { u } else { rng.next_f64() };
                    bets.observe(i8::from(v < q) - i8::from(u < p));
                    episodes += 1;
                }
            }
            start = end;
            decided = bets.evidence().decision(design);
        }
        ran += episodes;
        match decided {
            Some(Decision::Regressed) => regressed += 1,
            Some(Decision::NoRegression) => no_regression += 1,
            None => {}
        }
    }
    let r = f64::from(reps);
    OperatingPoint {
        regressed: f64::from(regressed) / r,
        no_regression: f64::from(no_regression) / r,
        undecided: f64::from(reps - regressed - no_regression) / r,
        episodes_run: ran as f64 / (r * planned as f64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The nightly of docs/reports.md: 10 tasks of 50 trials, 5 looks, half the pairs sharing
    /// their draw.
    fn scenario(effect: f64) -> Scenario {
        scenario_of(effect, 50)
    }

    fn scenario_of(effect: f64, trials: u32) -> Scenario {
        let baseline_rates = vec![0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6, 0.55, 0.5];
        Scenario { baseline_rates, effect, trials, looks: 5, shared: 0.5 }
    }

    const DESIGN: Design = Design { alpha: 0.025, beta: 0.1, min_effect: 0.1 };

    #[test]
    fn the_error_rates_hold_under_the_looks() {
        // 2,000 runs each: the simulation's own standard error is below 0.5 points at these rates.
        let same = simulate(&DESIGN, &scenario(0.0), 2000, 1);
        assert!(same.regressed <= DESIGN.alpha, "false alarms {same:?}");
        let dropped = simulate(&DESIGN, &scenario(DESIGN.min_effect), 2000, 2);
        assert!(dropped.no_regression <= DESIGN.beta, "missed regressions {dropped:?}");
        // A better candidate is never called a regression; nothing is lost by looking.
        let better = simulate(&DESIGN, &scenario(-0.1), 2000, 3);
        assert_eq!(better.regressed, 0.0);
        // And it decides: most identical runs stop early as "no regression", most real drops of
        // the named size are called, each with a good part of the plan saved.
        assert!(same.no_regression > 0.8 && same.episodes_run < 0.75, "{same:?}");
        assert!(dropped.regressed > 0.5 && dropped.episodes_run < 0.9, "{dropped:?}");
        // Deterministic for a seed.
        assert_eq!(simulate(&DESIGN, &scenario(0.0), 200, 1), simulate(&DESIGN, &scenario(0.0), 200, 1));
    }

    /// Prints the operating characteristics table of docs/reports.md:
    /// `cargo test -p fomo-core --release sequential::tests::operating_table -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn operating_table() {
        println!("| trials per task | true drop | called regressed | called no regression | undecided (full run) | episodes run |");
        println!("|---|---|---|---|---|---|");
        let cases = [50, 20].into_iter().flat_map(|t| [-0.1, 0.0, 0.05, 0.1, 0.15, 0.2].map(|e| (t, e)));
        for (i, (trials, effect)) in cases.enumerate() {
            let o = simulate(&DESIGN, &scenario_of(effect, trials), 10_000, 100 + i as u64);
            println!(
                "| {trials} | {:+.2} | {:.2}% | {:.2}% | {:.2}% | {:.1}% |",
                effect,
                100.0 * o.regressed,
                100.0 * o.no_regression,
                100.0 * o.undecided,
                100.0 * o.episodes_run
            );
        }
    }

    #[test]
    fn the_bets_move_the_right_way_and_pairs_need_the_same_scene() {
        let mut bets = Bets::new(0.1);
        for _ in 0..40 {
            bets.observe(-1);
        }
        let e = bets.evidence();
        assert_eq!((e.pairs, e.baseline_won, e.candidate_won), (40, 40, 0));
        assert_eq!(e.decision(&DESIGN), Some(Decision::Regressed));
        assert!(e.e_no_regression < 1.0);
        let mut bets = Bets::new(0.1);
        for _ in 0..200 {
            bets.observe(0);
        }
        let e = bets.evidence();
        assert_eq!(e.e_regressed, 1.0, "concordant pairs say nothing about a regression");
        assert_eq!(e.decision(&DESIGN), Some(Decision::NoRegression));
        // The wealth does not depend on the order of the pairs.
        let (mut a, mut b) = (Bets::new(0.1), Bets::new(0.1));
        for d in [1, -1, 0, 0, -1] {
            a.observe(d);
        }
        for d in [0, -1, 0, -1, 1] {
            b.observe(d);
        }
        assert!((a.evidence().e_regressed - b.evidence().e_regressed).abs() < 1e-12);
        assert!(Design { min_effect: 0.0, ..DESIGN }.check().unwrap_err().contains("min_effect"));
        assert!(DESIGN.check().is_ok());

        let rec = |success: bool, digest: Option<&str>, outcome: Outcome| EpisodeRecord {
            success,
            start_state_sha256: digest.map(str::to_string),
            ..crate::journal::tests::record(0, 0, outcome)
        };
        let base = rec(true, Some("ab"), Outcome::Success);
        assert_eq!(paired_difference(Some(&base), &rec(false, Some("ab"), Outcome::Failure)), Some(-1));
        assert_eq!(paired_difference(Some(&base), &rec(true, Some("ab"), Outcome::Success)), Some(0));
        assert_eq!(paired_difference(Some(&base), &rec(false, Some("cd"), Outcome::Failure)), None, "another scene");
        assert_eq!(paired_difference(Some(&base), &rec(false, None, Outcome::Failure)), None);
        assert_eq!(paired_difference(Some(&base), &rec(false, Some("ab"), Outcome::Error)), None);
        assert_eq!(paired_difference(None, &rec(false, Some("ab"), Outcome::Failure)), None);
    }

    #[test]
    fn rounds_cover_every_trial_and_every_look_sees_each_task_alike() {
        assert_eq!(block(50, 5), 10);
        assert_eq!((round_of(0, 50, 5), round_of(9, 50, 5), round_of(10, 50, 5), round_of(49, 50, 5)), (0, 0, 1, 4));
        assert_eq!(block(7, 3), 3);
        assert_eq!(round_of(6, 7, 3), 2);
        assert_eq!(block(3, 10), 1, "more looks than trials: one trial a round");
        assert_eq!(block(5, 0), 5, "no looks asked: one round");
    }
}
