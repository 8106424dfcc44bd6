//! `fomo-eval nightly JOB.toml`: run a fixed evaluation (the nightly job), register it in the run history,
//! compare it with the last accepted run of the same suite, write the comparison report, accept the
//! run when no cell regressed, and exit with the gate's code (docs/nightly.md).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use serde::Deserialize;

use fomo_core::sequential::{Decision, Design, UntilDecided};

use crate::compare::{self, Options, Verdict};
use crate::history::History;
use crate::report::{self, Format, RunData};
use crate::BadInput;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    pub suite: String,
    pub policy: String,
    #[serde(default)]
    pub tasks: Option<Vec<usize>>,
    #[serde(default)]
    pub trials: Option<u32>,
    #[serde(default)]
    pub seed: Option<u64>,
    #[serde(default)]
    pub max_steps: Option<u32>,
    #[serde(default = "one")]
    pub workers: u64,
    #[serde(default)]
    pub device: Option<fomo_core::compute::Device>,
    #[serde(default)]
    pub dtype: Option<fomo_core::compute::Dtype>,
    #[serde(default)]
    pub policy_config: Option<PathBuf>,
    /// Where each night's run directory goes (`NAME-YYYY-MM-DDTHH-MM-SSZ`).
    #[serde(default = "runs_dir")]
    pub runs_dir: PathBuf,
    /// The run history [default: RUNS_DIR/history.sqlite].
    #[serde(default)]
    pub history: Option<PathBuf>,
    #[serde(default = "nightly")]
    pub name: String,
    #[serde(default = "alpha")]
    pub alpha: f64,
    #[serde(default)]
    pub min_effect: f64,
    /// Stop the run as soon as a sequential check against the accepted baseline has decided
    /// (fomo_core::sequential); needs min_effect > 0. The looks spend alpha/2, the fixed-sample
    /// gate of a run no look decided the other half.
    #[serde(default)]
    pub until_decided: bool,
    /// With until_decided: the chance of stopping with "no regression" when every task dropped
    /// by min_effect.
    #[serde(default = "beta")]
    pub beta: f64,
    /// With until_decided: how many times the check looks (after each round of trials).
    #[serde(default = "looks")]
    pub looks: u32,
    /// Accept a run as the baseline even when the job has too few episodes for any drop of
    /// min_effect to reach significance (the gate would be blind; exit 4 otherwise).
    #[serde(default)]
    pub accept_underpowered: bool,
}

fn one() -> u64 {
    1
}
fn runs_dir() -> PathBuf {
    PathBuf::from("runs/nightly")
}
fn nightly() -> String {
    "nightly".into()
}
fn alpha() -> f64 {
    0.05
}
fn beta() -> f64 {
    0.1
}
fn looks() -> u32 {
    5
}

impl Job {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| {
            format!("cannot read the job file {} (the checkout's nightly/ holds examples; docs/nightly.md)", path.display())
        })?;
        let job: Job = toml::from_str(&text).with_context(|| format!("{} is not a nightly job file", path.display()))?;
        let alpha_ok = job.alpha > 0.0 && job.alpha < 1.0;
        if !alpha_ok || !(0.0..=1.0).contains(&job.min_effect) {
            anyhow::bail!("{}: alpha must be in (0, 1) and min_effect in [0, 1]", path.display());
        }
        // The ranges `fomo-eval run` checks on its flags (the run is built from these fields).
        let bad = [
            ("trials", job.trials == Some(0), "at least 1"),
            ("max_steps", job.max_steps == Some(0), "at least 1"),
            ("workers", !(1..=256).contains(&job.workers), "1 to 256"),
            ("seed", job.seed.is_some_and(|s| s > u64::from(u32::MAX)), "at most 4294967295"),
        ];
        if let Some((key, _, range)) = bad.iter().find(|(_, is_bad, _)| *is_bad) {
            anyhow::bail!("{}: {key} must be {range}", path.display());
        }
        if job.until_decided {
            job.design().check().map_err(|e| anyhow!("{}: until_decided: {e}", path.display()))?;
            if !(1..=100).contains(&job.looks) {
                anyhow::bail!("{}: looks must be 1 to 100", path.display());
            }
        }
        Ok(job)
    }

    /// The sequential check's design: half of alpha for the looks (docs/reports.md).
    pub fn design(&self) -> Design {
        Design { alpha: self.alpha / 2.0, beta: self.beta, min_effect: self.min_effect }
    }

    /// The alpha of the fixed-sample gate: the other half when the looks spent one.
    fn gate_alpha(&self) -> f64 {
        if self.until_decided {
            self.alpha / 2.0
        } else {
            self.alpha
        }
    }

    /// With until_decided and an accepted baseline of the suite in the history: what the run is
    /// asked to check (None: a full run; the first run of a history is the first baseline).
    pub fn until_decided(&self, out: &Path) -> Result<Option<UntilDecided>> {
        if !self.until_decided {
            return Ok(None);
        }
        let history = History::open(&self.history_db())?;
        Ok(history.last_accepted(&self.suite, out)?.map(|baseline| UntilDecided { baseline, design: self.design(), looks: self.looks }))
    }

    fn history_db(&self) -> PathBuf {
        self.history.clone().unwrap_or_else(|| self.runs_dir.join("history.sqlite"))
    }
}

