//! `fomo-eval nightly JOB.toml`: run a fixed evaluation (the nightly job), register it in the run history,
//! compare it with the last accepted run of the same suite, write the comparison report, accept the
//! run when no cell regressed, and exit with the gate's code (docs/nightly.md).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use serde::Deserialize;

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
    pub device: Option<String>,
    #[serde(default)]
    pub dtype: Option<String>,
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

impl Job {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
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
        Ok(job)
    }
}

/// After the night's run finished: register, compare with the last accepted run, report, accept.
pub fn gate(job: &Job, run_dir: &Path) -> Result<ExitCode> {
    let db = job.history.clone().unwrap_or_else(|| job.runs_dir.join("history.sqlite"));
    let mut history = History::open(&db)?;
    let candidate = RunData::load(run_dir)?;
    history.register(&candidate)?;
    let Some(baseline_dir) = history.last_accepted(&candidate.manifest.config.suite.name, run_dir)? else {
        history.accept(run_dir)?;
        report::write(
            &[run_dir.to_path_buf()],
            std::slice::from_ref(&job.name),
            &[Format::Markdown, Format::Html, Format::Csv],
            &run_dir.join("report"),
            None,
        )?;
        println!("no accepted {} run in {} yet: this run is the first baseline", candidate.manifest.config.suite.name, db.display());
        return Ok(ExitCode::SUCCESS);
    };
    let baseline = RunData::load(&baseline_dir).with_context(|| format!("the accepted baseline {}", baseline_dir.display()))?;
    let diffs = compare::differences(&baseline, &candidate);
    if !diffs.is_empty() {
        return Err(BadInput(anyhow!(
            "tonight's run cannot be compared with the accepted baseline {}:\n  {}\n(a changed job needs a new baseline: accept this run with a new history file)",
            baseline_dir.display(),
            diffs.join("\n  ")
        ))
        .into());
    }
    let o = Options { alpha: job.alpha, min_effect: job.min_effect, allow_mixed_renderers: false };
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
    if rows.iter().any(|r| r.verdict == Verdict::Regressed) {
        println!("REGRESSED against {}; this run is not accepted", baseline_dir.display());
        Ok(ExitCode::from(1))
    } else {
        history.accept(run_dir)?;
        println!("no regression against {}; this run is the new accepted baseline", baseline_dir.display());
        Ok(ExitCode::SUCCESS)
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
    }
}
