//! The command line: what each command and flag means (clap), and `request`, which turns `run`'s
//! arguments into what the runner needs.

pub mod request;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

use crate::worker::RenderBackend;
use crate::{demos, history, image, perturb, plan, recording, report};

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
    /// Move the unreadable lines of a run's journal aside (to episodes.rejected.jsonl), and the
    /// records of episodes already recorded with another result, and keep the rest, so a damaged
    /// journal can be resumed and reported again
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
    #[command(after_help = "Examples:\n  \
        fomo-eval run libero-spatial --policy fomovla:CKPT --trials 10 --workers 2      # a checkpoint on a suite\n  \
        fomo-eval run libero-spatial --policy openpi+ws://127.0.0.1:8000 --workers 4   # a policy server\n  \
        fomo-eval run libero-plus --zero-shot --sample 70 --policy fomovla:CKPT        # a LIBERO-Plus subset\n  \
        fomo-eval run libero --tasks 0,3 --max-steps 50 --out runs/smoke               # a smoke run\n  \
        fomo-eval run --resume runs/smoke                                              # after Ctrl-C or a crash\n  \
        fomo-eval run libero-goal --policy fomovla:CKPT --record mp4 --record-episodes failures   # videos of failures\n\n\
        The run directory holds run.json (config, versions, deviations), episodes.jsonl (one line per\n\
        finished episode, appended as it finishes), results.json (rates with Wilson 95% intervals)\n\
        and workers/*.log (each worker's stdout and stderr).")]
    Run(RunArgs),
    /// Put the shards of one run (`run --shard I/N`) back together into one run directory
    #[command(after_help = "Shards are merged only when they are parts of one run: the same configuration, plan, shard count,\n\
        fomo-eval version, simulator versions and unavailable instances (each difference is named, exit 2).\n\
        An episode is counted once (its first evaluated record wins, as on --resume). The result is an\n\
        ordinary run directory: report, compare, history and validate's oracle read it unchanged.\n\n\
        Examples:\n  fomo-eval merge runs/big/shards --out runs/big/merged\n  \
        fomo-eval merge runs/s0 runs/s1 runs/s2 --out runs/merged --allow-missing\n\n\
        Exit codes:\n  0  merged (complete, or incomplete with --allow-missing: marked so in run.json and every table)\n  \
        1  shards or episodes are missing: they are listed with the command that runs them, nothing is written\n  \
        2  bad input: a folder without runs, a directory that is not a shard, shards of different runs")]
    Merge {
        /// Shard run directories, or folders holding them (e.g. OUT/shards)
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// The merged run directory (new, empty, or an earlier merge, which is replaced)
        #[arg(long)]
        out: PathBuf,
        /// Write the merge even when shards or episodes are missing (marked incomplete)
        #[arg(long)]
        allow_missing: bool,
        /// How many shards the run has, so that a shard that never wrote a directory is still
        /// listed as missing [default: the count the shards record]
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=MAX_SHARDS as u64))]
        expect_shards: Option<u64>,
        /// Run history to register a complete merge in [default: history.sqlite beside --out]
        #[arg(long, env = "FOMO_EVAL_HISTORY")]
        history: Option<PathBuf>,
    },
    /// How far a run or a sharded run is: episodes finished / planned per shard, shards not started,
    /// failed or interrupted (reads files only; safe while shards are writing)
    #[command(after_help = "DIR is a run directory, a `fomo-eval slurm --out` folder, or a folder of shard directories.\n\n\
        Exit codes:\n  0  every shard (or the run) completed its whole plan\n  1  not yet (some shard is running, \
        stopped or not started)\n  2  DIR holds no run")]
    Status {
        /// A run directory, a `fomo-eval slurm --out` folder, or a folder of shard directories
        dir: PathBuf,
    },
    /// Submit a run to Slurm as a job array of shards, plus a merge job that runs when they end
    #[command(after_help = "Takes every option of `run`, plus the Slurm options above. Writes OUT/slurm/array.sbatch and\n\
        OUT/slurm/merge.sbatch, submits the array (sbatch --array=0-(N-1)%K) and the merge job\n\
        (--dependency=afterany), and prints the job ids and the commands to watch, merge and resubmit.\n\
        Shard I runs `fomo-eval run ... --shard I/N` into OUT/shards/I (resuming it when it exists), so a\n\
        requeued or resubmitted shard continues. See docs/scale-out.md.\n\n\
        Example:\n  fomo-eval slurm libero --trials 50 --policy openpi+ws://gpu-node:8000 --shards 20 \\\n    \
        --partition cpu --time 04:00:00 --cpus-per-task 4 --mem 12G --out /shared/runs/libero-pi0")]
    Slurm(Box<SlurmArgs>),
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
        Examples:\n  fomo-eval demos libero-object --episodes 10 --workers 2 --out datasets/libero-object-expert\n  \
        fomo-eval demos libero-object --scenes drawn --episodes 10 --image-size 256x256 --out datasets/libero-object-heldout")]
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
        /// Parallel simulator workers (about 2.6 GB of memory each)
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
        workers: u64,
        /// Camera image size, HxW (LIBERO's datasets: 128x128; the suites render 256x256, so a policy
        /// trained on 256x256 demonstrations sees the pixels evaluation gives it)
        #[arg(long, default_value = "128x128", value_parser = parse_size)]
        image_size: [u32; 2],
        /// official: trial k starts from official init state k (LIBERO's datasets). drawn: from the
        /// scene the env's own reset draws from the BDDL's placement regions (objects and fixtures),
        /// which no official init state holds, so a policy trained on it is evaluated on scenes it
        /// never saw; each drawn scene's distance to the nearest official one is journaled
        #[arg(long, value_enum, default_value = "official")]
        scenes: fomo_core::outputs::Scenes,
        /// The env seed of drawn scenes (trial k: the env's (k+1)-th reset after it was built with
        /// this seed) [default: the suite's seed for official scenes, 1000 for drawn ones]
        #[arg(long)]
        scene_seed: Option<u64>,
    },
    /// List suites, or the tasks of a suite
    #[command(
        after_help = "Examples:\n  fomo-eval list suites\n  fomo-eval list tasks libero-plus --json | jq '.members[].tasks | length'"
    )]
    List {
        /// `suites`: every suite definition with its members and step budgets; `tasks`: the tasks
        /// (or LIBERO-Plus / LIBERO-PRO instances) of SUITE
        #[arg(value_parser = ["suites", "tasks"])]
        what: String,
        /// The suite whose tasks to list
        suite: Option<String>,
        /// Print JSON instead of text: the suite definitions, or per member suite its tasks with
        /// their instruction, init-state count, perturbation and availability
        #[arg(long)]
        json: bool,
    },
    /// Write tables and pages from run directories: Markdown, self-contained HTML, LaTeX (booktabs,
    /// one row per run), CSV. Several runs make a comparison.
    #[command(after_help = "Examples:\n  fomo-eval report runs/main-20261214 --out reports/main\n  \
        fomo-eval report runs/a runs/b --labels baseline,candidate --format latex,md")]
    Report {
        /// Run directories (`fomo-eval run --out`, merged or not); several side by side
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
    /// Write a page to browse run directories in a browser: the report's tables, then every
    /// episode with its outcome in each run side by side, filtered by suite, task, family, outcome,
    /// failure class, instruction text, recorded or not, and where the runs disagree; recorded
    /// episodes' videos play inline. Self-contained: open DIR/index.html, no server needed
    #[command(after_help = "The page links recordings (`run --record video,...`) relative to itself: keep it where\n\
        it was written, or move it together with the runs. Filters are kept in the address (#...),\n\
        so a filtered view can be bookmarked or sent.\n\n\
        Examples:\n  fomo-eval view runs/main-20261214\n  \
        fomo-eval view runs/a runs/b --labels baseline,candidate --out views/a-vs-b\n  \
        fomo-eval view runs/a --serve --port 8765   # then ssh -L 8765:127.0.0.1:8765 this-host")]
    View {
        /// Run directories (`fomo-eval run --out`, merged or not); several: one column each
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Method names for the columns, one per run [default: the policy specs]
        #[arg(long, value_delimiter = ',')]
        labels: Vec<String>,
        /// Output directory of index.html [default: RUN/view for one run, ./view for several]
        #[arg(long)]
        out: Option<PathBuf>,
        /// Then serve the page and the recordings over HTTP on 127.0.0.1 until Ctrl-C (for a
        /// browser that refuses file:// video, or through an SSH tunnel)
        #[arg(long)]
        serve: bool,
        /// The port of --serve (0: any free one, printed)
        #[arg(long, default_value_t = 8765, requires = "serve")]
        port: u16,
    },
    /// Regression gate: compare a candidate run with a baseline run of the same protocol and
    /// instances, per task and suite: McNemar's exact test on episodes that started from the same
    /// scene, Fisher's exact test otherwise, task cells Holm-adjusted
    #[command(after_help = "Verdicts per cell: REGRESSED / IMPROVED (p < alpha and |change| >= min effect),\n\
        UNDERPOWERED (too few episodes for any outcome to reach p < alpha), UNCHANGED. See docs/reports.md.\n\n\
        Example:\n  fomo-eval compare runs/nightly-a runs/nightly-b --min-effect 0.05 --json comparison.json\n\n\
        Exit codes:\n  0  no cell regressed\n  1  at least one cell regressed\n  2  bad input: unreadable runs, or runs that are not comparable (each difference is named)")]
    Compare {
        /// The reference run (e.g. the last accepted one)
        baseline: PathBuf,
        /// The run judged against it
        candidate: PathBuf,
        /// Significance level of each cell's test (task cells after Holm's correction)
        #[arg(long, default_value_t = 0.05)]
        alpha: f64,
        /// Smallest change in success rate (0..1) that counts as a regression or improvement
        #[arg(long, default_value_t = 0.0)]
        min_effect: f64,
        /// Compare runs whose frames came from different OpenGL implementations (run.json
        /// `simulator.gl`: Mesa llvmpipe on a CPU, a GPU driver elsewhere), which may render
        /// different pixels; refused by default
        #[arg(long)]
        allow_mixed_renderers: bool,
        /// Also write the comparison as JSON
        #[arg(long, value_name = "FILE")]
        json: Option<PathBuf>,
    },
    /// The run history (an embedded SQLite database): trends per suite across registered runs
    #[command(after_help = "Every completed `fomo-eval run` registers itself in the history next to its run directory\n\
        (RUN_PARENT/history.sqlite) unless --history / FOMO_EVAL_HISTORY names another.\n\nExamples:\n  \
        fomo-eval history --db runs/history.sqlite --suite libero-spatial\n  fomo-eval history --db runs/history.sqlite --register runs/old-run")]
    History {
        /// The history database (created when missing)
        #[arg(long, env = "FOMO_EVAL_HISTORY", default_value = history::DEFAULT_DB)]
        db: PathBuf,
        /// Only runs of this suite (the suite's name, e.g. libero-spatial, or a member's)
        #[arg(long)]
        suite: Option<String>,
        /// Register (or re-register) these run directories first
        #[arg(long, num_args = 1..)]
        register: Vec<PathBuf>,
        /// Also plot the trend into a self-contained HTML page
        #[arg(long, value_name = "FILE")]
        html: Option<PathBuf>,
        /// Print the trend as JSON (one object per run and member suite) instead of the table;
        /// other messages go to stderr
        #[arg(long)]
        json: bool,
    },
    /// Run a fixed job (a TOML file), compare with the last accepted run, write the report, exit with the gate's code
    #[command(after_help = "See docs/nightly.md for the job file, a cron line and a CI job.\n\n\
        Exit codes:\n  0    no regression (the run becomes the accepted baseline; so does the first run)\n  \
        1    a cell regressed (the run is kept but not accepted)\n  2    bad job file, or tonight's run is not comparable with the baseline\n  \
        3    some episodes ended in an error\n  4    no regression, but the job is too small to see a drop of min_effect: not accepted (accept_underpowered = true accepts)\n  \
        130  interrupted")]
    Nightly {
        /// The job file (TOML; nightly/ in the checkout holds examples)
        job: PathBuf,
    },
    /// Print a shell completion script
    #[command(after_help = "Examples:\n  fomo-eval completions bash > ~/.local/share/bash-completion/completions/fomo-eval\n  \
        fomo-eval completions zsh > \"${fpath[1]}/_fomo-eval\"\n  fomo-eval completions fish > ~/.config/fish/completions/fomo-eval.fish")]
    Completions {
        /// The shell to write the script for
        shell: clap_complete::Shell,
    },
    /// Work with policies directly (no simulator)
    #[command(subcommand)]
    Policy(PolicyCommand),
    /// Check the Python environment, simulator import, assets, rendering, libtorch and GPUs; print the fix for each failure
    Doctor {
        /// MuJoCo offscreen backend to check (as for `run --render-backend`)
        #[arg(long, default_value = "egl", value_parser = RenderBackend::parse)]
        render_backend: RenderBackend,
    },
}

#[derive(Subcommand)]
pub enum PolicyCommand {
    /// Connect to a policy (e.g. a policy server) and time requests with synthetic LIBERO observations
    #[command(after_help = "Example:\n  fomo-eval policy probe openpi+ws://127.0.0.1:8000 --requests 100")]
    Probe {
        /// Policy spec, as for `run --policy`
        spec: crate::policies::PolicyRef,
        /// Requests to time
        #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..))]
        requests: u64,
        /// Observations per request (connections for openpi)
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
        batch: u64,
        /// The policy's settings file, as for `run --policy-config`
        #[arg(long, value_name = "TOML")]
        policy_config: Option<PathBuf>,
        /// Seconds to wait for the policy to accept the connection
        #[arg(long, default_value_t = 10.0, value_parser = parse_seconds)]
        connect_timeout: f64,
        /// Seconds to wait for each answer
        #[arg(long, default_value_t = 60.0, value_parser = parse_seconds)]
        request_timeout: f64,
        /// Device of an in-process model: cpu | cuda | cuda:N | auto
        #[arg(long)]
        device: Option<fomo_core::compute::Device>,
        /// Compute dtype of an in-process model's VLM: f32 | bf16 | f16
        #[arg(long)]
        dtype: Option<fomo_core::compute::Dtype>,
    },
    /// Write a tiny FoMoVLA checkpoint with deterministic RANDOM weights (real format, real inference
    /// path, meaningless actions) for trying the harness without a trained model
    #[command(
        name = "init-demo",
        after_help = "Example:\n  fomo-eval policy init-demo runs/demo-fomovla\n  \
        fomo-eval run libero-spatial --policy fomovla:runs/demo-fomovla --trials 1"
    )]
    InitDemo {
        /// The new checkpoint directory (must not exist, or be empty)
        dir: PathBuf,
        /// Seed of the random weights
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Train a FoMoVLA checkpoint natively (tch) on LIBERO-layout HDF5 demonstrations (`fomo-eval
    /// demos` writes them; LIBERO's released datasets have the same keys): the action objective, and
    /// the foresight objective with --foresight
    #[command(after_help = "What it optimizes: GR00T's flow-matching loss of the DiT action head on the VLM's states, every\n\
        module trained (AdamW, linear warm-up then cosine decay, global gradient clipping); with --foresight W,\n\
        plus W times the foresight decoder's cosine distance to an EMA teacher's features of the frame one chunk\n\
        ahead. The point-track objective is not built yet (docs/fomovla.md, \"Training\"). Frames are turned into\n\
        model inputs as evaluation turns renders into them (rotated 180 degrees, the checkpoint's client resize),\n\
        actions with the inverse of evaluation's un-normalization; dataset_statistics.json is computed from the\n\
        training actions and config.json's training_data names the files.\n\n\
        OUT is an ordinary checkpoint (`--policy fomovla:OUT`), rewritten every --save-every steps, with\n\
        OUT/train/{state.json, optimizer.safetensors, log.jsonl, loss.svg} beside it. The same seed, data and\n\
        options compute the same steps on CPU; an interrupted run goes on from its last save with --resume\n\
        (refused when the options or the data changed).\n\n\
        Examples:\n  fomo-eval demos libero-object --scenes drawn --episodes 10 --image-size 256x256 --out datasets/libero-object-heldout\n  \
        fomo-eval policy train --data datasets/libero-object-heldout --init harness/fomovla/presets/demo.json --out runs/trained\n  \
        fomo-eval run libero-object --policy fomovla:runs/trained --trials 10\n\n\
        Exit codes: 0 trained, 2 bad input (data, init, options, a resume that would not continue the same run), 1 otherwise.")]
    Train {
        /// LIBERO-layout .hdf5 files, or directories searched for them (comma-separated or repeated)
        #[arg(long, required = true, value_delimiter = ',')]
        data: Vec<PathBuf>,
        /// A config .json to start from random weights (e.g. harness/fomovla/presets/demo.json), or a
        /// fomovla checkpoint directory to fine-tune
        #[arg(long)]
        init: PathBuf,
        /// Output checkpoint directory (new, or the one to --resume)
        #[arg(long)]
        out: PathBuf,
        /// Optimizer steps in all (the cosine schedule ends at this step)
        #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
        steps: u64,
        /// Samples (one frame and its action chunk each) per step
        #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=4096))]
        batch: u64,
        /// Peak learning rate
        #[arg(long, default_value_t = 3e-4)]
        lr: f64,
        /// Steps of linear warm-up from 0 to --lr
        #[arg(long, default_value_t = 100)]
        warmup: u64,
        /// AdamW's decoupled weight decay
        #[arg(long, default_value_t = 0.01)]
        weight_decay: f64,
        /// Largest global gradient norm; larger gradients are scaled down to it
        #[arg(long, default_value_t = 1.0)]
        clip_grad_norm: f64,
        /// Seed of the random initialisation and of every draw (samples, noise, flow times)
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write the checkpoint and the training state every this many steps, and at the end
        #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
        save_every: u64,
        /// Continue the training run in --out from its last save
        #[arg(long)]
        resume: bool,
        /// Do not rotate frames by 180 degrees (only for data whose frames are already upright, to be
        /// evaluated on a suite with rotate_180 = false)
        #[arg(long)]
        no_rotate: bool,
        /// Add the paper's foresight objective with this weight (the paper's: 0.1): the foresight
        /// decoder predicts the frame one action chunk ahead, against an EMA teacher of the vision
        /// tower; the init config needs a `heads` section, and the checkpoint keeps the decoder
        #[arg(long, value_name = "WEIGHT")]
        foresight: Option<f64>,
        /// The foresight teacher's EMA momentum
        #[arg(long, default_value_t = 0.999, requires = "foresight")]
        foresight_momentum: f64,
        /// cpu | cuda | cuda:N | auto
        #[arg(long, default_value = "cpu")]
        device: fomo_core::compute::Device,
    },
    /// Describe a FoMoVLA / StarVLA-GR00T checkpoint without loading it: config, layout, parameters
    /// per module (checkpoint vs config), dtypes, optional training-only heads
    #[command(after_help = "Examples:\n  fomo-eval policy info runs/demo-fomovla\n  \
        fomo-eval policy info --config harness/fomovla/presets/paper.json   # paper size, no weights")]
    Info {
        /// The checkpoint directory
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
        /// Batch sizes to time (comma-separated)
        #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
        batch: Vec<usize>,
        /// Timed calls per batch size
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
        calls: u64,
        /// Untimed calls first, per batch size
        #[arg(long, default_value_t = 3)]
        warmup: u64,
        /// Device of an in-process model: cpu | cuda | cuda:N | auto
        #[arg(long)]
        device: Option<fomo_core::compute::Device>,
        /// Compute dtype of an in-process model's VLM: f32 | bf16 | f16
        #[arg(long)]
        dtype: Option<fomo_core::compute::Dtype>,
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
    /// Only these member suites of SUITE, e.g. `libero-pro --members libero_goal,libero_10`
    /// (`fomo-eval list suites` names each suite's members) [default: all]
    #[arg(long, value_delimiter = ',', value_name = "SUITES")]
    pub members: Option<Vec<String>>,
    /// Trials per task; trial k uses fixed init state k mod 50 [default: the suite's: 50 for the
    /// LIBERO suites and LIBERO-PRO, 1 for libero-plus and fomo-plus, whose instances are the trials]
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub trials: Option<u32>,
    /// Override every step budget (smoke runs only: recorded as a protocol deviation)
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub max_steps: Option<u32>,
    /// Parallel simulator workers (each holds one env, ~2-2.6 GB of memory)
    /// [default: 1; on --resume, the count the run was started with]
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub workers: Option<u64>,
    /// Policy: zero | random:SEED | expert (the privileged scripted expert) | fomovla:DIR | openpi+ws://HOST:PORT (wss:// for TLS) | starvla+ws://HOST:PORT |
    /// gr00t+zmq://HOST:PORT | openvla+http://HOST:PORT | vlaeval+ws://HOST:PORT (see
    /// docs/fomovla.md, docs/policy-servers.md) [default: zero]
    #[arg(long)]
    pub policy: Option<crate::policies::PolicyRef>,
    /// TOML overriding a policy-server client's preset (cameras, keys, image size, replanning, gripper, ...)
    #[arg(long, value_name = "TOML")]
    pub policy_config: Option<PathBuf>,
    /// Device of an in-process model (fomovla:DIR): cpu | cuda | cuda:N | auto [default: cpu]
    #[arg(long)]
    pub device: Option<fomo_core::compute::Device>,
    /// Compute dtype of an in-process model's VLM: f32 | bf16 | f16 (the action head stays f32) [default: f32]
    #[arg(long)]
    pub dtype: Option<fomo_core::compute::Dtype>,
    /// Seconds to wait for a policy server to come up (and to come back after a restart)
    #[arg(long, default_value_t = 60.0, value_parser = parse_seconds)]
    pub connect_timeout: f64,
    /// Seconds a policy server may take to answer one request
    #[arg(long, default_value_t = 60.0, value_parser = parse_seconds)]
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
    /// Resize filter for policy images: nearest | bilinear | bicubic | lanczos | area | tf_jpeg_lanczos3
    /// [default: the policy client's convention, else the suite's]
    #[arg(long)]
    pub resize: Option<image::ResizeMethod>,
    /// With --resume: run again the episodes the journal holds as `error` (a crashed worker, a
    /// simulator exception, a policy server that was down); the first evaluated record of an
    /// episode counts, the error lines stay in the journal
    #[arg(long, requires = "resume")]
    pub retry_errors: bool,
    /// Refuse to start a run that deviates from the suite's official protocol: every deviation
    /// run.json would record (budgets or trial counts overridden, a task or member subset, replaced
    /// init states, episodes on scenes the policy was trained on, ...), listed, exit 2
    #[arg(long)]
    pub strict: bool,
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
    /// Run only shard I of N of the plan (0 <= I < N): the plan is built as without it, then split
    /// into N balanced, disjoint parts whose union is the plan (blocks of consecutive trials of a
    /// task, long tasks spread first). Put the shards back together with `fomo-eval merge`; see
    /// docs/scale-out.md
    #[arg(long, value_name = "I/N", value_parser = parse_shard)]
    pub shard: Option<fomo_core::shard::Shard>,
    /// Replace the official init states with rows of this JSON file (a deviation; for tests and studies)
    #[arg(long, value_name = "JSON")]
    pub init_states: Option<PathBuf>,
    /// MuJoCo offscreen backend: egl (the EGL implementation the machine has: an NVIDIA GPU's driver
    /// where one is installed, else Mesa's llvmpipe on the CPU), cpu (EGL through Mesa's llvmpipe
    /// only, also on a GPU machine: the frames of a CPU machine), osmesa. Frames may differ between
    /// a GPU and llvmpipe; run.json records the renderer and `compare` refuses mixed ones
    #[arg(long, default_value = "egl", value_parser = RenderBackend::parse)]
    pub render_backend: RenderBackend,
    /// EGL devices for the workers, given round-robin (worker i renders on device i mod N; with
    /// several GPUs, e.g. 0,1,2,3). Indices of EGL's device list (MUJOCO_EGL_DEVICE_ID); egl only
    #[arg(long, value_name = "N,...", value_delimiter = ',')]
    pub render_devices: Vec<u32>,
    /// Use tcp on this IPv4 address instead of ipc sockets (e.g. 127.0.0.1). Each worker is authenticated
    /// (a per-worker secret) but the traffic is not encrypted: a loopback address is required unless
    /// --tcp-allow-remote is given
    #[arg(long, value_name = "HOST")]
    pub tcp: Option<String>,
    /// Allow --tcp on an address other machines can reach (the observations and actions travel
    /// unencrypted; use only on a trusted network)
    #[arg(long, requires = "tcp")]
    pub tcp_allow_remote: bool,
    /// Seconds a worker may take per simulator step (plus 30 s per request) before it counts as hung
    #[arg(long, default_value_t = 5.0, value_parser = parse_seconds)]
    pub step_timeout: f64,
    /// Seconds a worker may take to load a task or build and reset its env before it counts as hung
    #[arg(long, default_value_t = 300.0, value_parser = parse_seconds)]
    pub reset_timeout: f64,
    /// Record rollouts: mcap (Foxglove-readable), mcap:jpeg (same, JPEG frames), rerun (.rrd), video (MP4, H.264); see docs/recording.md
    #[arg(long, value_delimiter = ',', value_name = "FORMATS")]
    pub record: Vec<recording::RecordFormat>,
    /// Which episodes to record: all | failures | N (the first N trials of each task) [default: all]
    #[arg(long, value_name = "WHICH")]
    pub record_episodes: Option<recording::RecordEpisodes>,
    /// LIBERO-Plus and LIBERO-PRO: the policy is evaluated without adaptation on perturbed data;
    /// recorded in the manifest, and a policy whose metadata declares training data of the
    /// benchmark (LIBERO-Plus or LIBERO-PRO) is refused
    #[arg(long)]
    pub zero_shot: bool,
    /// LIBERO-Plus, LIBERO-PRO, fomo-plus: a stratified, seed-deterministic subset of N instances over
    /// suite x family x difficulty (7 = one per LIBERO-Plus family), drawn over all instances before
    /// unavailable ones are set aside
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub sample: Option<u64>,
    /// Only instances of these families: LIBERO-Plus / fomo-plus camera,robot,language,light,
    /// background,noise,layout; LIBERO-PRO object,position,semantic,task,environment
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
    /// Set by `fomo-eval nightly` with `until_decided`, never on the command line.
    #[arg(skip)]
    pub until_decided: Option<crate::run::UntilDecided>,
}

impl RunArgs {
    /// A bare `fomo-eval run`: every flag at its clap default (and FOMO_EVAL_HISTORY read as for a
    /// typed command). `nightly` and `demos` start from it and set their fields with typed values,
    /// instead of writing an argv to parse again.
    pub fn defaults() -> Self {
        use clap::{Args, FromArgMatches};
        let matches = RunArgs::augment_args(clap::Command::new("run")).try_get_matches_from(["run"]).expect("a bare run parses");
        RunArgs::from_arg_matches(&matches).expect("a bare run has every default")
    }

    /// The run of a nightly job (its keys were range-checked when it was loaded; its policy is
    /// parsed here, as `--policy` is).
    pub fn for_nightly(job: &crate::nightly::Job, out: &std::path::Path) -> Result<Self, crate::BadInput> {
        let mut a = Self::defaults();
        a.suite = Some(job.suite.clone());
        a.policy = Some(job.policy.parse().map_err(|e| crate::BadInput(anyhow::anyhow!("the job's policy: {e}")))?);
        a.workers = Some(job.workers);
        a.tasks = job.tasks.clone();
        a.trials = job.trials;
        a.seed = job.seed;
        a.max_steps = job.max_steps;
        a.device = job.device;
        a.dtype = job.dtype;
        a.policy_config = job.policy_config.clone();
        a.out = Some(out.to_path_buf());
        Ok(a)
    }
}

#[derive(clap::Args)]
pub struct SlurmArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Number of shards, one array task each
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub shards: u64,
    /// sbatch --partition
    #[arg(long)]
    pub partition: Option<String>,
    /// sbatch --time of each shard (e.g. 04:00:00); Slurm signals a shard 120 s before it
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs per shard; `--workers` defaults to it
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub cpus_per_task: u64,
    /// sbatch --mem of each shard (about 2.6 GB per worker)
    #[arg(long)]
    pub mem: Option<String>,
    /// sbatch --gres of each shard (e.g. gpu:1 for an in-process model on CUDA)
    #[arg(long)]
    pub gres: Option<String>,
    /// sbatch --account
    #[arg(long)]
    pub account: Option<String>,
    /// sbatch --qos
    #[arg(long)]
    pub qos: Option<String>,
    /// At most K shards running at once (the array's %K)
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub max_parallel: Option<u64>,
    /// Any other sbatch option for the shards, written as an #SBATCH line (repeatable), e.g. --sbatch-arg=--exclusive
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
    /// Print the two scripts and the sbatch commands; write and submit nothing
    #[arg(long)]
    pub dry_run: bool,
}

/// The completion script of `shell`. clap_complete's bash script names the subcommand states
/// of a hyphenated binary two ways (`fomo__eval__subcmd__run` where it sets the state,
/// `fomo__subcmd__eval__subcmd__run` where it matches it), so nothing after a subcommand
/// completed; the second spelling is put back to the first.
pub fn completion_script(shell: clap_complete::Shell) -> Vec<u8> {
    let mut script = Vec::new();
    clap_complete::generate(shell, &mut <Cli as clap::CommandFactory>::command(), "fomo-eval", &mut script);
    match shell {
        clap_complete::Shell::Bash => String::from_utf8_lossy(&script).replace("fomo__subcmd__eval", "fomo__eval").into_bytes(),
        _ => script,
    }
}

/// A clap error as one line (`error: ...; tip: ...; see --help`): its message and clap's
/// suggestion ("a similar argument exists: '--trials'"), without the usage block.
pub fn one_line(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let message: Vec<&str> =
        text.lines().take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information")).map(str::trim).collect();
    let parts: Vec<&str> = message.into_iter().filter(|l| !l.is_empty()).collect();
    format!("{}; see --help", parts.join("; "))
}

fn parse_shard(s: &str) -> Result<fomo_core::shard::Shard, String> {
    let shard: fomo_core::shard::Shard = s.parse()?;
    if shard.count > MAX_SHARDS {
        return Err(format!("at most {MAX_SHARDS} shards (a Slurm array of one task per shard), got {s:?}"));
    }
    Ok(shard)
}

/// More shards than any plan has episodes is a typo (and each shard costs memory up front).
const MAX_SHARDS: usize = 100_000;

/// The longest timeout a flag takes: a week. Longer is a typo, and `Instant + Duration` must not
/// overflow anywhere a deadline is computed.
pub const MAX_TIMEOUT_S: f64 = 7.0 * 24.0 * 3600.0;

/// A timeout flag's value: a finite, positive number of seconds, at most [`MAX_TIMEOUT_S`].
pub fn check_seconds(v: f64) -> Result<std::time::Duration, String> {
    if v.is_finite() && v > 0.0 && v <= MAX_TIMEOUT_S {
        Ok(std::time::Duration::from_secs_f64(v))
    } else {
        Err(format!("expected a positive number of seconds up to {MAX_TIMEOUT_S} (a week), got {v}"))
    }
}

/// A timeout flag's value as a duration, the error naming the flag: also for values that did not
/// come through the flag's parser (a resumed run's stored session).
pub fn seconds(flag: &str, v: f64) -> Result<std::time::Duration, crate::BadInput> {
    check_seconds(v).map_err(|e| crate::BadInput(anyhow::anyhow!("{flag}: {e}")))
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| format!("expected a number of seconds, got {s:?}"))?;
    check_seconds(v).map(|_| v)
}

pub fn parse_size(s: &str) -> Result<[u32; 2], String> {
    let (h, w) = s.split_once('x').ok_or_else(|| format!("expected HxW, e.g. 128x128, got {s:?}"))?;
    let parse = |v: &str| v.trim().parse::<u32>().ok().filter(|n| (16..=1024).contains(n));
    match (parse(h), parse(w)) {
        (Some(h), Some(w)) => Ok([h, w]),
        _ => Err(format!("image sides must be 16..1024 pixels, got {s:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_values_are_refused_where_they_become_typed_values() {
        use clap::Parser;
        let refused = |argv: &[&str]| {
            let e = Cli::try_parse_from([&["fomo-eval"], argv].concat()).err().unwrap_or_else(|| panic!("{argv:?} was accepted"));
            assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation, "{argv:?}: {e}");
        };
        for flag in ["--connect-timeout", "--request-timeout", "--step-timeout", "--reset-timeout"] {
            for v in ["1e20", "1e18", "inf", "nan", "0", "604801", "ten"] {
                refused(&["run", "libero-goal", flag, v]);
            }
        }
        for v in ["1e20", "inf"] {
            refused(&["policy", "probe", "zero", "--connect-timeout", v]);
        }
        refused(&["run", "libero-goal", "--shard", "0/99999999999"]);
        refused(&["run", "libero-goal", "--shard", "0/9223372036854775807"]);
        refused(&["run", "libero-goal", "--trials", "4294967295"]);
        refused(&["run", "libero-goal", "--max-steps", "4294967295"]);
        assert!(Cli::try_parse_from(["fomo-eval", "run", "libero-goal", "--step-timeout", "604800", "--shard", "3/100000"]).is_ok());
        assert_eq!(check_seconds(2.5), Ok(std::time::Duration::from_millis(2500)));
    }

    /// `--help` answers: every argument and every command of every subcommand says what it is.
    #[test]
    fn every_argument_is_described() {
        fn walk(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) {
            let path = format!("{path} {}", cmd.get_name());
            if cmd.get_about().is_none() && !path.ends_with("help") {
                missing.push(format!("{path}: the command"));
            }
            for a in cmd.get_arguments() {
                let id = a.get_id().as_str();
                if a.get_help().is_none() && !["help", "version"].contains(&id) {
                    missing.push(format!("{path}: {id}"));
                }
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &path, missing);
            }
        }
        let mut missing = Vec::new();
        walk(&<Cli as clap::CommandFactory>::command(), "", &mut missing);
        assert!(missing.is_empty(), "undescribed in --help:\n{}", missing.join("\n"));
    }

    /// The examples of every `--help` parse as shown.
    #[test]
    fn every_example_in_the_help_parses() {
        use clap::Parser;
        fn examples(cmd: &clap::Command, out: &mut Vec<String>) {
            let help = [cmd.get_after_help(), cmd.get_after_long_help()].into_iter().flatten().map(|h| h.to_string());
            for text in help {
                for line in text.lines() {
                    // Examples are indented; prose that wraps onto "fomo-eval ..." is not.
                    if let Some(rest) = line.strip_prefix("  ").and_then(|l| l.trim_start().strip_prefix("fomo-eval ")) {
                        out.push(rest.split(" #").next().unwrap().split(['|', '>']).next().unwrap().trim_end_matches('\\').to_string());
                    }
                }
            }
            cmd.get_subcommands().for_each(|sub| examples(sub, out));
        }
        let mut found = Vec::new();
        examples(&<Cli as clap::CommandFactory>::command(), &mut found);
        assert!(found.len() > 20, "{found:?}");
        let failed: Vec<String> = found
            .iter()
            .filter(|cmd| !cmd.ends_with(' ') && !cmd.contains('$'))
            .filter_map(|cmd| {
                let argv: Vec<&str> = std::iter::once("fomo-eval").chain(cmd.split_whitespace()).collect();
                Cli::try_parse_from(&argv).err().filter(|e| e.use_stderr()).map(|e| format!("{cmd}: {}", one_line(&e)))
            })
            .collect();
        assert!(failed.is_empty(), "help examples that do not parse:\n{}", failed.join("\n"));
    }

    #[test]
    fn errors_keep_clap_suggestions_on_one_line() {
        use clap::Parser;
        let line = |argv: &[&str]| one_line(&Cli::try_parse_from([&["fomo-eval"], argv].concat()).err().unwrap());
        let typo = line(&["run", "libero-goal", "--trail", "2"]);
        assert!(typo.starts_with("error: unexpected argument '--trail' found;") && typo.contains("'--trials'"), "{typo}");
        assert!(typo.ends_with("; see --help") && !typo.contains('\n') && !typo.contains("Usage"), "{typo}");
        let sub = line(&["run", "libero-goal", "--reset-schedul", "rebuild"]);
        assert!(sub.contains("'--reset-schedule'"), "{sub}");
    }

    /// Every `fomo-eval ...` line of README.md's and docs/*.md's shell blocks parses as written
    /// (placeholders such as CKPT are values; a removed flag or a renamed command fails here).
    #[test]
    fn every_command_shown_in_the_docs_parses() {
        use clap::Parser;
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let mut files = vec![root.join("README.md")];
        let mut docs: Vec<_> = std::fs::read_dir(root.join("docs")).unwrap().flatten().map(|e| e.path()).collect();
        docs.sort();
        files.extend(docs.into_iter().filter(|p| p.extension().is_some_and(|e| e == "md")));
        let mut checked = 0;
        let mut failed = Vec::new();
        for file in &files {
            let text = std::fs::read_to_string(file).unwrap();
            let mut in_shell = false;
            for (n, line) in text.lines().enumerate() {
                let t = line.trim();
                if t.starts_with("```") {
                    in_shell = !in_shell && (t == "```sh" || t == "```bash" || t == "```console");
                    continue;
                }
                let Some(cmd) = t.strip_prefix("$ ").unwrap_or(t).strip_prefix("fomo-eval ").filter(|_| in_shell) else { continue };
                // The command alone: no trailing comment, pipe, redirection or `||`. A line with a
                // shell variable is a loop's body: its values are not known here.
                let cmd = cmd.split(" #").next().unwrap();
                if cmd.contains('$') {
                    continue;
                }
                let cmd = cmd.split(['|', '>', ';']).next().unwrap().split(" &&").next().unwrap().trim_end_matches('\\');
                let argv: Vec<&str> = std::iter::once("fomo-eval").chain(cmd.split_whitespace()).collect();
                checked += 1;
                if let Err(e) = Cli::try_parse_from(&argv) {
                    if e.use_stderr() {
                        failed.push(format!("{}:{}: {cmd}: {}", file.display(), n + 1, one_line(&e)));
                    }
                }
            }
        }
        assert!(checked > 40, "only {checked} commands found");
        assert!(failed.is_empty(), "commands shown that do not parse:\n{}", failed.join("\n"));
    }

    #[test]
    fn completion_scripts_know_every_command_and_the_flags_of_run() {
        for shell in [clap_complete::Shell::Bash, clap_complete::Shell::Zsh, clap_complete::Shell::Fish] {
            let script = String::from_utf8(completion_script(shell)).unwrap();
            // Flags without their dashes: fish writes `-l resume`.
            for word in ["run", "merge", "slurm", "completions", "resume", "shard", "record-episodes"] {
                assert!(script.contains(word), "{shell}: no {word}");
            }
        }
    }

    /// bash itself completes with the script: its completion function called as bash calls it
    /// (COMP_WORDS, COMP_CWORD; arguments: command, current word, previous word).
    #[test]
    fn bash_completes_subcommands_and_their_flags() {
        let dir = tempfile::tempdir().unwrap();
        let script = dir.path().join("fomo-eval.bash");
        std::fs::write(&script, completion_script(clap_complete::Shell::Bash)).unwrap();
        let complete = |words: &[&str]| {
            let line = words.join(" ");
            let driver = format!(
                "source {}; COMP_WORDS=({line}); COMP_CWORD={}; COMP_LINE='{line}'; COMP_POINT=${{#COMP_LINE}}; \
                 _fomo__eval fomo-eval '{}' '{}'; printf '%s\\n' \"${{COMPREPLY[@]}}\"",
                script.display(),
                words.len() - 1,
                words[words.len() - 1],
                words[words.len() - 2]
            );
            let o = std::process::Command::new("bash").args(["--norc", "-c", &driver]).output().unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            String::from_utf8(o.stdout).unwrap().lines().map(str::to_string).collect::<Vec<_>>()
        };
        assert_eq!(complete(&["fomo-eval", "run", "--rec"]), ["--record", "--record-episodes"]);
        assert!(complete(&["fomo-eval", "ni"]).contains(&"nightly".to_string()));
        assert!(complete(&["fomo-eval", "policy", "in"]).contains(&"init-demo".to_string()));
    }

    /// zsh's own completion system completes with the script: an interactive zsh under a
    /// pseudo-terminal, the line typed and TAB pressed (tests/support/zsh_complete.zsh).
    #[test]
    fn zsh_completes_subcommands_and_their_flags() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("_fomo-eval"), completion_script(clap_complete::Shell::Zsh)).unwrap();
        let driver = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/support/zsh_complete.zsh");
        let complete = |line: &str| {
            // `timeout`: a zsh that never finishes its completion would block the read forever.
            let o =
                std::process::Command::new("timeout").args(["60", "zsh", "-f"]).arg(&driver).arg(dir.path()).arg(line).output().unwrap();
            // 127: no zsh (a test package: bash scripts/setup.sh --with-test-packages installs it).
            assert!(o.status.success(), "zsh exited {:?}: {}", o.status.code(), String::from_utf8_lossy(&o.stderr));
            let mut m: Vec<String> = String::from_utf8(o.stdout).unwrap().lines().map(str::to_string).collect();
            m.sort();
            m
        };
        assert_eq!(complete("fomo-eval run --rec"), ["--record", "--record-episodes"]);
        assert!(complete("fomo-eval ni").contains(&"nightly".to_string()));
        assert!(complete("fomo-eval policy in").contains(&"init-demo".to_string()));
    }
}