/// The exit code of a gate that cannot see the effect it is configured for.
pub const BLIND: u8 = 4;

/// Whether `n` paired episodes can show a drop of `min_effect` at all: in the most favourable
/// case every one of its ceil(min_effect * n) lost pairs is discordant the one way, and McNemar's
/// exact p must still get below alpha (min_effect 0: any drop, so the largest, every pair lost).
/// A job that fails this passes every night whatever happens.
pub fn can_detect(n: u64, alpha: f64, min_effect: f64) -> bool {
    let effect = if min_effect > 0.0 { min_effect } else { 1.0 };
    let lost = ((effect * n as f64).ceil() as u64).clamp(1, n.max(1));
    n > 0 && fomo_core::stats::mcnemar_exact(lost, 0) < alpha
}

/// A run the gate would accept, unless the job cannot detect its effect: then it is not
/// accepted (exit 4) unless the job says `accept_underpowered = true`.
fn accept(job: &Job, history: &mut History, run: &RunData, what: &str) -> Result<ExitCode> {
    let n = run.results.overall.n;
    if !can_detect(n, job.gate_alpha(), job.min_effect) {
        let why = format!(
            "UNDERPOWERED: with {n} evaluated episodes no drop of {:.1} points can reach p < {} (McNemar, every lost pair one way)",
            100.0 * job.min_effect,
            job.gate_alpha()
        );
        if !job.accept_underpowered {
            println!("{why}; this run is not accepted as the baseline: run more trials or tasks, or set accept_underpowered = true");
            return Ok(ExitCode::from(BLIND));
        }
        println!("{why}; accepted anyway (accept_underpowered = true)");
    }
    history.accept(&run.dir)?;
    println!("{what}");
    Ok(ExitCode::SUCCESS)
}

