//! fomo-eval: evaluate vision-language-action policies in MuJoCo simulators.

mod cli;
mod demos;
mod doctor;
mod episode;
mod policies;
mod probe;
mod reporter;
mod run;
mod slurm;
#[cfg(feature = "native")]
mod train_command;

// The library crates, under the names the modules here use (`crate::plan`, `crate::policy`, ...).
use fomo_core::{
    catalog, dispatch, image, inputs, journal, manifest, paths, perturb, plan, results, rundir, sequential, shard, solvability, suite,
};
#[cfg(feature = "native")]
use fomo_fomovla as fomovla;
use fomo_policy as policy;
use fomo_recording as recording;
use fomo_reports::{compare, history, nightly, report, view};
use fomo_worker as worker;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

use cli::{Cli, Command, PolicyCommand, RunArgs};

pub const GIT_REVISION: &str = env!("FOMO_GIT_REVISION");

pub use fomo_core::{BadInput, VERSION};

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => e.exit(), // --help, --version
        Err(e) => {
            eprintln!("{}", cli::one_line(&e));
            return ExitCode::from(2);
        }
    };
    if let Command::Completions { shell } = cli.command {
        // Needs no simulator, policy or runtime: written straight from the argument definitions.
        let script = cli::completion_script(shell);
        // Written in one go: a reader that stops early (`| head`) closes the pipe, which is no error.
        let _ = std::io::Write::write_all(&mut std::io::stdout(), &script);
        return ExitCode::SUCCESS;
    }
    let paths = paths::Paths::resolve(cli.python.clone(), cli.suites.clone());
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().expect("tokio runtime");
    let result = rt.block_on(async move {
        match cli.command {
            Command::Run(args) => run_command(args, paths).await,
            Command::Validate(args) => validate_command(args, paths).await,
            Command::Demos { suite, episodes, out, tasks, workers, image_size, scenes, scene_seed } => {
                let seed = scene_seed.or((scenes == fomo_core::outputs::Scenes::Drawn).then_some(DRAWN_SCENE_SEED));
                demos_command(&suite, episodes, &out, tasks, workers, (image_size, scenes, seed), paths).await
            }
            Command::List { what, suite, json } => list_command(&what, suite.as_deref(), json, &paths).await.map(|_| ExitCode::SUCCESS),
            Command::Doctor { render_backend } => doctor::run(&paths, render_backend).await,
            Command::Report { runs, format, labels, out, oracle } => {
                refuse_repeated_runs(&runs)?;
                let out = out.unwrap_or_else(|| if runs.len() == 1 { runs[0].join("report") } else { PathBuf::from("report") });
                let files = report::write(&runs, &labels, &format, &out, oracle.as_deref()).map_err(BadInput::from)?;
                for f in files {
                    println!("wrote {}", f.display());
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::View { runs, labels, out, serve, port } => {
                refuse_repeated_runs(&runs)?;
                let out = out.unwrap_or_else(|| if runs.len() == 1 { runs[0].join("view") } else { PathBuf::from("view") });
                let page = view::write(&runs, &labels, &out).map_err(BadInput::from)?;
                println!("wrote {}", page.display());
                if serve {
                    let root = view::common_root(&[&runs[..], &[out]].concat())?;
                    view::serve(&root, &page, port, |url| println!("serving {} on {url} (Ctrl-C stops)", root.display()))?;
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::Compare { baseline, candidate, alpha, min_effect, allow_mixed_renderers, json } => {
                let alpha_ok = alpha > 0.0 && alpha < 1.0;
                if !alpha_ok || !(0.0..=1.0).contains(&min_effect) {
                    return Err(BadInput(anyhow::anyhow!("--alpha must be in (0, 1) and --min-effect in [0, 1]")).into());
                }
                refuse_repeated_runs(&[baseline.clone(), candidate.clone()])?;
                let o = compare::Options { alpha, min_effect, allow_mixed_renderers };
                let rows = compare::run(&baseline, &candidate, o)?;
                print!("{}", compare::render(&rows, o));
                if let Some(path) = json {
                    manifest::write_json_atomic(&path, &rows)?;
                }
                Ok(if rows.iter().any(|r| r.verdict == compare::Verdict::Regressed) { ExitCode::from(1) } else { ExitCode::SUCCESS })
            }
            Command::History { db, suite, register, html, json } => {
                // Every directory read before the database is opened (or created): a bad one changes nothing.
                let runs = register.iter().map(|dir| report::RunData::load(dir).map_err(BadInput::from)).collect::<Result<Vec<_>, _>>()?;
                let mut h = history::History::open(&db).map_err(BadInput::from)?;
                // With --json, stdout holds the JSON alone.
                let say = |line: String| if json { eprintln!("{line}") } else { println!("{line}") };
                for (run, dir) in runs.iter().zip(&register) {
                    h.register(run)?;
                    say(format!("registered {}", dir.display()));
                }
                if json {
                    println!("{}", serde_json::to_string_pretty(&h.trend_points(suite.as_deref())?)?);
                } else {
                    print!("{}", h.trend(suite.as_deref())?);
                }
                if let Some(path) = html {
                    std::fs::write(&path, report::html::trend_page(&h.trend_points(suite.as_deref())?))?;
                    say(format!("wrote {}", path.display()));
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::Nightly { job } => {
                let job = nightly::Job::load(&job).map_err(BadInput::from)?;
                let stamp = manifest::now().replace(':', "-");
                let out = job.runs_dir.join(format!("{}-{stamp}", job.name));
                let mut args = RunArgs::for_nightly(&job, &out)?;
                args.until_decided = job.until_decided(&out)?;
                let code = run_command(args, paths).await?;
                if code != ExitCode::SUCCESS {
                    return Ok(code);
                }
                nightly::gate(&job, &out)
            }
            Command::Repair { dir, dry_run } => repair_command(&dir, dry_run),
            Command::Merge { dirs, out, allow_missing, expect_shards, history } => {
                merge_command(&dirs, &out, allow_missing, expect_shards.map(|n| n as usize), history)
            }
            Command::Status { dir } => {
                let expected = slurm::Submission::load(&dir).map(|s| s.shards);
                let status = fomo_core::status::read(&dir, expected)?;
                if let Some(s) = slurm::Submission::load(&dir) {
                    let jobs: Vec<String> = [s.array_job, s.merge_job].into_iter().flatten().collect();
                    println!("submitted {} as Slurm job(s) {} (squeue -j {})", s.submitted_at, jobs.join(", "), jobs.join(","));
                }
                print!("{}", fomo_core::status::render(&status, std::time::SystemTime::now()));
                Ok(if status.done() { ExitCode::SUCCESS } else { ExitCode::from(1) })
            }
            Command::Slurm(args) => {
                let suite_dir = suite::SuiteDir::load(&paths.suites_dir).map_err(BadInput::from)?;
                let argv: Vec<String> = std::env::args().collect();
                slurm::submit(*args, &argv, &suite_dir, paths)
            }
            Command::Completions { .. } => unreachable!("answered before the runtime starts"),
            Command::Policy(cmd) => tokio::task::spawn_blocking(move || policy_command(cmd)).await?.map(|_| ExitCode::SUCCESS),
        }
    });
    rt.shutdown_timeout(std::time::Duration::from_secs(2));
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<BadInput>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

async fn run_command(args: RunArgs, paths: paths::Paths) -> anyhow::Result<ExitCode> {
    let suite_dir = suite::SuiteDir::load(&paths.suites_dir).map_err(BadInput::from)?;
    let cli::request::RunRequest { protocol, runtime, history: history_db } = cli::request::RunRequest::from_args(args, &suite_dir, paths)?;
    let run_dir = runtime.out.clone();
    // A shard is a part of a run: `merge` registers the whole (and SQLite on a cluster's shared
    // file system, written by many shards at once, is unsafe).
    let register = protocol.shard.is_none();
    let exit = run::execute(protocol, runtime).await?;
    if register && matches!(exit, run::RunExit::Completed | run::RunExit::CompletedWithErrors(_)) {
        // The history is a convenience: failing to write it never fails the run.
        let registered = report::RunData::load(&run_dir).and_then(|r| history::History::open(&history_db)?.register(&r));
        if let Err(e) = registered {
            eprintln!("warning: could not register the run in {}: {e:#}", history_db.display());
        }
    }
    Ok(match exit {
        run::RunExit::Completed => ExitCode::SUCCESS,
        run::RunExit::CompletedWithErrors(n) => {
            eprintln!("{n} episode(s) ended in an error and are not counted in the rates");
            ExitCode::from(3)
        }
        run::RunExit::Interrupted => ExitCode::from(130),
    })
}

/// `report` and `compare` of one run directory twice (under any spelling) is a mistake: a
/// comparison with itself shows no difference by construction.
fn refuse_repeated_runs(runs: &[PathBuf]) -> anyhow::Result<()> {
    let mut seen: Vec<(PathBuf, &PathBuf)> = Vec::new();
    for r in runs {
        let Ok(real) = std::fs::canonicalize(r) else { continue };
        if let Some((_, first)) = seen.iter().find(|(p, _)| *p == real) {
            return Err(BadInput(anyhow::anyhow!(
                "{} is given twice ({} and {}): give each run directory once",
                real.display(),
                first.display(),
                r.display()
            ))
            .into());
        }
        seen.push((real, r));
    }
    Ok(())
}

fn merge_command(
    inputs: &[PathBuf],
    out: &std::path::Path,
    allow_missing: bool,
    expect: Option<usize>,
    history_db: Option<PathBuf>,
) -> anyhow::Result<ExitCode> {
    let dirs = match fomo_core::merge::find_runs(inputs) {
        Ok(d) => d,
        Err(e) if expect.is_some() && inputs.iter().all(|d| d.is_dir()) => {
            // Nothing wrote a shard yet (every array task cancelled or failed before starting).
            eprintln!("{e}");
            eprintln!("missing: every shard (0..{}): none has written a run directory", expect.unwrap_or(1) - 1);
            if let Some(script) = inputs.first().and_then(|d| slurm::array_script_near(d)) {
                eprintln!("run them: sbatch --array=0-{} {}", expect.unwrap_or(1) - 1, script.display());
            }
            return Ok(ExitCode::from(1));
        }
        Err(e) => return Err(e.into()),
    };
    let report = fomo_core::merge::merge(&dirs, out, allow_missing, expect)?;
    let m = &report.merged;
    let finished = m.planned_episodes - m.missing_episodes.len();
    if !m.missing_shards.is_empty() || !m.missing_episodes.is_empty() {
        let list = |v: &[usize]| v.iter().map(usize::to_string).collect::<Vec<_>>().join(",");
        if !m.missing_shards.is_empty() {
            eprintln!("missing shards (no run directory): {}", list(&m.missing_shards));
        }
        let shown: Vec<&str> = m.missing_episodes.iter().take(8).map(String::as_str).collect();
        let more = if m.missing_episodes.len() > shown.len() { ", ..." } else { "" };
        eprintln!("missing episodes: {} of {} planned ({}{more})", m.missing_episodes.len(), m.planned_episodes, shown.join(", "));
        match inputs.first().and_then(|d| slurm::array_script_near(d)) {
            Some(script) => eprintln!("run them: sbatch --array={} {}", list(&report.to_rerun), script.display()),
            None => eprintln!(
                "run them: the shards' `fomo-eval run ... --shard I/{}` again (with --resume DIR where one started), shards {}",
                m.shard_count,
                list(&report.to_rerun)
            ),
        }
        if !report.written {
            eprintln!("nothing written; merge what there is with --allow-missing (marked incomplete)");
            return Ok(ExitCode::from(1));
        }
    }
    let run = report::RunData::load(out)?;
    print!("{}", results::render_table(&run.results));
    println!(
        "merged {} shard(s): {finished} of {} planned episodes{} -> {}",
        m.shards.len(),
        m.planned_episodes,
        if m.complete { "" } else { " (INCOMPLETE)" },
        out.display()
    );
    if m.complete && run.manifest.status == manifest::RunStatus::Completed {
        let db = history_db.unwrap_or_else(|| out.parent().unwrap_or(std::path::Path::new(".")).join("history.sqlite"));
        if let Err(e) = history::History::open(&db).and_then(|mut h| h.register(&run)) {
            eprintln!("warning: could not register the run in {}: {e:#}", db.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

async fn validate_command(mut args: RunArgs, paths: paths::Paths) -> anyhow::Result<ExitCode> {
    if args.policy.as_ref().is_some_and(|p| !p.is_expert()) {
        return Err(
            BadInput(anyhow::anyhow!("validate always runs the expert; use `fomo-eval run --policy ...` for other policies")).into()
        );
    }
    if args.resume.is_none() {
        args.policy = Some(policies::PolicyRef::expert());
        if args.out.is_none() {
            let name = args.suite.clone().unwrap_or_default();
            args.out = Some(PathBuf::from("runs").join(format!("{name}-validate-{}", manifest::now().replace(':', "-"))));
        }
    }
    let dir = args.resume.clone().or_else(|| args.out.clone()).expect("set above");
    let exit = run_command(args, paths).await?;
    let run = report::RunData::load(&dir)?;
    if run.manifest.policy.name != "expert" {
        return Err(
            BadInput(anyhow::anyhow!("{} is not a validate run (its policy is {})", dir.display(), run.manifest.policy.name)).into()
        );
    }
    let table = solvability::from_records(&run.records);
    solvability::write(&dir, &table, &run.manifest.config.suite.name)?;
    let o = &table.overall;
    println!(
        "expert ceiling: {}/{} solved ({:.1}%), {} unsupported, {} without a grasp; table: {}",
        o.solved,
        o.attempted,
        100.0 * o.ceiling,
        o.unsupported,
        o.no_grasp,
        dir.join("solvability.md").display()
    );
    Ok(exit)
}

/// `demos --scenes drawn` without `--scene-seed`: an env seed no suite evaluates with.
const DRAWN_SCENE_SEED: u64 = 1000;

/// `recording`: the camera size, which scenes, and the env seed (None: the suite's).
async fn demos_command(
    suite: &str,
    episodes: u32,
    out: &std::path::Path,
    tasks: Option<Vec<usize>>,
    workers: u64,
    (image_size, scenes, seed): ([u32; 2], fomo_core::outputs::Scenes, Option<u64>),
    paths: paths::Paths,
) -> anyhow::Result<ExitCode> {
    let run_dir = out.join("run");
    let done =
        manifest::Manifest::load(&run_dir).is_ok_and(|m| m.status == manifest::RunStatus::Completed) && out.join("demos.json").exists();
    if done {
        // Merged files are complete and their parts are gone: nothing to record again.
        println!("{} already holds a completed recording (see {}); nothing to do", out.display(), out.join("demos.json").display());
        return Ok(ExitCode::SUCCESS);
    }
    let mut args = RunArgs::defaults();
    args.workers = Some(workers);
    if run_dir.join("run.json").exists() {
        // Same --out again: continue the recording (its stored configuration wins).
        args.resume = Some(run_dir.clone());
    } else {
        args.suite = Some(suite.to_string());
        args.policy = Some(policies::PolicyRef::expert());
        args.trials = Some(episodes);
        args.tasks = tasks;
        args.seed = seed;
        args.out = Some(run_dir.clone());
    }
    let dir = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let cfg = demos::DemosConfig { dir, image_size, scenes };
    args.demos = Some(cfg.clone());
    let python = paths.clone();
    let exit = run_command(args, paths).await?;
    let run = report::RunData::load(&run_dir)?;
    solvability::write(&run_dir, &solvability::from_records(&run.records), &run.manifest.config.suite.name)?;
    let list = demos::finish(&python, &cfg, &run.records).await?;
    for t in &list {
        println!(
            "{} task {}: {}/{} saved{}",
            t.suite,
            t.task_index,
            t.saved,
            t.attempted,
            t.file.as_ref().map_or(String::new(), |f| format!(" -> {} ({} samples)", f.display(), t.samples))
        );
    }
    let (saved, attempted): (u64, u64) = list.iter().fold((0, 0), |(s, a), t| (s + t.saved, a + t.attempted));
    println!("{saved} of {attempted} expert episodes saved as demonstrations; index: {}", cfg.dir.join("demos.json").display());
    Ok(exit)
}

fn policy_command(cmd: PolicyCommand) -> anyhow::Result<()> {
    let probe_args = |spec: policies::PolicyRef, requests: u64, batch: u64, device, dtype| probe::ProbeArgs {
        spec,
        requests: requests as usize,
        batch: batch as usize,
        options_config: None,
        connect_timeout: std::time::Duration::from_secs(10),
        request_timeout: std::time::Duration::from_secs(60),
        device,
        dtype,
        log_stages: false,
    };
    match cmd {
        PolicyCommand::Probe { spec, requests, batch, policy_config, connect_timeout, request_timeout, device, dtype } => {
            let args = probe::ProbeArgs {
                options_config: policy_config,
                connect_timeout: cli::seconds("--connect-timeout", connect_timeout)?,
                request_timeout: cli::seconds("--request-timeout", request_timeout)?,
                ..probe_args(spec, requests, batch, device, dtype)
            };
            probe::run(&args)
        }
        #[cfg(feature = "native")]
        PolicyCommand::InitDemo { dir, seed } => {
            fomovla::demo::init_demo(&dir, seed).map_err(BadInput::from)?;
            println!("wrote a demo FoMoVLA checkpoint (random weights) to {}", dir.display());
            println!("try: fomo-eval run libero-spatial --policy fomovla:{} --tasks 0 --trials 1", dir.display());
            Ok(())
        }
        #[cfg(feature = "native")]
        PolicyCommand::Train {
            data,
            init,
            out,
            steps,
            batch,
            lr,
            warmup,
            weight_decay,
            clip_grad_norm,
            seed,
            save_every,
            resume,
            no_rotate,
            foresight,
            foresight_momentum,
            device,
        } => {
            let options = fomovla::train::TrainOptions {
                steps,
                batch: batch as usize,
                warmup,
                optimizer: fomovla::train::optim::AdamWConfig { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay },
                clip_grad_norm,
                seed,
                rotate_180: !no_rotate,
                foresight: foresight.map(|weight| fomovla::train::ForesightOptions { weight, momentum: foresight_momentum }),
            };
            train_command::run(&data, &init, &out, options, save_every, resume, device)
        }
        #[cfg(feature = "native")]
        PolicyCommand::Info { dir, config } => fomovla::info::run(dir.as_deref(), config.as_deref()).map_err(|e| BadInput(e).into()),
        #[cfg(not(feature = "native"))]
        PolicyCommand::InitDemo { .. } | PolicyCommand::Train { .. } | PolicyCommand::Info { .. } => {
            Err(BadInput(policies::without_native("policy init-demo, train and info")).into())
        }
        PolicyCommand::Bench { target, batch, calls, warmup, device, dtype, visuals, stages } => {
            if batch.is_empty() || batch.contains(&0) {
                return Err(BadInput(anyhow::anyhow!("--batch takes positive sizes, e.g. 1,2,4,8")).into());
            }
            let spec = match target {
                t if t.contains(':') => t,
                t if t.ends_with(".json") => format!("fomovla-random:{t}"),
                t => format!("fomovla:{t}"),
            };
            let spec = spec.parse().map_err(BadInput::from)?;
            probe::bench(&probe_args(spec, calls, 1, device, dtype), &batch, warmup as usize, visuals, stages)
        }
    }
}

fn repair_command(dir: &std::path::Path, dry_run: bool) -> anyhow::Result<ExitCode> {
    let journal = dir.join("episodes.jsonl");
    if !journal.is_file() {
        return Err(BadInput(anyhow::anyhow!("{} has no journal (episodes.jsonl)", dir.display())).into());
    }
    // A writer like a run: never while one runs.
    let _lock = match (!dry_run).then(|| rundir::RunLock::acquire(dir)).transpose() {
        Ok(lock) => lock,
        Err(rundir::LockError::Held { pid }) => {
            return Err(BadInput(anyhow::anyhow!("{} is being written by {}", dir.display(), rundir::LockError::holder(pid))).into())
        }
        Err(rundir::LockError::Io(e)) => return Err(anyhow::anyhow!("cannot lock {}: {e}", dir.display())),
    };
    let r = journal::repair(&journal, dry_run)?;
    let verb = if dry_run { "would move" } else { "moved" };
    for (line, bytes) in &r.moved {
        println!("{verb} line {line} ({bytes} bytes) to {}", r.side_file.display());
    }
    println!("{}: {} readable record(s) kept, {} line(s) {verb} aside", journal.display(), r.kept, r.moved.len());
    Ok(ExitCode::SUCCESS)
}

/// A missing asset's path split at the worker's `site-packages/`: (the install folder, the path
/// from the package's own folder on), so that `list tasks` shows `liberoplus/assets/...` instead of
/// the same long prefix on every line. Reasons that are not such paths come back whole.
fn in_package(reason: &str) -> (Option<&str>, &str) {
    const SITE: &str = "/site-packages/";
    match reason.find(SITE) {
        Some(i) if reason.starts_with('/') => (Some(&reason[..i + SITE.len() - 1]), &reason[i + SITE.len()..]),
        _ => (None, reason),
    }
}

async fn list_command(what: &str, suite: Option<&str>, json: bool, paths: &paths::Paths) -> anyhow::Result<()> {
    let suite_dir = suite::SuiteDir::load(&paths.suites_dir).map_err(BadInput::from)?;
    match (what, suite) {
        ("suites", _) if json => {
            let defs: Vec<&suite::SuiteDef> = suite_dir.suites.values().collect();
            println!("{}", serde_json::to_string_pretty(&defs)?);
        }
        ("suites", _) => {
            for def in suite_dir.suites.values() {
                let budgets: Vec<String> = def.members.iter().map(|m| format!("{} ({} steps)", m.suite, m.max_steps)).collect();
                println!("{:<16} {}\n{:<16} {}", def.name, def.description, "", budgets.join(", "));
            }
        }
        ("tasks", Some(name)) => {
            let def = suite_dir.get(name).map_err(BadInput::from)?;
            let mut members = Vec::new();
            for m in &def.members {
                let mut tasks = crate::worker::catalog::suite_tasks(paths, m.benchmark, &m.suite).await?.tasks;
                if let Some(spec) = &def.perturbations {
                    tasks = perturb::native::expand(&m.suite, &tasks, spec, def.defaults.seed);
                }
                if json {
                    let tasks: Vec<serde_json::Value> = tasks
                        .iter()
                        .map(|t| {
                            let mut v = serde_json::to_value(t).expect("a task entry is plain data");
                            v["available"] = t.missing_assets.is_empty().into();
                            v
                        })
                        .collect();
                    members.push(serde_json::json!({"suite": m.suite, "benchmark": m.benchmark, "max_steps": m.max_steps, "tasks": tasks}));
                    continue;
                }
                println!("{}:", m.suite);
                if let Some(root) = tasks.iter().flat_map(|t| t.missing_assets.first()).find_map(|a| in_package(a).0) {
                    println!("  (missing assets are named inside their package's folder under {root})");
                }
                for t in tasks {
                    // LIBERO-PRO: the package folder says what the dimension changed for this task.
                    let family = match (&t.family, &t.perturbation) {
                        (Some(f), Some(perturb::Perturbation::Liberopro(p))) => format!("[{} {}] ", f.label(), p.folder),
                        (Some(f), _) => format!("[{}] ", f.label()),
                        (None, _) => String::new(),
                    };
                    // The first reason: a missing asset's path inside its package (the install
                    // folder was said once above) or what is wrong with the files.
                    let missing = match t.missing_assets.as_slice() {
                        [] => String::new(),
                        [one] => format!("  UNAVAILABLE: {}", in_package(one).1),
                        [first, rest @ ..] => format!("  UNAVAILABLE: {} (+{} more)", in_package(first).1, rest.len()),
                    };
                    // A LIBERO-Plus instance is told apart by its name (the perturbation's parameters
                    // are in it); its instruction is the base task's, shared by hundreds.
                    let what = match &t.perturbation {
                        Some(perturb::Perturbation::Liberoplus(_)) => format!("{}: {}", t.name, t.instruction),
                        _ => t.instruction.clone(),
                    };
                    println!("  {:>2}  {family}{what}  ({} init states){missing}", t.index, t.n_init_states);
                }
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({"suite": def.name, "members": members}))?);
            }
        }
        _ => return Err(BadInput(anyhow::anyhow!("`list tasks` needs a SUITE")).into()),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::in_package;

    #[test]
    fn a_missing_asset_is_named_inside_its_package() {
        let path = "/work/.venv/lib/python3.11/site-packages/liberoplus/liberoplus/assets/textures/x.png";
        assert_eq!(in_package(path), (Some("/work/.venv/lib/python3.11/site-packages"), "liberoplus/liberoplus/assets/textures/x.png"));
        assert_eq!(
            in_package("problem class Foo (not registered by liberoplus)"),
            (None, "problem class Foo (not registered by liberoplus)")
        );
    }
}
