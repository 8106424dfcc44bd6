//! fomo-eval: evaluate vision-language-action policies in MuJoCo simulators.

mod catalog;
mod compare;
mod demos;
mod dispatch;
mod doctor;
mod episode;
mod history;
mod image;
mod journal;
mod manifest;
mod nightly;
mod paths;
mod perturb;
mod plan;
mod policy;
mod probe;
mod progress;
mod record;
mod report;
mod results;
mod rng;
mod run;
mod solvability;
mod stats;
mod suite;
mod worker;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
pub const GIT_REVISION: &str = env!("FOMO_GIT_REVISION");

/// An error caused by what the user asked for (exit code 2), as opposed to a failure while running.
#[derive(Debug, thiserror::Error)]
#[error("{0:#}")]
pub struct BadInput(pub anyhow::Error);

impl From<anyhow::Error> for BadInput {
    fn from(e: anyhow::Error) -> Self {
        BadInput(e)
    }
}

const EXIT_CODES: &str = "\
Exit codes:
  0    run completed, every episode evaluated
  1    the run failed (worker could not start, I/O error, ...)
  2    bad input: unknown suite/task/policy, bad flag value, non-empty --out without --resume
  3    run completed but some episodes ended in an error (see episodes.jsonl `error`)
  130  interrupted (Ctrl-C / SIGTERM); finished episodes are kept, continue with --resume";