/// After the night's run finished: register, compare with the last accepted run, report, accept.
pub fn gate(job: &Job, run_dir: &Path) -> Result<ExitCode> {
    let db = job.history_db();
    let mut history = History::open(&db)?;
    let candidate = RunData::load(run_dir)?;
    history.register(&candidate)?;
    let Some(baseline_dir) = history.last_accepted(&candidate.manifest.config.suite.name, run_dir)? else {
        report::write(
            &[run_dir.to_path_buf()],
            std::slice::from_ref(&job.name),
            &[Format::Markdown, Format::Html, Format::Csv],
            &run_dir.join("report"),
            None,
        )?;
        let first =
            format!("no accepted {} run in {} yet: this run is the first baseline", candidate.manifest.config.suite.name, db.display());
        return accept(job, &mut history, &candidate, &first);
    };
    let mut baseline = RunData::load(&baseline_dir).with_context(|| format!("the accepted baseline {}", baseline_dir.display()))?;
    if candidate.manifest.sequential.as_ref().is_some_and(|c| c.episodes_saved > 0) {
        // Compared on the episodes both ran: the rest of the baseline has no partner.
        let ran: std::collections::BTreeSet<String> = candidate.records.iter().map(|r| r.key()).collect();
        baseline = baseline.only(|r| ran.contains(&r.key()));
    }
    let diffs = compare::differences(&baseline, &candidate);
    if !diffs.is_empty() {
        return Err(BadInput(anyhow!(
            "tonight's run cannot be compared with the accepted baseline {}:\n  {}\n(a changed job needs a new baseline: accept this run with a new history file)",
            baseline_dir.display(),
            diffs.join("\n  ")
        ))
        .into());
    }
    let o = Options { alpha: job.gate_alpha(), min_effect: job.min_effect, allow_mixed_renderers: false };
    let rows = compare::compare(&baseline, &candidate, o);
    print!("{}", compare::render(&rows, o));
    crate::manifest::write_json_atomic(&run_dir.join("comparison.json"), &rows)?;
    let labels = [
        format!("baseline ({})", baseline_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()),
        job.name.clone(),
    ];
    report::write(
        &[baseline_dir.clone(), run_dir.to_path_buf()],
        &labels,
        &[Format::Markdown, Format::Html, Format::Latex, Format::Csv],
        &run_dir.join("report"),
        None,
    )?;
    std::fs::write(
        run_dir.join("report/trend.html"),
        report::html::trend_page(&history.trend_points(Some(&candidate.manifest.config.suite.name))?),
    )?;
    if let Some(check) = candidate.manifest.sequential.as_ref().filter(|c| c.decision.is_some()) {
        let how = format!(
            "the sequential check decided after {} of {} look(s), {} of {} episodes ({} not run)",
            check.looks, check.planned_looks, check.episodes_run, check.episodes_planned, check.episodes_saved
        );
        return Ok(match check.decision {
            Some(Decision::Regressed) => {
                println!("REGRESSED against {}: {how}; this run is not accepted", baseline_dir.display());
                ExitCode::from(1)
            }
            _ if check.episodes_saved > 0 => {
                // A run stopped early would leave most of the next night's episodes unpaired.
                println!(
                    "no regression against {}: {how}; the baseline stays (a run stopped early does not become one)",
                    baseline_dir.display()
                );
                ExitCode::SUCCESS
            }
            _ => accept(
                job,
                &mut history,
                &candidate,
                &format!("no regression against {}: {how}; this run is the new accepted baseline", baseline_dir.display()),
            )?,
        });
    }
    if rows.iter().any(|r| r.verdict == Verdict::Regressed) {
        println!("REGRESSED against {}; this run is not accepted", baseline_dir.display());
        Ok(ExitCode::from(1))
    } else {
        accept(
            job,
            &mut history,
            &candidate,
            &format!("no regression against {}; this run is the new accepted baseline", baseline_dir.display()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::constructed_run;

    fn job(dir: &Path) -> Job {
        toml::from_str(&format!("suite = \"libero-spatial\"\npolicy = \"zero\"\nruns_dir = \"{}\"\n", dir.display())).unwrap()
    }

    #[test]
    fn the_gate_accepts_the_first_run_then_rejects_a_regression_and_keeps_the_baseline() {
        let tmp = tempfile::tempdir().unwrap();
        let p = job(tmp.path());
        let first = tmp.path().join("n1");
        constructed_run(&first, "zero", &[("libero_spatial", 0, 45, 5, 0)]);
        assert_eq!(gate(&p, &first).unwrap(), ExitCode::SUCCESS);
        assert!(first.join("report/report.md").exists());

        let worse = tmp.path().join("n2");
        constructed_run(&worse, "zero", &[("libero_spatial", 0, 30, 20, 0)]);
        assert_eq!(gate(&p, &worse).unwrap(), ExitCode::from(1));
        assert!(
            worse.join("comparison.json").exists() && worse.join("report/table.tex").exists() && worse.join("report/trend.html").exists()
        );

        let fine = tmp.path().join("n3");
        constructed_run(&fine, "zero", &[("libero_spatial", 0, 44, 6, 0)]);
        assert_eq!(gate(&p, &fine).unwrap(), ExitCode::SUCCESS, "compared with n1, not with the rejected n2");
        let h = History::open(&tmp.path().join("history.sqlite")).unwrap();
        let accepted: Vec<bool> = h.trend_points(None).unwrap().iter().map(|p| p.accepted).collect();
        assert_eq!(accepted, vec![true, false, true]);
    }

    /// A run its sequential check decided: run.json says how (as `run` writes it).
    fn decided(dir: &Path, decision: Decision, saved: usize) {
        let path = dir.join("run.json");
        let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let evidence = fomo_core::sequential::Bets::new(0.1).evidence();
        let check = fomo_core::sequential::Check {
            baseline: "n1".into(),
            design: Design { alpha: 0.025, beta: 0.1, min_effect: 0.1 },
            decision: Some(decision),
            looks: 2,
            planned_looks: 5,
            episodes_run: 50,
            episodes_planned: 50 + saved,
            episodes_saved: saved,
            evidence,
        };
        m["sequential"] = serde_json::to_value(check).unwrap();
        m["status"] = "decided".into();
        std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
    }

    #[test]
    fn the_gate_follows_a_decided_check_and_keeps_a_full_baseline() {
        let tmp = tempfile::tempdir().unwrap();
        let p = Job { until_decided: true, min_effect: 0.1, accept_underpowered: true, ..job(tmp.path()) };
        let first = tmp.path().join("n1");
        constructed_run(&first, "zero", &[("libero_spatial", 0, 45, 5, 0)]);
        assert_eq!(gate(&p, &first).unwrap(), ExitCode::SUCCESS);
        // Decided "regressed": exit 1 even though its episodes alone would not gate.
        let worse = tmp.path().join("n2");
        constructed_run(&worse, "zero", &[("libero_spatial", 0, 45, 5, 0)]);
        decided(&worse, Decision::Regressed, 0);
        assert_eq!(gate(&p, &worse).unwrap(), ExitCode::from(1));
        // Decided "no regression" early: passes, and the baseline stays the full run.
        let early = tmp.path().join("n3");
        constructed_run(&early, "zero", &[("libero_spatial", 0, 40, 5, 0)]);
        decided(&early, Decision::NoRegression, 5);
        assert_eq!(gate(&p, &early).unwrap(), ExitCode::SUCCESS);
        let h = History::open(&tmp.path().join("history.sqlite")).unwrap();
        assert_eq!(h.last_accepted("libero-spatial", tmp.path()).unwrap(), Some(std::path::absolute(&first).unwrap()));
        // What the next night's run is asked to check: pair with that baseline, half of alpha.
        let asked = p.until_decided(&tmp.path().join("n4")).unwrap().unwrap();
        assert_eq!((asked.baseline, asked.design.alpha, asked.looks), (std::path::absolute(&first).unwrap(), 0.025, 5));
        assert!(job(tmp.path()).until_decided(&tmp.path().join("n4")).unwrap().is_none(), "not asked for");
    }

    /// The job files that ship in nightly/ (README and docs/nightly.md run them) load.
    #[test]
    fn the_shipped_job_files_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../nightly");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let job = Job::load(&entry.path()).unwrap_or_else(|e| panic!("{e:#}"));
            assert!(job.policy.starts_with("fomovla:checkpoints/"), "{}", job.policy);
            n += 1;
        }
        assert!(n >= 2, "{n} job files in {}", dir.display());
    }

    #[test]
    fn a_job_too_small_to_see_its_effect_is_not_accepted_unless_asked() {
        // 2 * 0.5^5 = 0.0625 and 2 * 0.5^6 = 0.03125: six lost pairs reach 0.05, five do not.
        assert!(!can_detect(50, 0.05, 0.1) && can_detect(60, 0.05, 0.1));
        assert!(!can_detect(5, 0.05, 0.0) && can_detect(6, 0.05, 0.0) && !can_detect(0, 0.05, 0.0));
        let tmp = tempfile::tempdir().unwrap();
        let small = tmp.path().join("n1");
        constructed_run(&small, "zero", &[("libero_spatial", 0, 2, 1, 0)]);
        let p = Job { min_effect: 0.1, ..job(tmp.path()) };
        assert_eq!(gate(&p, &small).unwrap(), ExitCode::from(BLIND));
        let h = History::open(&tmp.path().join("history.sqlite")).unwrap();
        assert_eq!(h.last_accepted("libero-spatial", tmp.path()).unwrap(), None, "not the baseline");
        let p = Job { accept_underpowered: true, ..p };
        assert_eq!(gate(&p, &small).unwrap(), ExitCode::SUCCESS);
        let h = History::open(&tmp.path().join("history.sqlite")).unwrap();
        assert!(h.last_accepted("libero-spatial", tmp.path()).unwrap().is_some());
    }

    #[test]
    fn jobs_reject_unknown_keys_and_values_out_of_range() {
        assert!(toml::from_str::<Job>("suite = \"x\"\npolicy = \"zero\"\ntrails = 3\n").is_err());
        let tmp = tempfile::tempdir().unwrap();
        let load = |extra: &str| {
            let path = tmp.path().join("job.toml");
            std::fs::write(&path, format!("suite = \"libero-goal\"\npolicy = \"zero\"\n{extra}")).unwrap();
            Job::load(&path).map_err(|e| e.to_string())
        };
        assert!(load("trials = 3\n").is_ok());
        assert!(load("trials = 0\n").unwrap_err().ends_with("trials must be at least 1"));
        assert!(load("workers = 300\n").unwrap_err().ends_with("workers must be 1 to 256"));
        assert!(load("seed = 5000000000\n").unwrap_err().ends_with("seed must be at most 4294967295"));
        let no_effect = load("until_decided = true\n").unwrap_err();
        assert!(no_effect.contains("until_decided: min_effect (0) must be in (0, 1]"), "{no_effect}");
        assert!(load("until_decided = true\nmin_effect = 0.1\nbeta = 1.5\n").unwrap_err().contains("must be in (0, 1)"));
        assert!(load("until_decided = true\nmin_effect = 0.1\nlooks = 0\n").unwrap_err().ends_with("looks must be 1 to 100"));
        assert!(load("until_decided = true\nmin_effect = 0.1\n").is_ok());
    }
}
