//! `fomo-eval slurm`: a run as a Slurm job array, one array task per shard (`run --shard I/N`),
//! and a merge job that runs after every shard has ended (`afterany`), whatever their exit.
//!
//! The array task runs the user's own `run` arguments, verbatim, plus `--shard $SLURM_ARRAY_TASK_ID/N`
//! and `--out OUT/shards/ID` (`--resume` when that folder already holds a run, so a requeued or
//! resubmitted shard continues). Slurm is asked to signal the batch script before the time limit;
//! the script passes the signal on, and the run stops with its journal intact (exit 130). The
//! scripts are written to OUT/slurm/ so a user can read, edit and resubmit them (docs/scale-out.md).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::cli::SlurmArgs;
use crate::BadInput;

/// The flags of `slurm` that `run` does not take, and whether each takes a value.
const OWN_FLAGS: &[(&str, bool)] = &[
    ("--shards", true),
    ("--partition", true),
    ("--time", true),
    ("--cpus-per-task", true),
    ("--mem", true),
    ("--gres", true),
    ("--account", true),
    ("--qos", true),
    ("--max-parallel", true),
    ("--sbatch-arg", true),
    ("--out", true),
    ("--dry-run", false),
];

/// OUT/slurm/submission.json: what was submitted (read by `status` and by people).
#[derive(Debug, Serialize, Deserialize)]
pub struct Submission {
    pub shards: usize,
    pub array_job: Option<String>,
    pub merge_job: Option<String>,
    pub submitted_at: String,
    pub command: Vec<String>,
}

impl Submission {
    pub const FILE: &'static str = "slurm/submission.json";

    pub fn load(out: &Path) -> Option<Self> {
        serde_json::from_str(&std::fs::read_to_string(out.join(Self::FILE)).ok()?).ok()
    }
}

/// `argv` (the whole command line) as the arguments of `run`: everything after `slurm` except the
/// flags only `slurm` takes; options given before the subcommand (`--python`, `--suites`) lead.
pub fn run_arguments(argv: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    let mut i = 1;
    while i < argv.len() && argv[i] != "slurm" {
        out.push(argv[i].clone());
        i += 1;
    }
    out.push("run".into());
    i += 1;
    while i < argv.len() {
        let a = &argv[i];
        let own = OWN_FLAGS.iter().find(|(f, _)| a == f || a.starts_with(&format!("{f}=")));
        match own {
            Some((f, true)) if a == f => i += 2,
            Some(_) => i += 1,
            None => {
                out.push(a.clone());
                i += 1;
            }
        }
    }
    out
}