#[derive(Parser)]
#[command(name = "fomo-eval", version, about = "Evaluate VLA policies in simulation with the official protocols", after_help = EXIT_CODES)]
struct Cli {
    /// Python interpreter of the simulator worker environment [default: the one `make setup` built]
    #[arg(long, global = true, env = "FOMO_EVAL_PYTHON")]
    python: Option<PathBuf>,
    /// Directory of suite definitions [default: suites/ of the checkout]
    #[arg(long, global = true, env = "FOMO_EVAL_SUITES")]
    suites: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate a policy on a suite and write a run directory
    #[command(after_help = "Examples:\n  fomo-eval run libero-goal --policy random:0 --trials 2 --workers 2\n  \
        fomo-eval run libero --tasks 0,3 --max-steps 50 --out runs/smoke\n  \
        fomo-eval run --resume runs/smoke\n\n\
        The run directory holds run.json (config, versions, deviations), episodes.jsonl (one line per\n\
        finished episode, appended as it finishes), results.json (rates with Wilson 95% intervals)\n\
        and workers/*.log (each worker's stdout and stderr).")]
    Run(RunArgs),
    /// Run the privileged scripted expert on a suite: the solvability table (ceiling per task and
    /// family, failures by phase, unsolved instances) in RUN/solvability.{json,md}
    #[command(after_help = "Takes the options of `run` (the policy is always the expert; cameras are off unless --record asks\n\
        for frames). See docs/expert.md.\n\nExamples:\n  fomo-eval validate libero-object --trials 5 --workers 2\n  \
        fomo-eval validate libero-plus --sample 70 --workers 2\n  fomo-eval report runs/my-policy --oracle runs/libero-object-validate\n\n\
        Exit codes: as for `run` (0 done, 2 bad input, 3 some episodes ended in an error, 130 interrupted).")]
    Validate(RunArgs),
    /// Record successful expert rollouts as demonstrations in LIBERO's HDF5 layout
    /// (OUT/SUITE/TASK_demo.hdf5, readable by robomimic / LIBERO's training code)
    #[command(after_help = "Each task's first N init states are attempted by the privileged expert; the episodes it solves are\n\
        saved, in init-state order, as data/demo_0, demo_1, ... with the cameras agentview and robot0_eye_in_hand\n\
        (as rendered, OpenGL origin, like LIBERO's datasets), actions, states, rewards, dones and proprioception.\n\
        OUT/demos.json lists per task: attempted, saved, the init states saved, the file. The run itself is\n\
        OUT/run (journal, results, solvability table); an interrupted recording continues where it stopped\n\
        when run again with the same --out. See docs/expert.md.\n\n\
        Example:\n  fomo-eval demos libero-object --episodes 10 --workers 2 --out datasets/libero-object-expert")]
    Demos {
        /// Suite to record (see `fomo-eval list suites`)
        suite: String,
        /// Init states attempted per task (trial k uses init state k)
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=50))]
        episodes: u32,
        /// Dataset directory; run again with the same directory to continue an interrupted recording
        #[arg(long)]
        out: PathBuf,
        /// Comma-separated task indices within each member suite [default: all]
        #[arg(long, value_delimiter = ',')]
        tasks: Option<Vec<usize>>,
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
        workers: u64,
        /// Camera image size, HxW (LIBERO's datasets: 128x128)
        #[arg(long, default_value = "128x128", value_parser = parse_size)]
        image_size: [u32; 2],
    },
    /// List suites, or the tasks of a suite
    List {
        #[arg(value_parser = ["suites", "tasks"])]
        what: String,
        /// The suite whose tasks to list
        suite: Option<String>,
    },
    /// Write tables and pages from run directories: Markdown, self-contained HTML, LaTeX (booktabs,
    /// one row per run), CSV. Several runs make a comparison.
    #[command(after_help = "Examples:\n  fomo-eval report runs/main-20261214 --out reports/main\n  \
        fomo-eval report runs/a runs/b --labels baseline,candidate --format latex,md")]
    Report {
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Comma-separated: md, html, latex, csv
        #[arg(long, value_delimiter = ',', default_value = "md,html,latex,csv")]
        format: Vec<report::Format>,
        /// Method names for the tables, one per run [default: the policy specs]
        #[arg(long, value_delimiter = ',')]
        labels: Vec<String>,
        /// Output directory [default: RUN/report for one run, ./report for several]
        #[arg(long)]
        out: Option<PathBuf>,
        /// A `fomo-eval validate` run of the same suite: adds the expert's ceiling as a column and
        /// flags the instances it could not solve
        #[arg(long, value_name = "VALIDATE_RUN")]
        oracle: Option<PathBuf>,
    },
    /// Regression gate: compare a candidate run with a baseline run of the same protocol and
    /// instances, per task and suite, with Fisher's exact test
    #[command(after_help = "Verdicts per cell: REGRESSED / IMPROVED (p < alpha and |change| >= min effect),
        UNDERPOWERED (too few episodes for any outcome to reach p < alpha), UNCHANGED.

        Exit codes:\n  0  no cell regressed\n  1  at least one cell regressed\n  2  bad input: unreadable runs, or runs that are not comparable (each difference is named)")]
    Compare {
        baseline: PathBuf,
        candidate: PathBuf,
        #[arg(long, default_value_t = 0.05)]
        alpha: f64,
        /// Smallest change in success rate (0..1) that counts as a regression or improvement
        #[arg(long, default_value_t = 0.0)]
        min_effect: f64,
        /// Also write the comparison as JSON
        #[arg(long, value_name = "FILE")]
        json: Option<PathBuf>,
    },
    /// The run history (an embedded SQLite database): trends per suite across registered runs
    #[command(after_help = "Every completed `fomo-eval run` registers itself in the history next to its run directory\n\
        (RUN_PARENT/history.sqlite) unless --history / FOMO_EVAL_HISTORY names another.\n\nExamples:\n  \
        fomo-eval history --db runs/history.sqlite --suite libero-spatial\n  fomo-eval history --db runs/history.sqlite --register runs/old-run")]
    History {
        #[arg(long, env = "FOMO_EVAL_HISTORY", default_value = history::DEFAULT_DB)]
        db: PathBuf,
        #[arg(long)]
        suite: Option<String>,
        /// Register (or re-register) these run directories first
        #[arg(long, num_args = 1..)]
        register: Vec<PathBuf>,
        /// Also plot the trend into a self-contained HTML page
        #[arg(long, value_name = "FILE")]
        html: Option<PathBuf>,
    },
    /// Run a fixed plan, compare with the last accepted run, write the report, exit with the gate's code
    #[command(after_help = "See docs/nightly.md for the plan format, a cron line and a CI job.\n\n\
        Exit codes:\n  0    no regression (the run becomes the accepted baseline; the first run always does)\n  \
        1    a cell regressed (the run is kept but not accepted)\n  2    bad plan, or tonight's run is not comparable with the baseline\n  \
        3    some episodes ended in an error\n  130  interrupted")]
    Nightly { plan: PathBuf },
    /// Work with policies directly (no simulator)
    #[command(subcommand)]
    Policy(PolicyCommand),
    /// Check the Python environment, simulator import, assets and rendering; print the fix for each failure
    Doctor {
        #[arg(long, default_value = "egl", value_parser = ["egl", "osmesa"])]
        render_backend: String,
    },
}

#[derive(Subcommand)]
enum PolicyCommand {
    /// Connect to a policy (e.g. a policy server) and time requests with synthetic LIBERO observations
    #[command(after_help = "Example:\n  fomo-eval policy probe openpi+ws://127.0.0.1:8000 --requests 100")]
    Probe {
        /// Policy spec, as for `run --policy`
        spec: String,
        #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..))]
        requests: u64,
        /// Observations per request (connections for openpi)
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
        batch: u64,
        #[arg(long, value_name = "TOML")]
        policy_config: Option<PathBuf>,
        #[arg(long, default_value_t = 10.0)]
        connect_timeout: f64,
        #[arg(long, default_value_t = 60.0)]
        request_timeout: f64,
        /// Device of an in-process model: cpu | cuda | cuda:N | auto
        #[arg(long)]
        device: Option<String>,
        /// Compute dtype of an in-process model's VLM: f32 | bf16 | f16
        #[arg(long)]
        dtype: Option<String>,
    },
    /// Write a tiny FoMoVLA checkpoint with deterministic RANDOM weights (real format, real inference
    /// path, meaningless actions) for trying the harness without a trained model
    #[command(
        name = "init-demo",
        after_help = "Example:\n  fomo-eval policy init-demo runs/demo-fomovla\n  \
        fomo-eval run libero-spatial --policy fomovla:runs/demo-fomovla --trials 1"
    )]
    InitDemo {
        dir: PathBuf,
        /// Seed of the random weights
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Describe a FoMoVLA / StarVLA-GR00T checkpoint without loading it: config, layout, parameters
    /// per module (checkpoint vs config), dtypes, optional training-only heads
    #[command(after_help = "Examples:\n  fomo-eval policy info runs/demo-fomovla\n  \
        fomo-eval policy info --config harness/presets/fomovla/paper.json   # paper size, no weights")]
    Info {
        dir: Option<PathBuf>,
        /// Count a config.json alone (e.g. the paper-size preset) instead of a checkpoint
        #[arg(long, value_name = "JSON", conflicts_with = "dir")]
        config: Option<PathBuf>,
    },
    /// Time a FoMoVLA checkpoint (or any policy spec) on synthetic observations per batch size
    #[command(after_help = "Examples:\n  fomo-eval policy bench runs/demo-fomovla --batch 1,2,4,8\n  \
        fomo-eval policy bench harness/presets/fomovla/paper.json --batch 1 --device cuda --dtype bf16")]
    Bench {
        /// Checkpoint directory, a config.json (timed with random weights, e.g. the paper-size
        /// preset harness/presets/fomovla/paper.json), or any policy spec
        target: String,
        #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
        batch: Vec<usize>,
        /// Timed calls per batch size
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
        calls: u64,
        #[arg(long, default_value_t = 3)]
        warmup: u64,
        #[arg(long)]
        device: Option<String>,
        #[arg(long)]
        dtype: Option<String>,
        /// Also compute the optional heads' outputs (tracks, heatmap), as a recorded episode does
        #[arg(long)]
        visuals: bool,
        /// Also print each stage's p50 (inputs, vision, decoder, action head) per batch size
        #[arg(long)]
        stages: bool,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// Suite to evaluate (see `fomo-eval list suites`)
    suite: Option<String>,
    /// Comma-separated task indices within each member suite [default: all]
    #[arg(long, value_delimiter = ',')]
    tasks: Option<Vec<usize>>,
    /// Trials per task; trial k uses fixed init state k mod 50 [default: the suite's, 50]
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    trials: Option<u32>,
    /// Override every step budget (smoke runs only: recorded as a protocol deviation)
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: Option<u32>,
    /// Parallel simulator workers (each holds one env, ~2-2.6 GB of memory)
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    workers: u64,
    /// Policy: zero | random:SEED | fomovla:DIR | openpi+ws://HOST:PORT | starvla+ws://HOST:PORT |
    /// gr00t+zmq://HOST:PORT (see docs/fomovla.md, docs/policy-servers.md) [default: zero]
    #[arg(long)]
    policy: Option<String>,
    /// TOML overriding a policy-server client's preset (cameras, keys, image size, replanning, gripper, ...)
    #[arg(long, value_name = "TOML")]
    policy_config: Option<PathBuf>,
    /// Device of an in-process model (fomovla:DIR): cpu | cuda | cuda:N | auto [default: cpu]
    #[arg(long)]
    device: Option<String>,
    /// Compute dtype of an in-process model's VLM: f32 | bf16 | f16 (the action head stays f32) [default: f32]
    #[arg(long)]
    dtype: Option<String>,
    /// Seconds to wait for a policy server to come up (and to come back after a restart)
    #[arg(long, default_value_t = 60.0)]
    connect_timeout: f64,
    /// Seconds a policy server may take to answer one request
    #[arg(long, default_value_t = 60.0)]
    request_timeout: f64,
    /// Environment seed, set before env construction and before every reset [default: the suite's]
    #[arg(long)]
    seed: Option<u64>,
    /// Run directory [default: runs/SUITE-TIMESTAMP]
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue an interrupted run in DIR with its stored configuration
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Execute K actions of each chunk open-loop before asking the policy again [default: chunk length]
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    replan_every: Option<u64>,
    /// Resize filter for policy images: nearest | bilinear | bicubic | lanczos | area
    /// [default: the policy client's convention, else the suite's]
    #[arg(long)]
    resize: Option<image::ResizeMethod>,
    /// Retries of an episode whose worker crashed or hung, each on a fresh worker
    #[arg(long, default_value_t = 2)]
    max_retries: u32,
    /// Permute the episode schedule with this seed (results must not change)
    #[arg(long)]
    shuffle: Option<u64>,
    /// Which scene trial k of a task starts in. reference: the reference loop's, the (k+1)-th reset
    /// after seeding the task's env (LIBERO re-places fixtures on every reset), whichever worker runs
    /// it; rebuild: a fresh env per episode, every trial in trial 0's scene (runs made before this
    /// option). Recorded in run.json; `compare` refuses runs made under different schedules
    /// [default: reference]
    #[arg(long, value_enum)]
    reset_schedule: Option<plan::ResetSchedule>,
    /// Replace the official init states with rows of this JSON file (a deviation; for tests and studies)
    #[arg(long, value_name = "JSON")]
    init_states: Option<PathBuf>,
    /// MuJoCo offscreen backend
    #[arg(long, default_value = "egl", value_parser = ["egl", "osmesa"])]
    render_backend: String,
    /// Use tcp on this address instead of ipc sockets (e.g. 127.0.0.1)
    #[arg(long, value_name = "HOST")]
    tcp: Option<String>,
    /// Seconds a worker may take per simulator step (plus 30 s per request) before it counts as hung
    #[arg(long, default_value_t = 5.0)]
    step_timeout: f64,
    /// Seconds a worker may take to load a task or build and reset its env before it counts as hung
    #[arg(long, default_value_t = 300.0)]
    reset_timeout: f64,
    /// Record rollouts: mcap (Foxglove-readable), rerun (.rrd), video (MP4, H.264); see docs/recording.md
    #[arg(long, value_delimiter = ',', value_name = "FORMATS")]
    record: Vec<String>,
    /// Which episodes to record: all | failures | N (the first N trials of each task) [default: all]
    #[arg(long, value_name = "WHICH")]
    record_episodes: Option<record::RecordEpisodes>,
    /// LIBERO-Plus: the policy is evaluated without adaptation on perturbed data; recorded in the
    /// manifest, and a policy whose metadata declares LIBERO-Plus training data is refused
    #[arg(long)]
    zero_shot: bool,
    /// LIBERO-Plus: a stratified, seed-deterministic subset of N instances over suite x family x
    /// difficulty (7 = one per family), drawn over all instances before unavailable ones are set aside
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    sample: Option<u64>,
    /// LIBERO-Plus: only these families: camera,robot,language,light,background,noise,layout
    #[arg(long, value_delimiter = ',', value_name = "FAMILIES")]
    families: Option<Vec<perturb::Family>>,
    /// LIBERO-Plus: send the upstream file-name instructions (suffixes included), as the leaderboard
    /// scripts did, instead of the clean instruction (for comparison with published numbers)
    #[arg(long)]
    upstream_prompts: bool,
    /// LIBERO-Plus: upstream task_classification.json giving each instance a difficulty 1-5
    /// [default: the one inside the installed package, if it ships one]
    #[arg(long, value_name = "JSON")]
    classification: Option<PathBuf>,
    /// Run history to register the finished run in [default: history.sqlite beside the run directory]
    #[arg(long, env = "FOMO_EVAL_HISTORY")]
    history: Option<PathBuf>,
    /// Set by `fomo-eval demos`, never on the command line.
    #[arg(skip)]
    demos: Option<demos::DemosConfig>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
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
                if !(alpha > 0.0 && alpha < 1.0) || !(0.0..=1.0).contains(&min_effect) {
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
    let (config, out, resume) = if let Some(dir) = &args.resume {
        let given: Vec<&str> = [
            ("SUITE", args.suite.is_some()),
            ("--tasks", args.tasks.is_some()),
            ("--trials", args.trials.is_some()),
            ("--max-steps", args.max_steps.is_some()),
            ("--policy", args.policy.is_some()),
            ("--policy-config", args.policy_config.is_some()),
            ("--dtype", args.dtype.is_some()),
            ("--record", !args.record.is_empty()),
            ("--record-episodes", args.record_episodes.is_some()),
            ("--seed", args.seed.is_some()),
            ("--replan-every", args.replan_every.is_some()),
            ("--resize", args.resize.is_some()),
            ("--shuffle", args.shuffle.is_some()),
            ("--reset-schedule", args.reset_schedule.is_some()),
            ("--init-states", args.init_states.is_some()),
            ("--zero-shot", args.zero_shot),
            ("--sample", args.sample.is_some()),
            ("--families", args.families.is_some()),
            ("--upstream-prompts", args.upstream_prompts),
            ("--classification", args.classification.is_some()),
        ]
        .into_iter()
        .filter_map(|(name, set)| set.then_some(name))
        .collect();
        if !given.is_empty() {
            return Err(BadInput(anyhow::anyhow!(
                "--resume continues the stored configuration; {} cannot change it (start a new run instead)",
                given.join(", ")
            ))
            .into());
        }
        let m = manifest::Manifest::load(dir).map_err(BadInput::from)?;
        let mut config = m.config;
        if args.device.is_some() {
            // Where the model runs may change between sessions; what it computes may not.
            config.policy_device = args.device.clone();
        }
        (config, dir.clone(), true)
    } else {
        let name = args
            .suite
            .clone()
            .ok_or_else(|| BadInput(anyhow::anyhow!("name a SUITE to run (or --resume DIR); see `fomo-eval list suites`")))?;
        let def = catalog.get(&name).map_err(BadInput::from)?.clone();
        let config = plan::RunConfig {
            tasks: args.tasks.clone(),
            trials: args.trials.unwrap_or(def.defaults.trials),
            max_steps: args.max_steps,
            seed: args.seed.unwrap_or(def.defaults.seed),
            policy: absolute_policy_dir(args.policy.clone().unwrap_or_else(|| "zero".into())),
            replan_every: args.replan_every.map(|k| k as usize),
            resize: args.resize,
            policy_config: args.policy_config.clone().map(|p| std::path::absolute(&p).unwrap_or(p)),
            init_states_file: args.init_states.clone().map(|p| std::path::absolute(&p).unwrap_or(p)),
            shuffle: args.shuffle,
            policy_device: args.device.clone(),
            policy_dtype: args.dtype.clone(),
            record: record::RecordConfig::parse(&args.record, args.record_episodes).map_err(BadInput::from)?,
            families: args.families.clone(),
            sample: args.sample.map(|n| n as usize),
            zero_shot: args.zero_shot,
            upstream_prompts: args.upstream_prompts,
            classification: args.classification.clone().map(|p| std::fs::canonicalize(&p).unwrap_or(p)),
            demos: args.demos.clone(),
            reset_schedule: args.reset_schedule.unwrap_or(plan::ResetSchedule::Reference),
            suite: def,
        };
        let out = args.out.clone().unwrap_or_else(|| {
            let stamp = manifest::now().replace(':', "-");
            PathBuf::from("runs").join(format!("{name}-{stamp}"))
        });
        (config, out, false)
    };
    let seconds = |name: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(std::time::Duration::from_secs_f64(v))
        } else {
            Err(BadInput(anyhow::anyhow!("{name} must be a positive number of seconds, got {v}")))
        }
    };
    let reset = seconds("--reset-timeout", args.reset_timeout)?;
    let timeouts = episode::Timeouts {
        per_action: seconds("--step-timeout", args.step_timeout)?,
        step_base: std::time::Duration::from_secs(30),
        load: reset,
        reset,
    };
    let history_db = args.history.clone().unwrap_or_else(|| out.parent().unwrap_or(std::path::Path::new(".")).join("history.sqlite"));
    let run_dir = out.clone();
    let opts = run::RunOptions {
        out,
        connect_timeout: seconds("--connect-timeout", args.connect_timeout)?,
        request_timeout: seconds("--request-timeout", args.request_timeout)?,
        resume,
        workers: args.workers as usize,
        max_retries: args.max_retries,
        render_backend: args.render_backend,
        tcp: args.tcp,
        paths,
        timeouts,
    };
    let exit = run::execute(config, opts).await?;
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

fn parse_size(s: &str) -> Result<[u32; 2], String> {
    let (h, w) = s.split_once('x').ok_or_else(|| format!("expected HxW, e.g. 128x128, got {s:?}"))?;
    let parse = |v: &str| v.trim().parse::<u32>().ok().filter(|n| (16..=1024).contains(n));
    match (parse(h), parse(w)) {
        (Some(h), Some(w)) => Ok([h, w]),
        _ => Err(format!("image sides must be 16..1024 pixels, got {s:?}")),
    }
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
    use policy::fomovla;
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

/// `fomovla:DIR` with DIR made absolute, so `--resume` works from any directory.
fn absolute_policy_dir(spec: String) -> String {
    match spec.strip_prefix("fomovla:") {
        Some(dir) => format!("fomovla:{}", std::path::absolute(dir).map(|p| p.display().to_string()).unwrap_or_else(|_| dir.to_string())),
        None => spec,
    }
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
                let mut tasks = catalog::suite_tasks(paths, &m.benchmark, &m.suite).await?.tasks;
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
