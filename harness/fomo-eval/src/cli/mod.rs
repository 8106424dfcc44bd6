//! The command line: what each command and flag means (clap), and `request`, which turns `run`'s
//! arguments into what the runner needs.

pub mod request;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

use crate::{demos, history, image, perturb, plan, record, report};

pub const EXIT_CODES: &str = "\
Exit codes:
  0    run completed, every episode evaluated
  1    the run failed (worker could not start, I/O error, ...)
  2    bad input: unknown suite/task/policy, bad flag value, non-empty --out without --resume
  3    run completed but some episodes ended in an error (see episodes.jsonl `error`)
  130  interrupted (Ctrl-C / SIGTERM); finished episodes are kept, continue with --resume";

#[derive(Parser)]
#[command(name = "fomo-eval", version, about = "Evaluate VLA policies in simulation with the official protocols", after_help = EXIT_CODES)]
pub struct Cli {
    /// Python interpreter of the simulator worker environment [default: the one `make setup` built]
    #[arg(long, global = true, env = "FOMO_EVAL_PYTHON")]
    pub python: Option<PathBuf>,
    /// Directory of suite definitions [default: suites/ of the checkout]
    #[arg(long, global = true, env = "FOMO_EVAL_SUITES")]
    pub suites: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Move the unreadable lines of a run's journal aside (to episodes.rejected.jsonl) and keep the
    /// rest, so a damaged journal can be resumed and reported again
    #[command(after_help = "A run cuts a torn or unreadable *last* line itself (and says so); a damaged line\n\
        in the middle of episodes.jsonl stops resume and report until it is repaired. The episodes whose\n\
        lines are moved aside run again on --resume.")]
    Repair {
        /// The run directory
        dir: PathBuf,
        /// Say what would be moved, change nothing
        #[arg(long)]
        dry_run: bool,
    },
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
pub enum PolicyCommand {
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
        fomo-eval policy info --config harness/fomovla/presets/paper.json   # paper size, no weights")]
    Info {
        dir: Option<PathBuf>,
        /// Count a config.json alone (e.g. the paper-size preset) instead of a checkpoint
        #[arg(long, value_name = "JSON", conflicts_with = "dir")]
        config: Option<PathBuf>,
    },
    /// Time a FoMoVLA checkpoint (or any policy spec) on synthetic observations per batch size
    #[command(after_help = "Examples:\n  fomo-eval policy bench runs/demo-fomovla --batch 1,2,4,8\n  \
        fomo-eval policy bench harness/fomovla/presets/paper.json --batch 1 --device cuda --dtype bf16")]
    Bench {
        /// Checkpoint directory, a config.json (timed with random weights, e.g. the paper-size
        /// preset harness/fomovla/presets/paper.json), or any policy spec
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
pub struct RunArgs {
    /// Suite to evaluate (see `fomo-eval list suites`)
    pub suite: Option<String>,
    /// Comma-separated task indices within each member suite, each once [default: all]
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub tasks: Option<Vec<usize>>,
    /// Trials per task; trial k uses fixed init state k mod 50 [default: the suite's, 50]
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub trials: Option<u32>,
    /// Override every step budget (smoke runs only: recorded as a protocol deviation)
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_steps: Option<u32>,
    /// Parallel simulator workers (each holds one env, ~2-2.6 GB of memory)
    /// [default: 1; on --resume, the count the run was started with]
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub workers: Option<u64>,
    /// Policy: zero | random:SEED | fomovla:DIR | openpi+ws://HOST:PORT | starvla+ws://HOST:PORT |
    /// gr00t+zmq://HOST:PORT (see docs/fomovla.md, docs/policy-servers.md) [default: zero]
    #[arg(long)]
    pub policy: Option<String>,
    /// TOML overriding a policy-server client's preset (cameras, keys, image size, replanning, gripper, ...)
    #[arg(long, value_name = "TOML")]
    pub policy_config: Option<PathBuf>,
    /// Device of an in-process model (fomovla:DIR): cpu | cuda | cuda:N | auto [default: cpu]
    #[arg(long)]
    pub device: Option<String>,
    /// Compute dtype of an in-process model's VLM: f32 | bf16 | f16 (the action head stays f32) [default: f32]
    #[arg(long)]
    pub dtype: Option<String>,
    /// Seconds to wait for a policy server to come up (and to come back after a restart)
    #[arg(long, default_value_t = 60.0)]
    pub connect_timeout: f64,
    /// Seconds a policy server may take to answer one request
    #[arg(long, default_value_t = 60.0)]
    pub request_timeout: f64,
    /// Environment seed, set before env construction and before every reset; 0..=4294967295, the
    /// range NumPy's and MuJoCo's seeding accept [default: the suite's]
    #[arg(long, value_parser = clap::value_parser!(u64).range(..=u32::MAX as u64))]
    pub seed: Option<u64>,
    /// Run directory [default: runs/SUITE-TIMESTAMP]
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue an interrupted run in DIR with its stored configuration
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    pub resume: Option<PathBuf>,
    /// Execute K actions of each chunk open-loop before asking the policy again [default: chunk length]
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub replan_every: Option<u64>,
    /// Resize filter for policy images: nearest | bilinear | bicubic | lanczos | area
    /// [default: the policy client's convention, else the suite's]
    #[arg(long)]
    pub resize: Option<image::ResizeMethod>,
    /// With --resume: run again the episodes the journal holds as `error` (a crashed worker, a
    /// simulator exception, a policy server that was down); the first evaluated record of an
    /// episode counts, the error lines stay in the journal
    #[arg(long, requires = "resume")]
    pub retry_errors: bool,
    /// Retries of an episode whose worker crashed or hung, each on a fresh worker
    #[arg(long, default_value_t = 2)]
    pub max_retries: u32,
    /// Permute the episode schedule with this seed (results must not change)
    #[arg(long)]
    pub shuffle: Option<u64>,
    /// Which scene trial k of a task starts in. reference: the reference loop's, the (k+1)-th reset
    /// after seeding the task's env (LIBERO re-places fixtures on every reset), whichever worker runs
    /// it; rebuild: a fresh env per episode, every trial in trial 0's scene (runs made before this
    /// option). Recorded in run.json; `compare` refuses runs made under different schedules
    /// [default: reference]
    #[arg(long, value_enum)]
    pub reset_schedule: Option<plan::ResetSchedule>,
    /// Replace the official init states with rows of this JSON file (a deviation; for tests and studies)
    #[arg(long, value_name = "JSON")]
    pub init_states: Option<PathBuf>,
    /// MuJoCo offscreen backend
    #[arg(long, default_value = "egl", value_parser = ["egl", "osmesa"])]
    pub render_backend: String,
    /// Use tcp on this address instead of ipc sockets (e.g. 127.0.0.1). The worker sockets have no
    /// authentication: a loopback address is required unless --tcp-allow-remote is given
    #[arg(long, value_name = "HOST")]
    pub tcp: Option<String>,
    /// Allow --tcp on an address other machines can reach (anyone who connects receives the
    /// simulator requests; use only on a trusted network)
    #[arg(long, requires = "tcp")]
    pub tcp_allow_remote: bool,
    /// Seconds a worker may take per simulator step (plus 30 s per request) before it counts as hung
    #[arg(long, default_value_t = 5.0)]
    pub step_timeout: f64,
    /// Seconds a worker may take to load a task or build and reset its env before it counts as hung
    #[arg(long, default_value_t = 300.0)]
    pub reset_timeout: f64,
    /// Record rollouts: mcap (Foxglove-readable), rerun (.rrd), video (MP4, H.264); see docs/recording.md
    #[arg(long, value_delimiter = ',', value_name = "FORMATS")]
    pub record: Vec<String>,
    /// Which episodes to record: all | failures | N (the first N trials of each task) [default: all]
    #[arg(long, value_name = "WHICH")]
    pub record_episodes: Option<record::RecordEpisodes>,
    /// LIBERO-Plus: the policy is evaluated without adaptation on perturbed data; recorded in the
    /// manifest, and a policy whose metadata declares LIBERO-Plus training data is refused
    #[arg(long)]
    pub zero_shot: bool,
    /// LIBERO-Plus: a stratified, seed-deterministic subset of N instances over suite x family x
    /// difficulty (7 = one per family), drawn over all instances before unavailable ones are set aside
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub sample: Option<u64>,
    /// LIBERO-Plus: only these families: camera,robot,language,light,background,noise,layout
    #[arg(long, value_delimiter = ',', value_name = "FAMILIES")]
    pub families: Option<Vec<perturb::Family>>,
    /// LIBERO-Plus: send the upstream file-name instructions (suffixes included), as the leaderboard
    /// scripts did, instead of the clean instruction (for comparison with published numbers)
    #[arg(long)]
    pub upstream_prompts: bool,
    /// LIBERO-Plus: upstream task_classification.json giving each instance a difficulty 1-5
    /// [default: the one inside the installed package, if it ships one]
    #[arg(long, value_name = "JSON")]
    pub classification: Option<PathBuf>,
    /// human: progress bars (or one line per episode in a log) and the table; json: the same on
    /// stderr, and one JSON event per line on stdout (run_started, worker_status, note,
    /// episode_finished with the journal record, run_finished)
    #[arg(long, value_enum, default_value = "human")]
    pub message_format: crate::reporter::MessageFormat,
    /// Run history to register the finished run in [default: history.sqlite beside the run directory]
    #[arg(long, env = "FOMO_EVAL_HISTORY")]
    pub history: Option<PathBuf>,
    /// Set by `fomo-eval demos`, never on the command line.
    #[arg(skip)]
    pub demos: Option<demos::DemosConfig>,
}

/// A clap error as one line (`error: ...; see --help`): its message without the usage block.
pub fn one_line(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let message: Vec<&str> = text.lines().take_while(|l| !l.trim().is_empty()).map(str::trim).collect();
    format!("{}; see --help", message.join(" "))
}

pub fn parse_size(s: &str) -> Result<[u32; 2], String> {
    let (h, w) = s.split_once('x').ok_or_else(|| format!("expected HxW, e.g. 128x128, got {s:?}"))?;
    let parse = |v: &str| v.trim().parse::<u32>().ok().filter(|n| (16..=1024).contains(n));
    match (parse(h), parse(w)) {
        (Some(h), Some(w)) => Ok([h, w]),
        _ => Err(format!("image sides must be 16..1024 pixels, got {s:?}")),
    }
}
