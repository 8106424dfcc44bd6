//! `fomo-eval policy train`: FoMoVLA trained natively in tch on LIBERO-layout demonstrations,
//! written as an ordinary `fomovla-v1` checkpoint that `--policy fomovla:DIR` loads.
//!
//! What it optimizes: the action objective (GR00T's flow matching, `dit.rs`), and with
//! `foresight` the paper's foresight objective (the foresight decoder's prediction of the frame T
//! steps ahead against an EMA teacher of the vision tower, `foresight.rs`). The point-track branch
//! is not built yet (docs/fomovla.md, "Training", says so).
//! Every random draw (which samples, their noise, their flow times) comes from a stream seeded by
//! (seed, step), so a run and a resumed run compute the same steps.
//!
//! Output directory: the checkpoint files at the top (config.json, tokenizer.json,
//! dataset_statistics.json, model.safetensors), and `train/` beside them: `state.json` (options,
//! data, step), `optimizer.safetensors` (AdamW's moments), `log.jsonl` (every step's loss terms),
//! `loss.svg`.

pub mod data;
pub mod foresight;
pub mod optim;
mod plot;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use self::data::Demo;
use self::foresight::Teacher;
use self::optim::{AdamW, AdamWConfig};
use super::config::FomoVlaConfig;
use super::model::FomoVla;
use super::prompt::PromptBuilder;
use super::weights::Checkpoint;
use crate::image::Image;
use fomo_core::outputs::TaskDemos;
use fomo_core::policy_spec::TrainingScenes;
use fomo_core::rng::SplitMix64;
use fomo_policy::actions::{ActionStats, NormMode, Unnormalizer};

pub const STATE_FORMAT: &str = "fomo-eval/fomovla-train-v1";
/// The foresight teacher's weights, beside the optimizer's moments.
const TEACHER_FILE: &str = "teacher.safetensors";

/// Everything that decides what a training run computes; a resume must be given the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    pub steps: u64,
    pub batch: usize,
    pub warmup: u64,
    pub optimizer: AdamWConfig,
    /// Global gradient norm clipped to this.
    pub clip_grad_norm: f64,
    pub seed: u64,
    /// Rotate frames by 180° before the resize, as the LIBERO suites do at evaluation
    /// (`rotate_180` in their suite defaults): LIBERO's datasets store frames as rendered.
    pub rotate_180: bool,
    /// The foresight objective, when on (absent from the state of a run without it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub foresight: Option<ForesightOptions>,
}

/// The foresight branch: `weight * L_foresight` joins the loss (the paper's weight is 0.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForesightOptions {
    pub weight: f64,
    /// The EMA teacher's momentum (the paper's 0.999).
    pub momentum: f64,
}

/// What the weights start from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Init {
    /// A config (e.g. `harness/fomovla/presets/demo.json`): deterministic random weights from the
    /// seed, the demo tokenizer.
    Config(PathBuf),
    /// A `fomovla-v1` checkpoint directory: its weights and tokenizer (fine-tuning).
    Checkpoint(PathBuf),
}

/// One training file, as the run saw it: a resume refuses data that changed since.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataFile {
    pub path: PathBuf,
    pub bytes: u64,
    pub demos: usize,
    pub samples: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub format: String,
    pub step: u64,
    pub options: TrainOptions,
    pub init: Init,
    pub data: Vec<DataFile>,
}

/// One optimizer step's record (a line of `train/log.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepLog {
    /// 1-based: the number of updates taken after this step.
    pub step: u64,
    pub lr: f64,
    /// The total objective: `loss_action + weight * loss_foresight`.
    pub loss: f64,
    pub loss_action: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss_foresight: Option<f64>,
    /// The global gradient norm before clipping.
    pub grad_norm: f64,
    pub seconds: f64,
}

/// What the trainer tells its caller (the binary draws the progress bar from these).
pub enum Event<'a> {
    Started { from_step: u64, steps: u64, demos: usize, samples: usize },
    Step(&'a StepLog),
    Saved { step: u64 },
}

pub struct TrainRequest<'a> {
    pub data: &'a [PathBuf],
    pub init: Init,
    pub out: &'a Path,
    pub options: TrainOptions,
    /// Write the checkpoint and training state every this many steps (and at the end).
    pub save_every: u64,
    pub resume: bool,
    pub device: Device,
}

struct Loaded {
    config: FomoVlaConfig,
    tokenizer: String,
    model: FomoVla,
}

