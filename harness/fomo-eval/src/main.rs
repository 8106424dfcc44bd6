//! fomo-eval: evaluate vision-language-action policies in MuJoCo simulators.

mod cli;
mod demos;
mod doctor;
mod episode;
mod policies;
mod probe;
mod reporter;
mod run;

// The library crates, under the names the modules here use (`crate::plan`, `crate::policy`, ...).
use fomo_core::{catalog, dispatch, image, inputs, journal, manifest, paths, perturb, plan, results, rundir, solvability, suite};
use fomo_fomovla as fomovla;
use fomo_policy as policy;
use fomo_record as record;
use fomo_reports::{compare, history, nightly, report};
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
    let paths = paths::Paths::resolve(cli.python.clone(), cli.suites.clone());
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().expect("tokio runtime");
    let result = rt.block_on(async move {
        match cli.command {
            Command::Run(args) => run_command(args, paths).await,
            Command::Validate(args) => validate_command(args, paths).await,
            Command::Demos { suite, episodes, out, tasks, workers, image_size } => {
                demos_command(&suite, episodes, &out, tasks, workers, image_size, paths).await
            }
            Command::List { what, suite } => list_command(&what, suite.as_deref(), &paths).await.map(|_| ExitCode::SUCCESS),
            Command::Doctor { render_backend } => doctor::run(&paths, &render_backend).await,
            Command::Report { runs, format, labels, out, oracle } => {
                let out = out.unwrap_or_else(|| if runs.len() == 1 { runs[0].join("report") } else { PathBuf::from("report") });
                let files = report::write(&runs, &labels, &format, &out, oracle.as_deref()).map_err(BadInput::from)?;
                for f in files {
                    println!("wrote {}", f.display());
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::Compare { baseline, candidate, alpha, min_effect, json } => {
                let alpha_ok = alpha > 0.0 && alpha < 1.0;
                if !alpha_ok || !(0.0..=1.0).contains(&min_effect) {
                    return Err(BadInput(anyhow::anyhow!("--alpha must be in (0, 1) and --min-effect in [0, 1]")).into());
                }
                let o = compare::Options { alpha, min_effect };
                let rows = compare::run(&baseline, &candidate, o)?;
                print!("{}", compare::render(&rows, o));
                if let Some(path) = json {
                    manifest::write_json_atomic(&path, &rows)?;
                }
                Ok(if rows.iter().any(|r| r.verdict == compare::Verdict::Regressed) { ExitCode::from(1) } else { ExitCode::SUCCESS })
            }
            Command::History { db, suite, register, html } => {
                let mut h = history::History::open(&db)?;
                for dir in &register {
                    let run = report::RunData::load(dir).map_err(BadInput::from)?;
                    h.register(&run)?;
                    println!("registered {}", dir.display());
                }
                print!("{}", h.trend(suite.as_deref())?);
                if let Some(path) = html {
                    std::fs::write(&path, report::html::trend_page(&h.trend_points(suite.as_deref())?))?;
                    println!("wrote {}", path.display());
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::Nightly { plan } => {
                let plan = nightly::Plan::load(&plan).map_err(BadInput::from)?;
                let stamp = manifest::now().replace(':', "-");
                let out = plan.runs_dir.join(format!("{}-{stamp}", plan.name));
                let args = match Cli::try_parse_from(plan.run_args(&out)) {
                    Ok(Cli { command: Command::Run(a), .. }) => a,
                    Ok(_) => unreachable!("the plan builds a run command"),
                    Err(e) => return Err(BadInput(anyhow::anyhow!("the plan does not make a valid run: {e}")).into()),
                };
                let code = run_command(args, paths).await?;
                if code != ExitCode::SUCCESS {
                    return Ok(code);
                }
                nightly::gate(&plan, &out)
            }
            Command::Repair { dir, dry_run } => repair_command(&dir, dry_run),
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
    let catalog = suite::SuiteCatalog::load(&paths.suites_dir).map_err(BadInput::from)?;
    let cli::request::RunRequest { protocol, runtime, history: history_db } = cli::request::RunRequest::from_args(args, &catalog, paths)?;
    let run_dir = runtime.out.clone();
    let exit = run::execute(protocol, runtime).await?;
    if matches!(exit, run::RunExit::Completed | run::RunExit::CompletedWithErrors(_)) {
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

async fn validate_command(mut args: RunArgs, paths: paths::Paths) -> anyhow::Result<ExitCode> {
    if args.policy.as_deref().is_some_and(|p| p != "expert") {
        return Err(
            BadInput(anyhow::anyhow!("validate always runs the expert; use `fomo-eval run --policy ...` for other policies")).into()
        );
    }
    if args.resume.is_none() {
        args.policy = Some("expert".into());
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

async fn demos_command(
    suite: &str,
    episodes: u32,
    out: &std::path::Path,
    tasks: Option<Vec<usize>>,
    workers: u64,
    image_size: [u32; 2],
    paths: paths::Paths,
) -> anyhow::Result<ExitCode> {
    let run_dir = out.join("run");
    let (ep, w) = (episodes.to_string(), workers.to_string());
    let run_str = run_dir.to_string_lossy().into_owned();
    let task_list = tasks.map(|t| t.iter().map(usize::to_string).collect::<Vec<_>>().join(","));
    let mut argv = vec!["fomo-eval", "run"];
    let done = manifest::Manifest::load(&run_dir).is_ok_and(|m| m.status == "completed") && out.join("demos.json").exists();
    if done {
        // Merged files are complete and their parts are gone: nothing to record again.
        println!("{} already holds a completed recording (see {}); nothing to do", out.display(), out.join("demos.json").display());
        return Ok(ExitCode::SUCCESS);
    }
    if run_dir.join("run.json").exists() {
        // Same --out again: continue the recording (its stored configuration wins).
        argv.extend(["--resume", run_str.as_str(), "--workers", &w]);
    } else {
        argv.extend([suite, "--policy", "expert", "--trials", &ep, "--workers", &w, "--out", run_str.as_str()]);
        if let Some(t) = &task_list {
            argv.extend(["--tasks", t.as_str()]);
        }
    }
    let mut args = match Cli::try_parse_from(argv) {
        Ok(Cli { command: Command::Run(a), .. }) => a,
        Ok(_) => unreachable!("a run command"),
        Err(e) => return Err(BadInput(anyhow::anyhow!("{e}")).into()),
    };
    let dir = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let cfg = demos::DemosConfig { dir, image_size };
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
    let probe_args = |spec: String, requests: u64, batch: u64, device, dtype| probe::ProbeArgs {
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
                connect_timeout: std::time::Duration::from_secs_f64(connect_timeout.max(0.001)),
                request_timeout: std::time::Duration::from_secs_f64(request_timeout.max(0.001)),
                ..probe_args(spec, requests, batch, device, dtype)
            };
            probe::run(&args)
        }
        PolicyCommand::InitDemo { dir, seed } => {
            fomovla::demo::init_demo(&dir, seed).map_err(BadInput::from)?;
            println!("wrote a demo FoMoVLA checkpoint (random weights) to {}", dir.display());
            println!("try: fomo-eval run libero-spatial --policy fomovla:{} --tasks 0 --trials 1", dir.display());
            Ok(())
        }
        PolicyCommand::Info { dir, config } => fomovla::info::run(dir.as_deref(), config.as_deref()).map_err(|e| BadInput(e).into()),
        PolicyCommand::Bench { target, batch, calls, warmup, device, dtype, visuals, stages } => {
            if batch.is_empty() || batch.contains(&0) {
                return Err(BadInput(anyhow::anyhow!("--batch takes positive sizes, e.g. 1,2,4,8")).into());
            }
            let spec = match target {
                t if t.contains(':') => t,
                t if t.ends_with(".json") => format!("fomovla-random:{t}"),
                t => format!("fomovla:{t}"),
            };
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
            return Err(BadInput(anyhow::anyhow!("{} is being written by another fomo-eval (pid {pid})", dir.display())).into())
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

async fn list_command(what: &str, suite: Option<&str>, paths: &paths::Paths) -> anyhow::Result<()> {
    let catalog = suite::SuiteCatalog::load(&paths.suites_dir).map_err(BadInput::from)?;
    match (what, suite) {
        ("suites", _) => {
            for def in catalog.suites.values() {
                let budgets: Vec<String> = def.members.iter().map(|m| format!("{} ({} steps)", m.suite, m.max_steps)).collect();
                println!("{:<16} {}\n{:<16} {}", def.name, def.description, "", budgets.join(", "));
            }
        }
        ("tasks", Some(name)) => {
            let def = catalog.get(name).map_err(BadInput::from)?;
            for m in &def.members {
                println!("{}:", m.suite);
                let mut tasks = crate::worker::catalog::suite_tasks(paths, m.benchmark, &m.suite).await?.tasks;
                if let Some(spec) = &def.perturbations {
                    tasks = perturb::native::expand(&m.suite, &tasks, spec, def.defaults.seed);
                }
                for t in tasks {
                    let family = t.family.map(|f| format!("[{}] ", f.label())).unwrap_or_default();
                    let missing = if t.missing_assets.is_empty() { String::new() } else { "  UNAVAILABLE: assets missing".into() };
                    println!("  {:>2}  {family}{}  ({} init states){missing}", t.index, t.instruction, t.n_init_states);
                }
            }
        }
        _ => return Err(BadInput(anyhow::anyhow!("`list tasks` needs a SUITE")).into()),
    }
    Ok(())
}
