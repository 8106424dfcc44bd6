//! `fomo-eval compare BASELINE CANDIDATE`: the regression gate. Two runs of the same protocol on the
//! same instances are compared cell by cell (overall, per family, per suite, per task).
//!
//! fomo-eval's scenes are byte-identical for a (suite, task, trial, seed) across runs, so two runs'
//! episodes of one instance are a matched pair when their starting scenes' digests agree
//! (`EpisodeRecord::start_state_sha256`). A cell whose evaluated episodes are all matched pairs
//! gets McNemar's exact test (the sign test of the discordant pairs); any other cell gets Fisher's
//! exact test of the two samples, and the row says why it was not paired. Pooled cells (overall,
//! family, suite) pool the pairs of their tasks: with each pair its own stratum, the exact
//! conditional test over strata is the sign test of all discordant pairs, whatever each task's rate.
//!
//! Verdicts per cell: REGRESSED / IMPROVED when p < alpha and the rate moved by at least
//! `min_effect` in that direction; UNDERPOWERED when the cell has so few episodes that no outcome
//! could reach p < alpha; UNCHANGED otherwise. Task cells are tested with Holm's adjustment over
//! the task cells (their family-wise error rate is alpha); each pooled cell is tested at alpha
//! on its own (a gate errs on the side of flagging).

use std::collections::{BTreeMap, BTreeSet};

use anyhow::Result;
use fomo_core::journal::{EpisodeRecord, Outcome};
use serde::Serialize;

use crate::report::RunData;
use crate::results::Cell;
use crate::stats::{fisher_exact, fisher_min_p, holm, mcnemar_exact, mcnemar_min_p};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Verdict {
    Regressed,
    Improved,
    Unchanged,
    Underpowered,
}

#[derive(Debug, Clone, Serialize)]
pub struct CellComparison {
    /// "overall", "SUITE" or "SUITE/TASK: name".
    pub scope: String,
    pub baseline: Cell,
    pub candidate: Cell,
    /// Candidate rate minus baseline rate.
    pub difference: f64,
    pub test: Test,
    pub p_value: f64,
    /// Task cells: the p-value after Holm's adjustment over every task cell (what the verdict
    /// uses). None for pooled cells, tested at alpha on their own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p_adjusted: Option<f64>,
    pub verdict: Verdict,
}

/// The test a cell used.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "name", rename_all = "snake_case")]
pub enum Test {
    /// Every evaluated episode had a partner in the other run that started from the same scene.
    /// `baseline_only` pairs succeeded in the baseline alone, `candidate_only` in the candidate
    /// alone: the discordant pairs, all the test looks at.
    McnemarExact { pairs: u64, baseline_only: u64, candidate_only: u64 },
    /// The episodes could not be paired, for the reason given.
    FisherExact { unpaired_because: String },
}

/// How a baseline episode stands against the candidate's episode of the same instance.
enum Pairing {
    /// Both evaluated, from the same starting scene.
    Matched { baseline_won: bool, candidate_won: bool },
    /// The candidate's episode is an error: no evaluated pair, left out as cells leave errors out.
    Dropped,
    /// Both have starting-scene digests, and they differ.
    Moved,
    /// One of them has no digest (a journal from before it was recorded).
    Unrecorded,
    /// The candidate has no episode of the instance.
    Alone,
}

/// Every evaluated baseline episode with its pairing, worked out once for all cells.
struct Episodes<'a> {
    baseline: Vec<(&'a EpisodeRecord, Pairing)>,
}

impl<'a> Episodes<'a> {
    fn of(a: &'a RunData, b: &'a RunData) -> Self {
        let evaluated = |r: &EpisodeRecord| r.outcome != Outcome::Error;
        let candidate: BTreeMap<String, &EpisodeRecord> = b.records.iter().map(|r| (r.key(), r)).collect();
        let pairing = |x: &EpisodeRecord| match candidate.get(&x.key()) {
            None => Pairing::Alone,
            Some(y) if !evaluated(y) => Pairing::Dropped,
            Some(y) => match (&x.start_state_sha256, &y.start_state_sha256) {
                (Some(p), Some(q)) if p == q => Pairing::Matched { baseline_won: x.success, candidate_won: y.success },
                (Some(_), Some(_)) => Pairing::Moved,
                _ => Pairing::Unrecorded,
            },
        };
        Episodes { baseline: a.records.iter().filter(|r| evaluated(r)).map(|r| (r, pairing(r))).collect() }
    }