/// The model to train from `init` and its `config` ([`config_of`]), with the foresight decoder
/// when the foresight objective trains it, without any other optional head (a checkpoint must not
/// carry heads that were never trained).
fn load_init(init: &Init, mut config: FomoVlaConfig, stats: &ActionStats, device: Device, seed: u64, foresight: bool) -> Result<Loaded> {
    let (tokenizer, weights) = match init {
        Init::Config(_) => (super::demo::DEMO_TOKENIZER.to_string(), None),
        Init::Checkpoint(dir) => {
            let file = dir.join("tokenizer.json");
            (std::fs::read_to_string(&file).with_context(|| format!("cannot read {}", file.display()))?, Some(dir))
        }
    };
    let heads: &[&str] = if foresight {
        if config.heads.is_none() {
            bail!("the foresight objective trains the foresight decoder: its config needs a `heads` section (as presets/demo.json has)");
        }
        if config.layout.num_foresight_tokens == 0 {
            bail!("the foresight objective needs foresight tokens (layout.num_foresight_tokens > 0)");
        }
        &[super::heads::DECODER]
    } else {
        config.heads = None;
        &[]
    };
    config.actions.dataset = stats.dataset.clone();
    let tok: tokenizers::Tokenizer = tokenizer.parse().map_err(|e| anyhow!("tokenizer: {e}"))?;
    let prompt = PromptBuilder::new(tok, &config.prompt, &config.layout)?;
    let model = match weights {
        None => super::demo::random_model_with(config.clone(), prompt, stats, device, seed, heads)?,
        Some(dir) => {
            let mut m = FomoVla::build(config.clone(), prompt, stats, device, heads)?;
            Checkpoint::open_dir(dir)?.load_strict(&mut m.vs).with_context(|| format!("loading {}", dir.display()))?;
            m
        }
    };
    Ok(Loaded { config, tokenizer, model })
}

/// The statistics of the training actions in the model's convention before normalization (the
/// gripper already in its 0/1 form), named after the data.
fn statistics(config: &FomoVlaConfig, demos: &[Demo], name: &str) -> Result<ActionStats> {
    let g = config.actions.gripper_index;
    let rows: Vec<Vec<f64>> = demos
        .iter()
        .flat_map(|d| d.actions.iter())
        .map(|a| {
            let mut a = a.clone();
            if let Some(g) = g {
                a[g] = config
                    .actions
                    .gripper
                    .from_env(a[g])
                    .ok_or_else(|| anyhow!("the gripper convention {:?} cannot be trained", config.actions.gripper))?;
            }
            Ok(a)
        })
        .collect::<Result<_>>()?;
    let normalized: Vec<bool> = config.actions.normalization.iter().map(|m| *m != NormMode::None).collect();
    ActionStats::from_actions(name, &rows, &normalized)
}

/// A name for the statistics and the checkpoint's `training_data`: each file as SUITE/FILE_STEM.
fn data_names(files: &[PathBuf]) -> Vec<String> {
    files
        .iter()
        .map(|f| {
            let stem = f.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            match f.parent().and_then(|p| p.file_name()) {
                Some(dir) => format!("{}/{stem}", dir.to_string_lossy()),
                None => stem,
            }
        })
        .collect()
}

/// The scenes each file's demonstrations start from, read from the `demos.json` beside its suite
/// folder (`OUT/demos.json` for `OUT/SUITE/TASK_demo.hdf5`). A file without one (LIBERO's released
/// datasets) adds nothing: where its scenes came from is not known here.
fn training_scenes(files: &[PathBuf]) -> Result<Vec<TrainingScenes>> {
    let mut out = Vec::new();
    for f in files {
        let Some(index) = f.parent().and_then(Path::parent).map(|d| d.join("demos.json")).filter(|p| p.is_file()) else { continue };
        let text = std::fs::read_to_string(&index).with_context(|| format!("cannot read {}", index.display()))?;
        let entries: Vec<TaskDemos> =
            serde_json::from_str(&text).with_context(|| format!("{} is not a fomo-eval demos.json", index.display()))?;
        let same = |e: &TaskDemos| {
            e.file.as_ref().is_some_and(|p| p.file_name() == f.file_name())
                && f.parent().and_then(Path::file_name) == Some(e.suite.as_ref())
        };
        if let Some(e) = entries.into_iter().find(same) {
            out.push(TrainingScenes { suite: e.suite, task_name: e.task_name, scenes: e.scenes, seed: e.seed, trials: e.trials });
        }
    }
    Ok(out)
}