/// A word for bash, single-quoted unless it is plainly safe.
fn quote(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

struct Scripts {
    array: String,
    merge: String,
}

fn scripts(args: &SlurmArgs, run_args: &[String], exe: &Path, out: &Path, cwd: &Path) -> Scripts {
    let n = args.shards;
    let q = |p: &Path| quote(&p.display().to_string());
    let line = |name: &str, v: &Option<String>| v.as_ref().map_or(String::new(), |v| format!("#SBATCH --{name}={v}\n"));
    // Where and on whose account: both jobs. What a shard needs: the array only.
    let shared: String =
        [("partition", &args.partition), ("account", &args.account), ("qos", &args.qos)].iter().map(|(n, v)| line(n, v)).collect();
    let mut head = shared.clone();
    head.extend([("time", &args.time), ("mem", &args.mem), ("gres", &args.gres)].iter().map(|(n, v)| line(n, v)));
    head.extend(args.sbatch_args.iter().map(|a| format!("#SBATCH {a}\n")));
    let workers = if args.run.workers.is_some() { String::new() } else { " --workers \"${SLURM_CPUS_PER_TASK:-1}\"".into() };
    let command: Vec<String> = std::iter::once(q(exe)).chain(run_args.iter().map(|a| quote(a))).collect();
    let logs = out.join("slurm").join("logs");
    let array = format!(
        "#!/bin/bash\n\
         # Written by `fomo-eval slurm` (fomo-eval {version}): one array task per shard of the plan.\n\
         # Resubmit shards I and J: sbatch --array=I,J {script}\n\
         #SBATCH --job-name=fomo-eval-shards\n\
         #SBATCH --output={logs}/shard-%a-job-%A.out\n\
         #SBATCH --open-mode=append\n\
         #SBATCH --chdir={cwd}\n\
         #SBATCH --cpus-per-task={cpus}\n\
         #SBATCH --requeue\n\
         #SBATCH --signal=B:TERM@120\n\
         {head}\
         set -u\n\
         shard=\"${{SLURM_ARRAY_TASK_ID:?submit this script with sbatch --array}}\"\n\
         dir={shards}/\"$shard\"\n\
         # A shard that already started (requeued, resubmitted) continues its journal.\n\
         if [ -f \"$dir/run.json\" ]; then where=(--resume \"$dir\"); else where=(--out \"$dir\"); fi\n\
         {command} --shard \"$shard/{n}\" \"${{where[@]}}\"{workers} &\n\
         child=$!\n\
         # Slurm signals this script before the time limit (--signal=B:TERM@120): the run is told to\n\
         # stop, keeps every finished episode and exits 130; resubmitting the shard continues it.\n\
         trap 'stopping=1; kill -TERM \"$child\" 2>/dev/null' TERM INT\n\
         wait \"$child\"; code=$?\n\
         if [ -n \"${{stopping:-}}\" ]; then wait \"$child\"; code=$?; fi\n\
         exit \"$code\"\n",
        version = crate::VERSION,
        script = out.join("slurm").join("array.sbatch").display(),
        logs = logs.display(),
        cwd = cwd.display(),
        cpus = args.cpus_per_task,
        shards = q(&out.join("shards")),
        command = command.join(" "),
    );
    let merge = format!(
        "#!/bin/bash\n\
         # Written by `fomo-eval slurm`: merges the shards once every array task has ended.\n\
         #SBATCH --job-name=fomo-eval-merge\n\
         #SBATCH --output={logs}/merge-job-%j.out\n\
         #SBATCH --chdir={cwd}\n\
         #SBATCH --cpus-per-task=1\n\
         {shared}\
         {exe} merge {shards} --expect-shards {n} --out {merged}\n",
        logs = logs.display(),
        cwd = cwd.display(),
        exe = q(exe),
        shards = q(&out.join("shards")),
        merged = q(&out.join("merged")),
    );
    Scripts { array, merge }
}

/// The values that become `#SBATCH` lines: one line each (a newline in one would add a shell line
/// to the script), and `--time` in one of Slurm's formats.
fn check_sbatch_values(args: &SlurmArgs) -> Result<(), anyhow::Error> {
    let named = [
        ("--partition", &args.partition),
        ("--account", &args.account),
        ("--qos", &args.qos),
        ("--time", &args.time),
        ("--mem", &args.mem),
        ("--gres", &args.gres),
    ];
    let values = named
        .iter()
        .filter_map(|(n, v)| v.as_deref().map(|v| (*n, v)))
        .chain(args.sbatch_args.iter().map(|v| ("--sbatch-arg", v.as_str())));
    for (name, v) in values {
        if let Some(c) = v.chars().find(|c| c.is_control()) {
            bail!("{name} {v:?} holds a control character ({c:?}); each value becomes one #SBATCH line");
        }
    }
    if let Some(t) = &args.time {
        if !is_slurm_time(t) {
            bail!("--time {t:?} is not a Slurm time limit: MINUTES, MM:SS, HH:MM:SS, D-HH, D-HH:MM, D-HH:MM:SS or UNLIMITED");
        }
    }
    Ok(())
}

/// Slurm's `--time` formats (sbatch(1)).
fn is_slurm_time(t: &str) -> bool {
    let digits = |s: &str| !s.is_empty() && s.len() <= 6 && s.chars().all(|c| c.is_ascii_digit());
    let colons = |s: &str, most: usize| {
        let parts: Vec<&str> = s.split(':').collect();
        parts.len() <= most && parts.iter().all(|p| digits(p))
    };
    if matches!(t, "UNLIMITED" | "INFINITE" | "unlimited" | "infinite") {
        return true;
    }
    match t.split_once('-') {
        Some((days, rest)) => digits(days) && colons(rest, 3),
        None => colons(t, 3),
    }
}

/// Runs `sbatch --parsable ARGS` and returns the job id it printed.
fn sbatch(args: &[String]) -> Result<String> {
    let output = std::process::Command::new("sbatch").arg("--parsable").args(args).output().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            anyhow::Error::new(BadInput(anyhow!("sbatch is not on PATH: run this on a Slurm login node, or use --dry-run")))
        } else {
            anyhow!("cannot run sbatch: {e}")
        }
    })?;
    if !output.status.success() {
        bail!("sbatch {} failed: {}", args.join(" "), String::from_utf8_lossy(&output.stderr).trim());
    }
    let text = String::from_utf8_lossy(&output.stdout);
    // --parsable prints `JOBID` or `JOBID;CLUSTER`.
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() {
        bail!("sbatch printed no job id");
    }
    Ok(id)
}