    /// The test for the episodes `in_scope` selects: McNemar's when every evaluated episode of
    /// the scope is matched, by key and starting scene, with an evaluated one of the other run.
    fn test(&self, in_scope: impl Fn(&EpisodeRecord) -> bool) -> Test {
        let (mut pairs, mut baseline_only, mut candidate_only, mut unrecorded, mut moved, mut alone) = (0, 0, 0, 0, 0, 0);
        for (_, p) in self.baseline.iter().filter(|(r, _)| in_scope(r)) {
            match p {
                Pairing::Matched { baseline_won, candidate_won } => {
                    pairs += 1;
                    baseline_only += u64::from(*baseline_won && !candidate_won);
                    candidate_only += u64::from(*candidate_won && !baseline_won);
                }
                Pairing::Dropped => {}
                Pairing::Moved => moved += 1,
                Pairing::Unrecorded => unrecorded += 1,
                Pairing::Alone => alone += 1,
            }
        }
        let why = if moved > 0 {
            Some(format!("{moved} episode pairs started from different scenes"))
        } else if unrecorded > 0 {
            Some(format!("{unrecorded} episodes have no starting-scene digest (journals before it was recorded)"))
        } else if alone > 0 {
            Some(format!("{alone} episodes have no partner"))
        } else {
            (pairs == 0).then(|| "no evaluated pair".to_string())
        };
        match why {
            Some(unpaired_because) => Test::FisherExact { unpaired_because },
            None => Test::McnemarExact { pairs, baseline_only, candidate_only },
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Options {
    pub alpha: f64,
    pub min_effect: f64,
    /// Compare runs rendered by different OpenGL implementations (`--allow-mixed-renderers`).
    pub allow_mixed_renderers: bool,
}

/// What makes two runs incomparable, every difference named; empty when comparable.
pub fn differences(a: &RunData, b: &RunData) -> Vec<String> {
    let (ma, mb) = (&a.manifest, &b.manifest);
    let mut d = Vec::new();
    let mut check = |what: &str, x: String, y: String| {
        if x != y {
            d.push(format!("{what}: baseline {x}, candidate {y}"));
        }
    };
    check("suite", ma.config.suite.name.clone(), mb.config.suite.name.clone());
    let budgets = |m: &crate::manifest::Manifest| {
        m.config
            .suite
            .members
            .iter()
            .map(|x| format!("{}={}", x.suite, m.config.max_steps.unwrap_or(x.max_steps)))
            .collect::<Vec<_>>()
            .join(",")
    };
    check("step budgets", budgets(ma), budgets(mb));
    check("seed", ma.config.seed.to_string(), mb.config.seed.to_string());
    let defaults = |m: &crate::manifest::Manifest| serde_json::to_string(&m.config.suite.defaults).unwrap_or_default();
    check("suite protocol (warm-up, render size, ...)", defaults(ma), defaults(mb));
    check("image resize", format!("{:?}", ma.resize), format!("{:?}", mb.resize));
    check("init states", format!("{:?}", ma.config.init_states_file), format!("{:?}", mb.config.init_states_file));
    let replan = |m: &crate::manifest::Manifest| m.config.replan_every.unwrap_or(m.policy.chunk_len).to_string();
    check("actions executed per chunk", replan(ma), replan(mb));
    let prompts =
        |m: &crate::manifest::Manifest| if m.config.upstream_prompts { "upstream file-name prompts" } else { "clean prompts" }.to_string();
    check("LIBERO-Plus prompts", prompts(ma), prompts(mb));
    // Trial 0 starts in the same scene under both schedules; later trials do not.
    let schedule = |run: &RunData| {
        let s = if run.records.iter().all(|r| r.trial == 0) {
            crate::plan::ResetSchedule::Reference
        } else {
            run.manifest.config.reset_schedule
        };
        s.as_str().to_string()
    };
    check("reset schedule (--reset-schedule)", schedule(a), schedule(b));
    // Noise episodes of runs seeded another way saw other corruptions (fomo_core::perturb::sensor).
    let noisy = |run: &RunData| run.records.iter().any(|r| r.family == Some(fomo_core::perturb::Family::Noise));
    if noisy(a) || noisy(b) {
        let seeding = |run: &RunData| run.manifest.config.sensor_noise.as_str().to_string();
        check("sensor-noise seeding", seeding(a), seeding(b));
    }
    // LIBERO-Plus Robot episodes of runs that started them another way began elsewhere
    // (fomo_core::perturb::liberoplus::RobotStart).
    let robot = |run: &RunData| run.records.iter().any(|r| fomo_core::perturb::liberoplus::robot_variant(&r.task_name) != 0);
    if robot(a) || robot(b) {
        let start = |run: &RunData| run.manifest.config.robot_start.as_str().to_string();
        check("LIBERO-Plus Robot start", start(a), start(b));
    }
    if let Some(r) = renderer_difference(a, b) {
        d.push(r);
    }
    let ka: BTreeSet<String> = a.records.iter().map(|r| r.key()).collect();
    let kb: BTreeSet<String> = b.records.iter().map(|r| r.key()).collect();
    // A nightly run its sequential check stopped early ran a part of the baseline's episodes.
    let stopped_early = b.manifest.sequential.as_ref().is_some_and(|c| c.episodes_saved > 0);
    if if stopped_early { !kb.is_subset(&ka) } else { ka != kb } {
        let only = |x: &BTreeSet<String>, y: &BTreeSet<String>, side: &str| {
            let v: Vec<&str> = x.difference(y).map(String::as_str).collect();
            let more = if v.len() > 5 { ", ..." } else { "" };
            match v.len() {
                0 => format!("none only in the {side}"),
                n => format!("{n} only in the {side} ({}{more})", v[..n.min(5)].join(", ")),
            }
        };
        d.push(format!("instance sets differ: {}; {}", only(&ka, &kb, "baseline"), only(&kb, &ka, "candidate")));
    }
    d
}

/// The renderer that made the frames, as recorded (run.json `simulator.gl`; older runs recorded
/// none). Mesa's llvmpipe and a GPU driver may render different pixels, so a closed-loop policy
/// may act differently under them. A run whose workers rendered with several (`simulator.gl_other`)
/// lists them all.
fn renderer(run: &RunData) -> Option<String> {
    let sim = &run.manifest.simulator;
    let name = |gl: &serde_json::Value| Some(format!("{} / {}", gl.get("vendor")?.as_str()?, gl.get("renderer")?.as_str()?));
    let mut all = vec![name(sim.get("gl")?)?];
    let others = sim.get("gl_other").and_then(|o| o.as_array()).map(Vec::as_slice).unwrap_or_default();
    all.extend(others.iter().filter_map(name));
    Some(all.join(" + "))
}

const RENDERER: &str = "renderer (OpenGL vendor / renderer)";

/// Runs whose frames came from different OpenGL implementations, when both recorded theirs.
fn renderer_difference(a: &RunData, b: &RunData) -> Option<String> {
    let (x, y) = (renderer(a)?, renderer(b)?);
    (x != y).then(|| format!("{RENDERER}: baseline {x}, candidate {y} (--allow-mixed-renderers compares them anyway)"))
}

fn compare_cell(scope: String, a: &Cell, b: &Cell, test: Test, o: Options) -> CellComparison {
    let (p_value, min_p) = match &test {
        Test::McnemarExact { pairs, baseline_only, candidate_only } => {
            (mcnemar_exact(*baseline_only, *candidate_only), mcnemar_min_p(*pairs))
        }
        Test::FisherExact { .. } => (fisher_exact(a.successes, a.n - a.successes, b.successes, b.n - b.successes), fisher_min_p(a.n, b.n)),
    };
    let underpowered = a.n == 0 || b.n == 0 || min_p >= o.alpha;
    CellComparison {
        scope,
        baseline: a.clone(),
        candidate: b.clone(),
        difference: b.success_rate - a.success_rate,
        test,
        p_value,
        p_adjusted: None,
        verdict: if underpowered { Verdict::Underpowered } else { Verdict::Unchanged },
    }
}

/// The verdict from the p-value the cell is judged by (adjusted where it has one).
fn decide(c: &mut CellComparison, o: Options) {
    if c.verdict == Verdict::Underpowered {
        return;
    }
    let (p, diff) = (c.p_adjusted.unwrap_or(c.p_value), c.difference);
    c.verdict = if p < o.alpha && diff <= -o.min_effect && diff < 0.0 {
        Verdict::Regressed
    } else if p < o.alpha && diff >= o.min_effect && diff > 0.0 {
        Verdict::Improved
    } else {
        Verdict::Unchanged
    };
}

/// Every cell, overall first. Call only for runs without [`differences`].
pub fn compare(a: &RunData, b: &RunData, o: Options) -> Vec<CellComparison> {
    let episodes = Episodes::of(a, b);
    let mut out = vec![compare_cell("overall".into(), &a.results.overall, &b.results.overall, episodes.test(|_| true), o)];
    if let (Some(fa), Some(fb)) = (&a.results.families, &b.results.families) {
        for ra in &fa.rows {
            if let Some(rb) = fb.rows.iter().find(|r| r.family == ra.family) {
                let test = episodes.test(|r| r.family == Some(ra.family));
                out.push(compare_cell(format!("family {}", ra.family.label()), &ra.cell, &rb.cell, test, o));
            }
        }
        for sa in &fa.by_suite {
            let Some(sb) = fb.by_suite.iter().find(|s| s.suite == sa.suite) else { continue };
            for ra in &sa.rows {
                if let Some(rb) = sb.rows.iter().find(|r| r.family == ra.family) {
                    let test = episodes.test(|r| r.suite == sa.suite && r.family == Some(ra.family));
                    out.push(compare_cell(format!("{} / family {}", sa.suite, ra.family.label()), &ra.cell, &rb.cell, test, o));
                }
            }
        }
    }
    let mut tasks = Vec::new();
    for sa in &a.results.suites {
        let Some(sb) = b.suite(&sa.suite) else { continue };
        out.push(compare_cell(sa.suite.clone(), &sa.cell, &sb.cell, episodes.test(|r| r.suite == sa.suite), o));
        for ta in &sa.tasks {
            if let Some(tb) = b.task(&sa.suite, ta.task_index) {
                let test = episodes.test(|r| r.suite == sa.suite && r.task_index == ta.task_index);
                tasks.push(out.len());
                out.push(compare_cell(format!("{}/{}: {}", sa.suite, ta.task_index, ta.task_name), &ta.cell, &tb.cell, test, o));
            }
        }
    }
    // Holm over the task cells that can reach significance at all: an underpowered cell is no test.
    let gated: Vec<usize> = tasks.into_iter().filter(|&i| out[i].verdict != Verdict::Underpowered).collect();
    let adjusted = holm(&gated.iter().map(|&i| out[i].p_value).collect::<Vec<_>>());
    for (&i, p) in gated.iter().zip(adjusted) {
        out[i].p_adjusted = Some(p);
    }
    out.iter_mut().for_each(|c| decide(c, o));
    out
}

pub fn render(rows: &[CellComparison], o: Options) -> String {
    let mut s = format!(
        "{:<56} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}  {:<8}  verdict\n",
        "cell", "baseline", "candidate", "change", "p", "p (Holm)", "disc b/c", "test"
    );
    for r in rows {
        let (discordant, test) = match &r.test {
            Test::McnemarExact { baseline_only, candidate_only, .. } => (format!("{baseline_only}/{candidate_only}"), "paired"),
            Test::FisherExact { .. } => ("-".to_string(), "unpaired"),
        };
        s.push_str(&format!(
            "{:<56} {:>9} {:>9} {:>+7.1}% {:>9.2e} {:>9} {:>9}  {:<8}  {}\n",
            r.scope.chars().take(56).collect::<String>(),
            format!("{}/{}", r.baseline.successes, r.baseline.n),
            format!("{}/{}", r.candidate.successes, r.candidate.n),
            100.0 * r.difference,
            r.p_value,
            r.p_adjusted.map_or("-".to_string(), |p| format!("{p:.2e}")),
            discordant,
            test,
            serde_json::to_value(r.verdict).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default()
        ));
    }
    let count = |v: Verdict| rows.iter().filter(|r| r.verdict == v).count();
    let paired = rows.iter().filter(|r| matches!(r.test, Test::McnemarExact { .. })).count();
    s.push_str(&format!(
        "\n{paired} of {} cells paired (McNemar's exact test; disc b/c: pairs won by the baseline alone / the candidate alone), \
         the rest unpaired (Fisher's exact test); task cells Holm-adjusted over {} tasks; alpha {}, min effect {:.1} points: \
         {} regressed, {} improved, {} unchanged, {} underpowered\n",
        rows.len(),
        rows.iter().filter(|r| r.p_adjusted.is_some()).count(),
        o.alpha,
        100.0 * o.min_effect,
        count(Verdict::Regressed),
        count(Verdict::Improved),
        count(Verdict::Unchanged),
        count(Verdict::Underpowered)
    ));
    let reasons: BTreeSet<String> = rows
        .iter()
        .filter_map(|r| match &r.test {
            Test::FisherExact { unpaired_because } => Some(format!("{}: {unpaired_because}", r.scope)),
            _ => None,
        })
        .take(5)
        .collect();
    for why in &reasons {
        s.push_str(&format!("unpaired {why}\n"));
    }
    s
}

/// Loads, checks comparability (a `BadInput` error listing every difference) and compares.
pub fn run(baseline: &std::path::Path, candidate: &std::path::Path, o: Options) -> Result<Vec<CellComparison>> {
    let a = RunData::load(baseline).map_err(crate::BadInput::from)?;
    let b = RunData::load(candidate).map_err(crate::BadInput::from)?;
    let mut d = differences(&a, &b);
    if o.allow_mixed_renderers {
        d.retain(|x| !x.starts_with(RENDERER));
    }
    if !d.is_empty() {
        return Err(crate::BadInput(anyhow::anyhow!("the runs are not comparable:\n  {}", d.join("\n  "))).into());
    }
    Ok(compare(&a, &b, o))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::constructed_run;

    const O: Options = Options { alpha: 0.05, min_effect: 0.0, allow_mixed_renderers: false };

    fn verdict(rows: &[CellComparison], scope: &str) -> Verdict {
        rows.iter().find(|r| r.scope.starts_with(scope)).unwrap_or_else(|| panic!("no cell {scope}")).verdict
    }

    #[test]
    fn each_verdict_on_constructed_journals() {
        let tmp = tempfile::tempdir().unwrap();
        let base = constructed_run(
            &tmp.path().join("a"),
            "a",
            &[
                ("libero_spatial", 0, 45, 5, 0),
                ("libero_spatial", 1, 10, 40, 0),
                ("libero_spatial", 2, 25, 25, 0),
                ("libero_spatial", 3, 2, 1, 0),
            ],
        );
        let cand = constructed_run(
            &tmp.path().join("b"),
            "b",
            &[
                ("libero_spatial", 0, 30, 20, 0),
                ("libero_spatial", 1, 30, 20, 0),
                ("libero_spatial", 2, 27, 23, 0),
                ("libero_spatial", 3, 0, 3, 0),
            ],
        );
        assert!(differences(&base, &cand).is_empty());
        let rows = compare(&base, &cand, O);
        assert_eq!(verdict(&rows, "libero_spatial/0"), Verdict::Regressed, "45/50 -> 30/50, p = 9.7e-4");
        assert!((rows.iter().find(|r| r.scope.starts_with("libero_spatial/0")).unwrap().p_value - 0.0009668432030628979).abs() < 1e-12);
        assert_eq!(verdict(&rows, "libero_spatial/1"), Verdict::Improved);
        assert_eq!(verdict(&rows, "libero_spatial/2"), Verdict::Unchanged);
        assert_eq!(verdict(&rows, "libero_spatial/3"), Verdict::Underpowered, "3 vs 3 episodes can never reach p < 0.05");
        // A minimum effect larger than the change turns a significant regression into UNCHANGED.
        let strict = compare(&base, &cand, Options { min_effect: 0.5, ..O });
        assert_eq!(verdict(&strict, "libero_spatial/0"), Verdict::Unchanged);
    }

    fn cell<'a>(rows: &'a [CellComparison], scope: &str) -> &'a CellComparison {
        rows.iter().find(|r| r.scope.starts_with(scope)).unwrap_or_else(|| panic!("no cell {scope}"))
    }

    #[test]
    fn episodes_that_started_from_the_same_scenes_are_compared_as_pairs() {
        let tmp = tempfile::tempdir().unwrap();
        // Successes come first in each task (trials 0..s), so 45/50 -> 30/50 is 15 pairs won by
        // the baseline alone and none by the candidate.
        let counts = |c: [(u32, u32); 4]| -> Vec<(&str, usize, u32, u32, u32)> {
            c.iter().enumerate().map(|(t, &(s, f))| ("libero_spatial", t, s, f, 0)).collect()
        };
        let mut base = constructed_run(&tmp.path().join("a"), "a", &counts([(45, 5), (10, 40), (25, 25), (2, 1)]));
        let mut cand = constructed_run(&tmp.path().join("b"), "b", &counts([(30, 20), (30, 20), (27, 23), (0, 3)]));
        for r in base.records.iter_mut().chain(cand.records.iter_mut()) {
            r.start_state_sha256 = Some(format!("scene {}", r.key()));
        }
        let rows = compare(&base, &cand, O);
        let t0 = cell(&rows, "libero_spatial/0");
        assert_eq!(t0.test, Test::McnemarExact { pairs: 50, baseline_only: 15, candidate_only: 0 });
        assert!((t0.p_value - 2.0 * 0.5f64.powi(15)).abs() < 1e-15, "the sign test of 15 discordant pairs, all one way: {}", t0.p_value);
        assert!(t0.p_value < 0.0009668432030628979 / 10.0, "pairing is far stronger than Fisher's 9.7e-4 here");
        assert_eq!(t0.verdict, Verdict::Regressed);
        assert_eq!(cell(&rows, "libero_spatial/1").test, Test::McnemarExact { pairs: 50, baseline_only: 0, candidate_only: 20 });
        assert_eq!(verdict(&rows, "libero_spatial/1"), Verdict::Improved);
        assert_eq!(verdict(&rows, "libero_spatial/3"), Verdict::Underpowered, "3 pairs can never reach 0.05 (min p 0.25)");
        // Holm over the three task cells that can reach significance; pooled cells are not adjusted.
        let gated: Vec<f64> = ["libero_spatial/0", "libero_spatial/1", "libero_spatial/2"].iter().map(|s| cell(&rows, s).p_value).collect();
        let want = crate::stats::holm(&gated);
        for (scope, w) in ["libero_spatial/0", "libero_spatial/1", "libero_spatial/2"].iter().zip(want) {
            assert_eq!(cell(&rows, scope).p_adjusted, Some(w), "{scope}");
        }
        assert_eq!(cell(&rows, "libero_spatial/3").p_adjusted, None);
        assert_eq!(cell(&rows, "overall").p_adjusted, None);
        // The pooled cells pool every task's pairs: 15 + 0 + 0 + 2 won by the baseline, 0 + 20 + 2 + 0 by the candidate.
        assert_eq!(cell(&rows, "overall").test, Test::McnemarExact { pairs: 153, baseline_only: 17, candidate_only: 22 });

        // One pair of task 2 started from other scenes: task 2 and every cell holding it are unpaired, saying why.
        let moved = cand.records.iter_mut().find(|r| r.task_index == 2 && r.trial == 4).unwrap();
        moved.start_state_sha256 = Some("elsewhere".into());
        let rows = compare(&base, &cand, O);
        for scope in ["libero_spatial/2", "libero_spatial", "overall"] {
            let Test::FisherExact { unpaired_because } = &cell(&rows, scope).test else { panic!("{scope} is paired") };
            assert_eq!(unpaired_because, "1 episode pairs started from different scenes", "{scope}");
        }
        assert!(matches!(cell(&rows, "libero_spatial/0").test, Test::McnemarExact { .. }), "the other tasks stay paired");
        let text = render(&rows, O);
        assert!(text.contains("unpaired libero_spatial/2: task_2: 1 episode pairs started from different scenes"), "{text}");
        assert!(
            text.lines()
                .any(|l| l.starts_with("libero_spatial/0") && l.contains(" 15/0 ") && l.contains("paired") && l.ends_with("REGRESSED")),
            "{text}"
        );

        // An episode that errored on either side is no evaluated pair; journals without digests are unpaired.
        let errored = cand.records.iter_mut().find(|r| r.task_index == 0 && r.trial == 30).unwrap();
        errored.outcome = Outcome::Error;
        errored.success = false;
        assert_eq!(
            Episodes::of(&base, &cand).test(|r| r.task_index == 0),
            Test::McnemarExact { pairs: 49, baseline_only: 14, candidate_only: 0 }
        );
        base.records.iter_mut().for_each(|r| r.start_state_sha256 = None);
        let Test::FisherExact { unpaired_because } = Episodes::of(&base, &cand).test(|r| r.task_index == 1) else { panic!() };
        assert!(unpaired_because.contains("no starting-scene digest"), "{unpaired_because}");
    }

    #[test]
    fn family_cells_are_gated_too() {
        use crate::perturb::Family;
        let tmp = tempfile::tempdir().unwrap();
        let fam = |t: usize| Some((if t == 0 { Family::Camera } else { Family::Noise }, None));
        let run = |name: &str, camera: (u32, u32)| {
            crate::report::tests::constructed_family_run(
                &tmp.path().join(name),
                name,
                &[("libero_goal", 0, camera.0, camera.1, 0), ("libero_goal", 1, 20, 10, 0)],
                &fam,
                &[],
            )
        };
        let (mut base, cand) = (run("a", (28, 2)), run("b", (10, 20)));
        let rows = compare(&base, &cand, O);
        assert_eq!(verdict(&rows, "family Camera"), Verdict::Regressed);
        assert_eq!(verdict(&rows, "family Noise"), Verdict::Unchanged);
        assert_eq!(verdict(&rows, "libero_goal / family Camera"), Verdict::Regressed);
        let mut leaky = run("c", (28, 2));
        leaky.manifest.config.upstream_prompts = true;
        assert!(differences(&base, &leaky).join("\n").contains("LIBERO-Plus prompts"));
        // Noise episodes seeded another way saw other corruptions; runs without noise never differ so.
        let mut reseeded = run("d", (28, 2));
        reseeded.manifest.config.sensor_noise = fomo_core::perturb::sensor::Seeding::FrameStream;
        base.manifest.config.sensor_noise = fomo_core::perturb::sensor::Seeding::BeforeProtocol8;
        let d = differences(&base, &reseeded).join("\n");
        assert!(d.contains("sensor-noise seeding: baseline before_protocol_8, candidate frame_stream"), "{d}");
        let plain = |name: &str| constructed_run(&tmp.path().join(name), name, &[("libero_spatial", 0, 5, 5, 0)]);
        let (p, mut q) = (plain("e"), plain("f"));
        q.manifest.config.sensor_noise = fomo_core::perturb::sensor::Seeding::FrameStream;
        assert!(differences(&p, &q).is_empty(), "no noise episode, nothing the seeding changed");
    }

    #[test]
    fn robot_episodes_started_another_way_are_a_difference() {
        use fomo_core::perturb::liberoplus::RobotStart;
        let tmp = tempfile::tempdir().unwrap();
        let run = |name: &str, start: RobotStart, robot: bool| {
            let mut r = constructed_run(&tmp.path().join(name), name, &[("libero_spatial", 0, 5, 5, 0)]);
            r.manifest.config.robot_start = start;
            if robot {
                r.records.iter_mut().for_each(|e| e.task_name = format!("{}_view_0_0_100_0_0_initstate_250", e.task_name));
            }
            r
        };
        let d = differences(&run("a", RobotStart::VariantJointsBeforeProtocol9, true), &run("b", RobotStart::PublishedLoop, true));
        assert!(d.join("\n").contains("Robot start: baseline variant_joints_before_protocol_9, candidate published_loop"), "{d:?}");
        let same = differences(&run("c", RobotStart::VariantJointsBeforeProtocol9, false), &run("d", RobotStart::PublishedLoop, false));
        assert!(same.is_empty(), "no Robot episode, nothing the start changed: {same:?}");
    }

    #[test]
    fn incomparable_runs_name_every_difference() {
        let tmp = tempfile::tempdir().unwrap();
        let base = constructed_run(&tmp.path().join("a"), "a", &[("libero_spatial", 0, 5, 5, 0)]);
        let mut cand = constructed_run(&tmp.path().join("b"), "b", &[("libero_spatial", 0, 5, 4, 0)]);
        cand.manifest.config.seed = 0;
        // The fixture's run.json predates --reset-schedule: such runs were made with `rebuild`.
        assert_eq!(base.manifest.config.reset_schedule, crate::plan::ResetSchedule::Rebuild);
        cand.manifest.config.reset_schedule = crate::plan::ResetSchedule::Reference;
        let d = differences(&base, &cand).join("\n");
        assert!(d.contains("seed: baseline 7, candidate 0"), "{d}");
        assert!(d.contains("reset schedule (--reset-schedule): baseline rebuild, candidate reference"), "{d}");
        assert!(d.contains("instance sets differ: 1 only in the baseline (libero_spatial/0/9); none only in the candidate"), "{d}");
    }

    #[test]
    fn runs_rendered_by_different_opengl_implementations_are_not_compared_unless_allowed() {
        let tmp = tempfile::tempdir().unwrap();
        let rows = [("libero_spatial", 0, 5, 5, 0)];
        let mut base = constructed_run(&tmp.path().join("a"), "a", &rows);
        let mut cand = constructed_run(&tmp.path().join("b"), "b", &rows);
        assert!(differences(&base, &cand).is_empty(), "runs that recorded no renderer (before it was recorded) compare");
        let gl = |renderer: &str| serde_json::json!({"vendor": "V", "renderer": renderer, "version": "4.5"});
        base.manifest.simulator = serde_json::json!({ "gl": gl("llvmpipe (LLVM 15.0.6, 256 bits)") });
        cand.manifest.simulator = serde_json::json!({ "gl": gl("NVIDIA H100 80GB HBM3/PCIe/SSE2") });
        let d = differences(&base, &cand).join("\n");
        assert!(
            d.contains("renderer (OpenGL vendor / renderer): baseline V / llvmpipe (LLVM 15.0.6, 256 bits), candidate V / NVIDIA H100"),
            "{d}"
        );
        for run in [&base, &cand] {
            crate::manifest::write_json_atomic(&run.dir.join("run.json"), &run.manifest).unwrap();
        }
        let err = super::run(&base.dir, &cand.dir, O).unwrap_err().to_string();
        assert!(err.contains("not comparable") && err.contains("--allow-mixed-renderers"), "{err}");
        assert!(super::run(&base.dir, &cand.dir, Options { allow_mixed_renderers: true, ..O }).is_ok());
        // A run whose workers rendered on two renderers differs from one rendered on either alone.
        cand.manifest.simulator["gl_other"] = serde_json::json!([gl("llvmpipe (LLVM 15.0.6, 256 bits)")]);
        let d = differences(&base, &cand).join("\n");
        assert!(d.contains("candidate V / NVIDIA H100 80GB HBM3/PCIe/SSE2 + V / llvmpipe"), "{d}");
        cand.manifest.simulator = serde_json::json!({ "gl": gl("llvmpipe (LLVM 15.0.6, 256 bits)") });
        assert!(differences(&base, &cand).is_empty());
    }
}