/// One step's inputs, drawn from the step's own stream.
struct Sample {
    images: Vec<Vec<Image>>,
    /// The frames one action chunk (T steps) ahead, the last frame near a demonstration's end:
    /// the foresight objective's inputs to the teacher.
    future: Option<Vec<Vec<Image>>>,
    instructions: Vec<String>,
    actions: Tensor,
    noise: Tensor,
    t: Tensor,
}

struct Dataset<'a> {
    demos: &'a [Demo],
    /// (demo, step) of every sample.
    index: Vec<(usize, usize)>,
    normalizer: Unnormalizer,
}

impl Dataset<'_> {
    fn draw(&self, config: &FomoVlaConfig, options: &TrainOptions, step: u64) -> Result<Sample> {
        let mut rng = SplitMix64::for_stream(options.seed, &format!("train/step/{step}"));
        let (h, w) = (config.processor.input_size[0] as usize, config.processor.input_size[1] as usize);
        let horizon = config.action_model.action_horizon;
        let dim = config.action_model.action_dim;
        let gripper = config.actions.gripper_index.map(|g| (g, config.actions.gripper));
        let (mut images, mut instructions, mut actions) = (Vec::new(), Vec::new(), Vec::new());
        let mut future = options.foresight.map(|_| Vec::new());
        for _ in 0..options.batch {
            let (d, t) = self.index[(rng.next_u64() % self.index.len() as u64) as usize];
            let demo = &self.demos[d];
            let view = |k: usize| -> Vec<Image> {
                demo.frames.iter().map(|cam| cam[k].policy_view(options.rotate_180, h, w, config.processor.client_resize)).collect()
            };
            images.push(view(t));
            if let Some(f) = future.as_mut() {
                f.push(view((t + horizon).min(demo.len() - 1)));
            }
            instructions.push(demo.instruction.clone());
            for a in demo.chunk(t, horizon) {
                actions.extend(self.normalizer.normalize(a, gripper).with_context(|| demo.source.clone())?.into_iter().map(|v| v as f32));
            }
        }
        let b = options.batch as i64;
        let noise: Vec<f32> = (0..options.batch * horizon * dim).map(|_| rng.next_normal() as f32).collect();
        // GR00T's `sample_time`: s ~ Beta(1.5, 1) (inverse CDF: u^(2/3)), t = (0.999 - s) / 0.999.
        let t: Vec<f32> = (0..options.batch).map(|_| ((0.999 - rng.next_f64().powf(1.0 / 1.5)) / 0.999) as f32).collect();
        let shape = [b, horizon as i64, dim as i64];
        Ok(Sample {
            images,
            future,
            instructions,
            actions: Tensor::from_slice(&actions).view(shape),
            noise: Tensor::from_slice(&noise).view(shape),
            t: Tensor::from_slice(&t),
        })
    }
}