pub fn submit(args: SlurmArgs, argv: &[String], suite_dir: &crate::suite::SuiteDir, paths: crate::paths::Paths) -> Result<ExitCode> {
    if args.run.resume.is_some() || args.run.shard.is_some() {
        bail!(BadInput(anyhow!(
            "`fomo-eval slurm` sets --shard and --resume itself; to continue, resubmit shards with `sbatch --array=I OUT/slurm/array.sbatch`"
        )));
    }
    let Some(out) = args.run.out.clone() else {
        bail!(BadInput(anyhow!("`fomo-eval slurm` needs --out DIR (on a file system every node sees)")));
    };
    let out = std::path::absolute(&out).unwrap_or(out);
    if out.join("slurm").exists() || out.join("shards").exists() {
        bail!(BadInput(anyhow!(
            "{} already holds a submission; watch it with `fomo-eval status {}`, resubmit shards with `sbatch --array=I {}`, or choose another --out",
            out.display(),
            out.display(),
            out.join("slurm/array.sbatch").display()
        )));
    }
    check_sbatch_values(&args).map_err(BadInput)?;
    let n = args.shards as usize;
    // The arguments are checked as the first shard will read them, before anything is submitted.
    let mut first_shard = clone_run_args(argv)?;
    first_shard.shard = Some(fomo_core::shard::Shard { index: 0, count: n });
    first_shard.out = Some(out.join("shards").join("0"));
    crate::cli::request::RunRequest::from_args(first_shard, suite_dir, paths)?;

    let exe = std::env::current_exe().context("cannot find the fomo-eval executable")?;
    let cwd = std::env::current_dir()?;
    let run_args = run_arguments(argv);
    let s = scripts(&args, &run_args, &exe, &out, &cwd);
    let range = match args.max_parallel {
        Some(k) => format!("0-{}%{k}", n - 1),
        None => format!("0-{}", n - 1),
    };
    let (array_path, merge_path) = (out.join("slurm").join("array.sbatch"), out.join("slurm").join("merge.sbatch"));
    if args.dry_run {
        print!("# {}\n{}\n# {}\n{}\n", array_path.display(), s.array, merge_path.display(), s.merge);
        println!("would run:\n  sbatch --parsable --array={range} {}", array_path.display());
        println!("  sbatch --parsable --dependency=afterany:ARRAY_JOB {}", merge_path.display());
        return Ok(ExitCode::SUCCESS);
    }
    std::fs::create_dir_all(out.join("slurm").join("logs"))?;
    std::fs::create_dir_all(out.join("shards"))?;
    std::fs::write(&array_path, &s.array)?;
    std::fs::write(&merge_path, &s.merge)?;
    let array_job = match sbatch(&[format!("--array={range}"), array_path.display().to_string()]) {
        Ok(id) => id,
        Err(e) => {
            // Nothing was submitted: the folders written for it go, so the same command can be
            // run again (they would otherwise read as a submission).
            let _ = std::fs::remove_dir_all(out.join("slurm"));
            let _ = std::fs::remove_dir(out.join("shards"));
            return Err(e);
        }
    };
    let mut submission = Submission {
        shards: n,
        array_job: Some(array_job.clone()),
        merge_job: None,
        submitted_at: crate::manifest::now(),
        command: argv.to_vec(),
    };
    crate::manifest::write_json_atomic(&out.join(Submission::FILE), &submission)?;
    let merge_job = sbatch(&[format!("--dependency=afterany:{array_job}"), merge_path.display().to_string()])?;
    submission.merge_job = Some(merge_job.clone());
    crate::manifest::write_json_atomic(&out.join(Submission::FILE), &submission)?;
    println!("submitted: shards as job {array_job} (array {range}), merge as job {merge_job} (after every shard has ended)");
    println!("  watch:     fomo-eval status {}   (or: squeue -j {array_job},{merge_job})", out.display());
    println!("  logs:      {}", out.join("slurm/logs").display());
    println!("  merge:     fomo-eval merge {} --out {}", out.join("shards").display(), out.join("merged").display());
    println!("  resubmit:  sbatch --array=I,J {}   (shards continue where they stopped)", array_path.display());
    Ok(ExitCode::SUCCESS)
}

/// The `run` arguments of this command line, parsed as `run` parses them.
fn clone_run_args(argv: &[String]) -> Result<crate::cli::RunArgs> {
    use clap::Parser;
    let mut run = vec!["fomo-eval".to_string()];
    run.extend(run_arguments(argv));
    match crate::cli::Cli::try_parse_from(&run) {
        Ok(crate::cli::Cli { command: crate::cli::Command::Run(a), .. }) => Ok(a),
        Ok(_) => unreachable!("run_arguments builds a run command"),
        Err(e) => bail!(BadInput(anyhow!("{}", crate::cli::one_line(&e)))),
    }
}

/// Where a shard folder's submission scripts are, if it was submitted by `fomo-eval slurm`.
pub fn array_script_near(dir: &Path) -> Option<PathBuf> {
    dir.ancestors().take(3).map(|d| d.join("slurm").join("array.sbatch")).find(|p| p.is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_newline_in_a_value_that_becomes_an_sbatch_line_is_refused() {
        use clap::Parser;
        let parse = |extra: &[&str]| {
            let argv = [&["fomo-eval", "slurm", "libero-goal", "--shards", "2", "--out", "/tmp/x"], extra].concat();
            match crate::cli::Cli::try_parse_from(argv).unwrap().command {
                crate::cli::Command::Slurm(a) => a,
                _ => unreachable!(),
            }
        };
        for extra in [["--sbatch-arg", "x\necho INJECTED"], ["--partition", "cpu\necho INJECTED"], ["--time", "forever"]] {
            let e = check_sbatch_values(&parse(&extra)).expect_err(extra[1]);
            assert!(format!("{e}").starts_with(extra[0]), "{e}");
        }
        assert!(check_sbatch_values(&parse(&["--time", "04:00:00", "--partition", "cpu", "--sbatch-arg=--exclusive"])).is_ok());
    }

    #[test]
    fn slurm_time_limits_in_slurms_formats_only() {
        for ok in ["30", "30:00", "04:00:00", "2-12", "2-12:30", "2-12:30:00", "UNLIMITED"] {
            assert!(is_slurm_time(ok), "{ok}");
        }
        for bad in ["forever", "", "1:2:3:4", "2-", "-3", "4h", "1e9", "04:00:00\necho x"] {
            assert!(!is_slurm_time(bad), "{bad}");
        }
    }

    fn argv(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn run_arguments_are_the_users_own_without_the_slurm_flags() {
        let a = argv(
            "fomo-eval --python /p slurm libero-goal --tasks 0,1 --shards 3 --partition=cpu --out runs/x --trials 2 \
             --sbatch-arg --exclusive --sbatch-arg=--nice=5 --dry-run --max-parallel 2 --policy random:3",
        );
        assert_eq!(run_arguments(&a), argv("--python /p run libero-goal --tasks 0,1 --trials 2 --policy random:3"));
    }

    #[test]
    fn words_are_quoted_for_bash_only_when_needed() {
        assert_eq!(quote("random:3"), "random:3");
        assert_eq!(quote("/a b/c"), "'/a b/c'");
        assert_eq!(quote("it's"), r"'it'\''s'");
        assert_eq!(quote(""), "''");
        assert_eq!(quote("$HOME"), "'$HOME'");
    }
}