/// The model's variables in name order: the optimizer's and the checkpoint's order.
fn sorted_vars(model: &FomoVla) -> Vec<(String, Tensor)> {
    let mut named: Vec<(String, Tensor)> = model.vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

fn save_tensors(path: &Path, tensors: &[(String, Tensor)]) -> Result<()> {
    let tmp = path.with_extension("partial");
    let cpu: Vec<(String, Tensor)> = tensors.iter().map(|(n, t)| (n.clone(), t.to_device(Device::Cpu).to_kind(Kind::Float))).collect();
    Tensor::write_safetensors(&cpu, &tmp)?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

/// Trains, calling `on_event` for every step; returns the steps logged by this call. `on_event`
/// answering `Break` to a `Saved` event stops the run there (an interrupt: `--resume` goes on).
pub fn train(req: &TrainRequest, on_event: &mut dyn FnMut(Event) -> ControlFlow<()>) -> Result<Vec<StepLog>> {
    let opts = &req.options;
    if opts.batch == 0 || opts.steps == 0 || req.save_every == 0 {
        bail!("--batch, --steps and --save-every must be positive");
    }
    let state_dir = req.out.join("train");
    let state_file = state_dir.join("state.json");
    let previous: Option<TrainState> = if req.resume {
        let text =
            std::fs::read_to_string(&state_file).with_context(|| format!("--resume: no training state at {}", state_file.display()))?;
        Some(serde_json::from_str(&text).with_context(|| format!("{} is not a training state", state_file.display()))?)
    } else {
        if req.out.exists() && std::fs::read_dir(req.out)?.next().is_some() {
            bail!("{} exists and is not empty; choose a new directory, or --resume a training run there", req.out.display());
        }
        None
    };
    let files = data::find_files(req.data)?;
    let base = config_of(&req.init)?;
    let mut demos = Vec::new();
    let mut described = Vec::new();
    for f in &files {
        let these = data::read_file(f, &base.cameras)?;
        described.push(DataFile {
            path: f.clone(),
            bytes: std::fs::metadata(f)?.len(),
            demos: these.len(),
            samples: these.iter().map(Demo::len).sum(),
        });
        demos.extend(these);
    }
    if let Some(p) = &previous {
        refuse_changed_run(p, opts, &req.init, &described)?;
    }
    let names = data_names(&files);
    let dataset_name = if names.len() == 1 { names[0].clone() } else { format!("{} files ({} ...)", names.len(), names[0]) };
    let stats = statistics(&base, &demos, &dataset_name)?;
    let Loaded { mut config, tokenizer, mut model } = load_init(&req.init, base, &stats, req.device, opts.seed, opts.foresight.is_some())?;
    config.training_data = names;
    config.training_scenes = training_scenes(&files)?;
    let normalizer = Unnormalizer::per_dimension(&stats, &config.actions.normalization, config.actions.gripper_index)?;
    let index: Vec<(usize, usize)> = demos.iter().enumerate().flat_map(|(d, demo)| (0..demo.len()).map(move |t| (d, t))).collect();
    let dataset = Dataset { demos: &demos, index, normalizer };
    let vars = sorted_vars(&model);
    let mut opt = AdamW::new(opts.optimizer, &vars);
    let mut teacher = opts.foresight.map(|f| Teacher::from_student(&model, f.momentum)).transpose()?;
    let mut from = 0;
    if let Some(p) = &previous {
        Checkpoint::open_dir(req.out)?.load_strict(&mut model.vs).with_context(|| format!("--resume: loading {}", req.out.display()))?;
        let saved = Tensor::read_safetensors(state_dir.join("optimizer.safetensors"))?;
        opt.load_state(&saved, p.step)?;
        if let Some(t) = teacher.as_mut() {
            t.load_state(&Tensor::read_safetensors(state_dir.join(TEACHER_FILE))?).context("--resume: the foresight teacher")?;
        }
        from = p.step;
    }
    std::fs::create_dir_all(&state_dir).with_context(|| format!("cannot create {}", state_dir.display()))?;
    let log_file = state_dir.join("log.jsonl");
    let mut log = read_log(&log_file)?;
    log.retain(|l| l.step <= from);
    let _ = on_event(Event::Started { from_step: from, steps: opts.steps, demos: demos.len(), samples: dataset.index.len() });
    let mut this_call = Vec::new();
    let state = |step: u64| TrainState {
        format: STATE_FORMAT.into(),
        step,
        options: opts.clone(),
        init: req.init.clone(),
        data: described.clone(),
    };
    for step in from..opts.steps {
        let started = std::time::Instant::now();
        let s = dataset.draw(&config, opts, step)?;
        let images: Vec<Vec<&Image>> = s.images.iter().map(|set| set.iter().collect()).collect();
        let instructions: Vec<&str> = s.instructions.iter().map(String::as_str).collect();
        let inputs = model.inputs(&images, &instructions)?;
        let targets = match (&teacher, &s.future) {
            (Some(teacher), Some(future)) => {
                let future: Vec<Vec<&Image>> = future.iter().map(|set| set.iter().collect()).collect();
                Some(teacher.targets(&model, &model.pixels(&future)?))
            }
            _ => None,
        };
        for (_, v) in &vars {
            let mut g = v.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        let losses = model.losses(&inputs, &s.actions, &s.noise, &s.t, targets.as_ref())?;
        let loss = match (&losses.foresight, opts.foresight) {
            (Some(f), Some(o)) => &losses.action + f * o.weight,
            _ => losses.action.shallow_clone(),
        };
        let value = loss.double_value(&[]);
        if !value.is_finite() {
            bail!("the loss became {value} at step {}; lower --lr or raise --warmup", step + 1);
        }
        loss.backward();
        let grad_norm = AdamW::clip_grad_norm(&vars, opts.clip_grad_norm);
        let lr = opts.optimizer.lr * optim::lr_factor(step, opts.warmup, opts.steps);
        opt.step(&vars, lr)?;
        if let Some(t) = teacher.as_mut() {
            t.update(&model)?;
        }
        let entry = StepLog {
            step: step + 1,
            lr,
            loss: value,
            loss_action: losses.action.double_value(&[]),
            loss_foresight: losses.foresight.as_ref().map(|f| f.double_value(&[])),
            grad_norm,
            seconds: started.elapsed().as_secs_f64(),
        };
        let _ = on_event(Event::Step(&entry));
        log.push(entry.clone());
        this_call.push(entry);
        if (step + 1) % req.save_every == 0 || step + 1 == opts.steps {
            save(req.out, &config, &tokenizer, &stats, &model, &opt, teacher.as_ref(), &state(step + 1), &log)?;
            if on_event(Event::Saved { step: step + 1 }).is_break() {
                break;
            }
        }
    }
    Ok(this_call)
}

/// The config `init` names: the file itself, or the checkpoint's config.json.
fn config_of(init: &Init) -> Result<FomoVlaConfig> {
    let file = match init {
        Init::Config(f) => f.clone(),
        Init::Checkpoint(d) => d.join("config.json"),
    };
    FomoVlaConfig::from_json(&std::fs::read_to_string(&file).with_context(|| format!("cannot read {}", file.display()))?)
        .with_context(|| file.display().to_string())
}

/// A resume continues the same computation or nothing: every difference is named.
fn refuse_changed_run(p: &TrainState, opts: &TrainOptions, init: &Init, data: &[DataFile]) -> Result<()> {
    if p.format != STATE_FORMAT {
        bail!("--resume: the training state is {:?}, this fomo-eval writes {STATE_FORMAT:?}", p.format);
    }
    let mut diffs = Vec::new();
    if &p.options != opts {
        diffs.push(format!("options: saved {}, now {}", serde_json::to_string(&p.options)?, serde_json::to_string(opts)?));
    }
    if &p.init != init {
        diffs.push(format!("init: saved {:?}, now {:?}", p.init, init));
    }
    if p.data != data {
        diffs.push("the training data (files, sizes or demonstrations) changed".into());
    }
    if !diffs.is_empty() {
        bail!("--resume would not continue the same run:\n  {}", diffs.join("\n  "));
    }
    Ok(())
}

fn read_log(path: &Path) -> Result<Vec<StepLog>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).with_context(|| format!("{}: bad line {l:?}", path.display())))
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn save(
    out: &Path,
    config: &FomoVlaConfig,
    tokenizer: &str,
    stats: &ActionStats,
    model: &FomoVla,
    opt: &AdamW,
    teacher: Option<&Teacher>,
    state: &TrainState,
    log: &[StepLog],
) -> Result<()> {
    let dir = out.join("train");
    save_tensors(&out.join("model.safetensors"), &sorted_vars(model))?;
    save_tensors(&dir.join("optimizer.safetensors"), &opt.state())?;
    if let Some(t) = teacher {
        save_tensors(&dir.join(TEACHER_FILE), &t.state())?;
    }
    write_atomic(&out.join("config.json"), serde_json::to_string_pretty(config)?.as_bytes())?;
    write_atomic(&out.join("tokenizer.json"), tokenizer.as_bytes())?;
    write_atomic(&out.join("dataset_statistics.json"), serde_json::to_string_pretty(&stats.to_json())?.as_bytes())?;
    let mut lines = String::new();
    for l in log {
        lines.push_str(&serde_json::to_string(l)?);
        lines.push('\n');
    }
    write_atomic(&dir.join("log.jsonl"), lines.as_bytes())?;
    write_atomic(&dir.join("loss.svg"), plot::loss_svg(log).as_bytes())?;
    // Last: a state file names a step whose weights and moments are already on disk.
    write_atomic(&dir.join("state.json"), serde_json::to_string_pretty(state)?.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdf5_metno as hdf5;

    /// A LIBERO-layout file written with the HDF5 library itself: `demos` demonstrations of
    /// `len` steps, 32x32 frames whose lit half shows the phase (left, then right), actions of
    /// the phase (the arm moving one way then the other, the gripper closing half-way).
    pub(crate) fn write_demo_file(path: &Path, instruction: &str, demos: usize, len: usize) {
        let f = hdf5::File::create(path).unwrap();
        let data = f.create_group("data").unwrap();
        let info = serde_json::json!({ "language_instruction": instruction }).to_string();
        let attr = data.new_attr::<hdf5::types::VarLenUnicode>().create("problem_info").unwrap();
        attr.write_scalar(&info.parse::<hdf5::types::VarLenUnicode>().unwrap()).unwrap();
        for d in 0..demos {
            let g = data.create_group(&format!("demo_{d}")).unwrap();
            let mut actions = Vec::new();
            let mut frames = Vec::new();
            for t in 0..len {
                let phase = t as f64 / len as f64;
                let grip = if phase < 0.5 { -1.0 } else { 1.0 };
                actions.extend([if phase < 0.5 { 0.6 } else { -0.6 }, 0.1 * d as f64, 0.0, 0.0, 0.0, 0.05, grip]);
                for y in 0..32 {
                    for x in 0..32 {
                        // The half of the picture that is lit tells the phase apart.
                        let lit = (x < 16) == (phase < 0.5) && y / 8 == t % 4;
                        frames.extend([if lit { 250u8 } else { 20 }, (4 * y) as u8, (4 * x) as u8]);
                    }
                }
            }
            g.new_dataset::<f64>().shape([len, 7]).create("actions").unwrap().write_raw(&actions).unwrap();
            g.new_dataset::<u8>().shape([len, 32, 32, 3]).create("obs/agentview_rgb").unwrap().write_raw(&frames).unwrap();
        }
    }

    fn request<'a>(data: &'a [PathBuf], out: &'a Path, steps: u64, resume: bool) -> TrainRequest<'a> {
        let preset = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/presets/demo.json")).to_path_buf();
        TrainRequest {
            data,
            init: Init::Config(preset),
            out,
            options: TrainOptions {
                steps,
                batch: 4,
                warmup: 2,
                optimizer: AdamWConfig { lr: 3e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 },
                clip_grad_norm: 1.0,
                seed: 5,
                rotate_180: true,
                foresight: None,
            },
            save_every: 3,
            resume,
            device: Device::Cpu,
        }
    }

    /// The CPU preset of `make train-cpu` is a valid config that builds and trains.
    #[test]
    fn the_cpu_preset_builds() {
        let preset = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/presets/cpu.json")).to_path_buf();
        let config = config_of(&Init::Config(preset.clone())).unwrap();
        assert_eq!((config.processor.input_size, config.processor.min_pixels), ([128, 128], 128 * 128), "16 image tokens per frame");
        let stats = ActionStats::from_actions("t", &[vec![0.0; 7], vec![1.0; 7]], &[true, true, true, true, true, true, false]).unwrap();
        let model = load_init(&Init::Config(preset), config, &stats, Device::Cpu, 0, false).unwrap().model;
        let img = Image::from_bytes(128, 128, vec![90; 128 * 128 * 3]);
        let inputs = model.inputs(&[vec![&img]], &["pick up the ketchup"]).unwrap();
        assert_eq!(inputs.grid, (4, 4));
        let zeros = Tensor::zeros([1, 8, 7], (Kind::Float, Device::Cpu));
        let losses = model.losses(&inputs, &zeros, &zeros.ones_like(), &Tensor::from_slice(&[0.5f32]), None).unwrap();
        assert!(losses.action.double_value(&[]).is_finite());
    }

    /// One synthetic file (2 demonstrations of 12 steps) under `dir/libero_test/`; the data is `dir`.
    fn demo_data(dir: &Path) -> (PathBuf, Vec<PathBuf>) {
        let file = dir.join("libero_test").join("put_the_bowl_on_the_plate_demo.hdf5");
        std::fs::create_dir_all(file.parent().unwrap()).unwrap();
        write_demo_file(&file, "put the bowl on the plate", 2, 12);
        (file, vec![dir.to_path_buf()])
    }

    fn quiet(_: Event) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }

    /// With the foresight objective: both terms are logged and fall, the checkpoint keeps the
    /// trained foresight decoder (and no other head) and loads with it, the teacher follows the
    /// student by its momentum, and a run interrupted and resumed ends with the same weights and
    /// the same teacher.
    #[test]
    fn foresight_objective_trains_the_decoder_and_resumes_exactly() {
        let tmp = tempfile::tempdir().unwrap();
        let (_, data) = demo_data(tmp.path());
        // The demo preset at 64x64 (16 image tokens): the objective's arithmetic, a quarter the time.
        let mut small: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/presets/demo.json")).unwrap()).unwrap();
        small["processor"]["input_size"] = serde_json::json!([64, 64]);
        small["processor"]["min_pixels"] = serde_json::json!(64 * 64);
        let preset = tmp.path().join("small.json");
        std::fs::write(&preset, small.to_string()).unwrap();
        fn with_foresight<'a>(mut r: TrainRequest<'a>, preset: &Path) -> TrainRequest<'a> {
            r.init = Init::Config(preset.to_path_buf());
            r.options.foresight = Some(ForesightOptions { weight: 0.1, momentum: 0.9 });
            r
        }

        let long = tmp.path().join("long");
        let log = train(&with_foresight(request(&data, &long, 50, false), &preset), &mut quiet).unwrap();
        let mean = |s: &[StepLog], f: fn(&StepLog) -> f64| s.iter().map(f).sum::<f64>() / s.len() as f64;
        let term = |l: &StepLog| l.loss_foresight.expect("the foresight term is logged");
        let (first, last) = (mean(&log[..10], term), mean(&log[log.len() - 10..], term));
        eprintln!("foresight loss: first 10 steps {first:.4}, last 10 {last:.4}");
        assert!(last < 0.75 * first, "the foresight loss did not fall: {first} -> {last}");
        let action = |l: &StepLog| l.loss_action;
        assert!(mean(&log[log.len() - 10..], action) < 0.75 * mean(&log[..10], action), "the action loss did not fall");
        assert!(log.iter().all(|l| (l.loss - (l.loss_action + 0.1 * term(l))).abs() < 1e-5 * l.loss.max(1.0)));
        let trained = FomoVla::load(&long, Device::Cpu, Kind::Float).expect("a checkpoint with its foresight decoder loads");
        assert!(trained.has_heads());
        let names = Checkpoint::open_dir(&long).unwrap().tensors.into_keys().collect::<Vec<_>>();
        assert!(names.iter().any(|n| n.starts_with("foresight_decoder.")));
        assert!(
            !names.iter().any(|n| n.starts_with("track_projector.") || n.starts_with("visibility_head.")),
            "untrained heads are not saved"
        );

        // The teacher (its state shares storage with it: copies): a copy at the start, then m * teacher + (1 - m) * student after each step.
        let mut teacher = Teacher::from_student(&trained, 0.9).unwrap();
        let name = format!("{}.visual.patch_embed.proj.bias", crate::model::VLM_PREFIX);
        let value = |vs: &tch::nn::VarStore| vs.variables()[&name].copy();
        let (student, start) = (value(&trained.vs), teacher.state().into_iter().find(|(n, _)| *n == name).unwrap().1.copy());
        assert!(student.equal(&start), "the teacher starts as the student's tower");
        tch::no_grad(|| {
            let _ = trained.vs.variables()[&name].shallow_clone().g_add_scalar_(1.0);
        });
        teacher.update(&trained).unwrap();
        let followed = teacher.state().into_iter().find(|(n, _)| *n == name).unwrap().1;
        assert!((followed - (&start + 0.1)).abs().max().double_value(&[]) < 1e-6);

        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        train(&with_foresight(request(&data, &a, 6, false), &preset), &mut quiet).unwrap();
        let stop_at_3 =
            &mut |e: Event| if matches!(e, Event::Saved { step: 3 }) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) };
        assert_eq!(train(&with_foresight(request(&data, &b, 6, false), &preset), stop_at_3).unwrap().len(), 3);
        assert!(
            train(&request(&data, &b, 6, true), &mut quiet).unwrap_err().to_string().contains("options"),
            "a resume without the foresight objective is refused"
        );
        assert_eq!(train(&with_foresight(request(&data, &b, 6, true), &preset), &mut quiet).unwrap().len(), 3);
        for f in ["model.safetensors", "train/optimizer.safetensors", "train/teacher.safetensors"] {
            assert!(std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(), "{f} differs after a resume");
        }
    }

    /// The loss falls on a handful of samples, the same seed writes the same bytes, and a run
    /// interrupted after a save and resumed ends with the same weights as one that was not.
    #[test]
    fn training_lowers_the_loss_is_deterministic_and_resumes_exactly() {
        let tmp = tempfile::tempdir().unwrap();
        let (file, data) = demo_data(tmp.path());

        let long = tmp.path().join("long");
        let log = train(&request(&data, &long, 120, false), &mut quiet).unwrap();
        let mean = |s: &[StepLog]| s.iter().map(|l| l.loss_action).sum::<f64>() / s.len() as f64;
        let (first, last) = (mean(&log[..10]), mean(&log[log.len() - 10..]));
        eprintln!("action loss: first 10 steps {first:.4}, last 10 {last:.4}");
        assert!(last < 0.75 * first, "the action loss did not fall: {first} -> {last}");
        let cfg: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(long.join("config.json")).unwrap()).unwrap();
        assert_eq!(cfg["training_data"], serde_json::json!(["libero_test/put_the_bowl_on_the_plate_demo"]));
        assert!(cfg.get("heads").is_none_or(|h| h.is_null()), "untrained heads are not saved");
        let stats = ActionStats::load(&long.join("dataset_statistics.json"), None).unwrap();
        assert_eq!((stats.min[0], stats.max[0], stats.min[6], stats.max[6]), (-0.6, 0.6, 0.0, 1.0));
        let logged = read_log(&long.join("train/log.jsonl")).unwrap();
        // serde_json reads floats back to within an ulp or so.
        assert_eq!(logged.len(), log.len());
        assert!(logged.iter().zip(&log).all(|(a, b)| a.step == b.step && (a.loss - b.loss).abs() < 1e-12 && (a.lr - b.lr).abs() < 1e-15));
        assert!(std::fs::read_to_string(long.join("train/loss.svg")).unwrap().contains("<polyline"));
        let trained = FomoVla::load(&long, Device::Cpu, Kind::Float).expect("the trained checkpoint loads as a fomovla-v1 checkpoint");

        // Closed over evaluation's own conversions: the first frame as a policy sees it, the chunk
        // un-normalized and its gripper converted; the trained model's first actions are nearer
        // the demonstrated ones than the same model's at initialisation.
        let demo = &data::read_file(&file, &["agentview".to_string()]).unwrap()[0];
        let req = request(&data, &long, 120, false);
        let base = config_of(&req.init).unwrap();
        let stats = statistics(&base, std::slice::from_ref(demo), "t").unwrap();
        let initial = load_init(&req.init, base, &stats, Device::Cpu, req.options.seed, false).unwrap().model;
        let view = demo.frames[0][0].policy_view(true, 224, 224, trained.config.processor.client_resize);
        let noise = Tensor::zeros([1, 8, 7], (Kind::Float, Device::Cpu));
        let error = |m: &FomoVla| {
            let chunk = m.act(&[vec![&view]], &[demo.instruction.as_str()], &noise).unwrap().remove(0).unwrap();
            chunk.iter().zip(demo.chunk(0, 8)).map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>()).sum::<f64>() / 8.0
        };
        let (before, after) = (error(&initial), error(&trained));
        eprintln!("first chunk's mean L1 error to the demonstration: initial {before:.3}, trained {after:.3}");
        // Measured 2.06 -> 1.15 (Intel Xeon) and 2.06 -> 1.46 (AMD EPYC: libtorch's CPU kernels
        // differ, and 120 steps amplify it); either is well below the bound.
        assert!(after < 0.8 * before, "training did not move the first actions toward the demonstration: {before} -> {after}");

        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        train(&request(&data, &a, 6, false), &mut quiet).unwrap();
        let stop_at_3 =
            &mut |e: Event| if matches!(e, Event::Saved { step: 3 }) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) };
        assert_eq!(train(&request(&data, &b, 6, false), stop_at_3).unwrap().len(), 3);
        assert!(train(&request(&data, &b, 6, false), &mut quiet).unwrap_err().to_string().contains("--resume"));
        let mut changed = request(&data, &b, 6, true);
        changed.options.seed = 6;
        assert!(train(&changed, &mut quiet).unwrap_err().to_string().contains("options"), "a resume with other options is refused");
        assert_eq!(train(&request(&data, &b, 6, true), &mut quiet).unwrap().len(), 3);
        for f in ["model.safetensors", "train/optimizer.safetensors"] {
            assert!(
                std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
                "{f} differs between an uninterrupted and a resumed run"
            );
        }
        // Step times differ; every loss term, rate and norm is the same.
        let untimed =
            |d: &Path| read_log(&d.join("train/log.jsonl")).unwrap().into_iter().map(|l| StepLog { seconds: 0.0, ..l }).collect::<Vec<_>>();
        assert_eq!(untimed(&a), untimed(&b));
    }
}
