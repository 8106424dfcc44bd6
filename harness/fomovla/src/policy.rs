//! `--policy fomovla:DIR`: the native model behind the harness's [`Policy`] boundary.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Result};
use tch::{Device, Kind, Tensor};

use super::model::FomoVla;
use crate::image::Image;
use fomo_policy::builtin::observation_rng;
use fomo_policy::{ActionChunk, Observation, Policy, PolicySpec, PolicyVisuals};

type WithVisuals = (ActionChunk, Option<PolicyVisuals>);

/// Where and how the model runs.
#[derive(Debug, Clone)]
pub struct RuntimeOptions {
    pub device: Device,
    pub kind: Kind,
    /// Seeds the flow-matching noise; each observation's noise depends only on (seed, episode, step).
    pub noise_seed: u64,
    pub max_batch: usize,
    /// Keep every forward pass's stage times (`policy bench --stages`).
    pub log_stages: bool,
}

impl Default for RuntimeOptions {
    fn default() -> Self {
        RuntimeOptions { device: Device::Cpu, kind: Kind::Float, noise_seed: 0, max_batch: 8, log_stages: false }
    }
}

/// The libtorch device of `--device`; a CUDA device this libtorch cannot use is refused with what
/// fixes it.
pub fn tch_device(d: fomo_core::compute::Device) -> Result<Device> {
    use fomo_core::compute::Device as Spec;
    match d {
        Spec::Cpu => Ok(Device::Cpu),
        Spec::Auto => Ok(Device::cuda_if_available()),
        Spec::Cuda(n) if cuda_devices() <= n => bail!("--device {d}: {}", Libtorch::linked().why_no_cuda_device(n)),
        Spec::Cuda(n) => Ok(Device::Cuda(n)),
    }
}

fn cuda_devices() -> usize {
    if tch::Cuda::is_available() {
        tch::Cuda::device_count() as usize
    } else {
        0
    }
}

/// The set-up command that installs the CUDA libtorch (scripts/libtorch.sh) and relinks fomo-eval.
pub const CUDA_SETUP: &str = "make setup FOMO_TORCH=cuda";

/// The libtorch this process runs with, for `doctor` and `--device` errors.
pub struct Libtorch {
    /// Its `lib/` directory, from the loaded libtorch_cpu.so (Linux /proc/self/maps).
    pub dir: Option<std::path::PathBuf>,
    /// A CUDA build: libtorch_cuda.so is loaded.
    pub has_cuda: bool,
    /// libtorch_cuda.so lies beside libtorch_cpu.so but is not loaded: the binary was linked
    /// before the CUDA variant was installed there.
    pub cuda_not_linked: bool,
    /// CUDA devices it can use (0 without a GPU or without CUDA).
    pub cuda_devices: usize,
}

impl Libtorch {
    pub fn linked() -> Self {
        // Touch libtorch first so that it is mapped (it is loaded lazily by some linkers).
        let cuda_devices = cuda_devices();
        let maps = std::fs::read_to_string("/proc/self/maps").unwrap_or_default();
        let loaded = |lib: &str| -> Option<std::path::PathBuf> {
            maps.lines()
                .filter_map(|l| l.split_whitespace().nth(5))
                .find(|p| p.ends_with(&format!("/{lib}")))
                .and_then(|p| std::path::Path::new(p).parent().map(std::path::Path::to_path_buf))
        };
        let dir = loaded("libtorch_cpu.so");
        let has_cuda = loaded("libtorch_cuda.so").is_some();
        let cuda_not_linked = !has_cuda && dir.as_ref().is_some_and(|d| d.join("libtorch_cuda.so").exists());
        Libtorch { dir, has_cuda, cuda_not_linked, cuda_devices }
    }

    fn dir_text(&self) -> String {
        self.dir.as_deref().map_or("location unknown".into(), |d| d.display().to_string())
    }

    /// Why `cuda:N` is not usable, with what fixes it: one line.
    pub fn why_no_cuda_device(&self, n: usize) -> String {
        if self.cuda_not_linked {
            format!(
                "{} holds a CUDA libtorch, but this fomo-eval was linked before it was installed (libtorch_cuda.so is not loaded); \
                 rebuild it: cargo build --release --locked",
                self.dir_text()
            )
        } else if !self.has_cuda {
            format!(
                "fomo-eval is linked with a CPU-only libtorch ({}, no libtorch_cuda.so); install the CUDA one and rebuild: \
                 {CUDA_SETUP} (docs/setup.md, \"CUDA\")",
                self.dir_text()
            )
        } else if self.cuda_devices == 0 {
            format!("no CUDA device: this CUDA libtorch ({}) sees 0 ({})", self.dir_text(), nvidia_driver())
        } else {
            format!("no CUDA device {n}: this CUDA libtorch sees {} (cuda:0..cuda:{})", self.cuda_devices, self.cuda_devices - 1)
        }
    }
}

/// The NVIDIA kernel driver, as /proc says: its version line, or that there is none.
pub fn nvidia_driver() -> String {
    match std::fs::read_to_string("/proc/driver/nvidia/version") {
        Ok(v) => v.lines().next().unwrap_or_default().split_whitespace().collect::<Vec<_>>().join(" "),
        Err(_) => "no NVIDIA driver: /proc/driver/nvidia/version does not exist".into(),
    }
}

/// The NVIDIA GPUs the driver lists (/proc/driver/nvidia/gpus/*/information, "Model:" lines).
pub fn nvidia_gpus() -> Vec<String> {
    let Ok(dirs) = std::fs::read_dir("/proc/driver/nvidia/gpus") else { return Vec::new() };
    let mut gpus: Vec<(String, String)> = dirs
        .flatten()
        .filter_map(|d| {
            let info = std::fs::read_to_string(d.path().join("information")).ok()?;
            let model = info.lines().find_map(|l| l.strip_prefix("Model:"))?.trim().to_string();
            Some((d.file_name().to_string_lossy().into_owned(), model))
        })
        .collect();
    gpus.sort();
    gpus.into_iter().map(|(bus, model)| format!("{model} ({bus})")).collect()
}

/// The libtorch kind of `--dtype`.
pub fn tch_kind(d: fomo_core::compute::Dtype) -> Kind {
    use fomo_core::compute::Dtype;
    match d {
        Dtype::F32 => Kind::Float,
        Dtype::Bf16 => Kind::BFloat16,
        Dtype::F16 => Kind::Half,
    }
}

pub struct FomoVlaPolicy {
    /// libtorch tensors may move between threads but not be shared; the runtime calls one batch
    /// at a time anyway.
    model: std::sync::Mutex<FomoVla>,
    spec: PolicySpec,
    dir: PathBuf,
    opts: RuntimeOptions,
}

impl FomoVlaPolicy {
    pub fn load(dir: &Path, opts: RuntimeOptions) -> Result<Self> {
        if !dir.is_dir() {
            bail!("FoMoVLA checkpoint directory {} does not exist (make one with `fomo-eval policy init-demo DIR`)", dir.display());
        }
        let model = FomoVla::load(dir, opts.device, opts.kind)?;
        Ok(Self::from_model(model, format!("fomovla:{}", dir.display()), dir, opts))
    }

    /// A config with random weights (`policy bench CONFIG.json`): for timing sizes no checkpoint exists for.
    pub fn random(config_file: &Path, opts: RuntimeOptions) -> Result<Self> {
        let text = std::fs::read_to_string(config_file).map_err(|e| anyhow!("cannot read {}: {e}", config_file.display()))?;
        let config = super::config::FomoVlaConfig::from_json(&text)?;
        let mut model = super::demo::random_model(config, opts.device, opts.noise_seed)?;
        model.set_kind(opts.kind)?;
        Ok(Self::from_model(model, format!("fomovla-random:{}", config_file.display()), config_file, opts))
    }

    fn from_model(mut model: FomoVla, name: String, dir: &Path, opts: RuntimeOptions) -> Self {
        if opts.log_stages {
            model.stage_log = Some(Default::default());
        }
        let c = model.config.clone();
        let spec = PolicySpec {
            name,
            cameras: c.cameras.clone(),
            image_size: c.processor.input_size,
            chunk_len: c.action_model.action_horizon,
            action_dim: c.action_model.action_dim,
            max_batch: opts.max_batch.max(1),
            resize: Some(c.processor.client_resize),
            training_data: c.training_data.clone(),
            training_scenes: c.training_scenes.clone(),
            runs_in_worker: false,
        };
        FomoVlaPolicy { model: std::sync::Mutex::new(model), spec, dir: dir.to_path_buf(), opts }
    }

    fn noise(&self, batch: &[Observation]) -> Tensor {
        let (t, d) = (self.spec.chunk_len, self.spec.action_dim);
        let mut values = Vec::with_capacity(batch.len() * t * d);
        for o in batch {
            let mut rng = observation_rng(self.opts.noise_seed, &o.episode, o.step);
            values.extend((0..t * d).map(|_| rng.next_normal() as f32));
        }
        Tensor::from_slice(&values).view([batch.len() as i64, t as i64, d as i64])
    }

    fn run(&self, batch: &[Observation], visuals: bool) -> Result<Vec<Result<WithVisuals>>> {
        let images: Vec<Vec<&Image>> = batch
            .iter()
            .map(|o| {
                self.spec
                    .cameras
                    .iter()
                    .map(|c| o.images.get(c).ok_or_else(|| anyhow!("observation lacks camera {c:?}")))
                    .collect::<Result<Vec<_>>>()
            })
            .collect::<Result<_>>()?;
        let instructions: Vec<&str> = batch.iter().map(|o| o.instruction.as_str()).collect();
        let model = self.model.lock().map_err(|_| anyhow!("a previous call panicked inside the model"))?;
        model.act_with_visuals(&images, &instructions, &self.noise(batch), visuals)
    }

    /// A batch that fails as a whole (one bad instruction, say) is retried one observation at a
    /// time, so only the bad observation's episode fails.
    fn run_each(&self, batch: &[Observation], visuals: bool) -> Vec<Result<WithVisuals>> {
        match self.run(batch, visuals) {
            Ok(chunks) => chunks,
            Err(_) if batch.len() > 1 => {
                batch.iter().map(|o| self.run(std::slice::from_ref(o), visuals).and_then(|mut r| r.remove(0))).collect()
            }
            Err(e) => vec![Err(e)],
        }
    }
}

impl Policy for FomoVlaPolicy {
    fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    fn act(&self, batch: &[Observation]) -> Vec<Result<ActionChunk>> {
        self.run_each(batch, false).into_iter().map(|r| r.map(|(c, _)| c)).collect()
    }

    /// The heads see the same forward pass as the actions, so the actions are those of `act`.
    fn act_with_visuals(&self, batch: &[Observation]) -> Vec<Result<WithVisuals>> {
        self.run_each(batch, true)
    }

    fn take_stage_times(&self) -> Vec<Vec<(&'static str, f64)>> {
        let Ok(model) = self.model.lock() else { return Vec::new() };
        let Some(log) = &model.stage_log else { return Vec::new() };
        let taken = std::mem::take(&mut *log.lock().expect("stage log"));
        taken.iter().map(|s| super::model::StageTimes::NAMES.into_iter().zip(s.values()).collect()).collect()
    }

    fn describe(&self) -> serde_json::Value {
        let Ok(model) = self.model.lock() else { return serde_json::Value::Null };
        let c = &model.config;
        serde_json::json!({
            "checkpoint": self.dir,
            "architecture": c.architecture,
            "layout": c.layout,
            "device": format!("{:?}", self.opts.device),
            "dtype": format!("{:?}", model.kind),
            "noise_seed": self.opts.noise_seed,
            "flow_steps": c.action_model.num_inference_timesteps,
            "statistics": c.actions.dataset,
            "parameters": model.vs.variables().values().map(|t| t.numel() as u64).sum::<u64>(),
            "visual_heads": model.has_heads(),
            "random_weights": crate::demo::has_random_weights(&self.dir),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn observation(trial: u32) -> Observation {
        let img = Image::from_bytes(224, 224, (0..224 * 224 * 3).map(|k| (k % 251) as u8).collect());
        Observation {
            episode: fomo_policy::EpisodeKey { suite: "t".into(), task_index: 0, trial, init_state_index: 0, seed: 0 },
            step: 0,
            instruction: "put the bowl on the stove".into(),
            images: [("agentview".to_string(), img)].into(),
            proprio: Default::default(),
        }
    }

    /// `policy bench --stages`: one entry of four stage times per call, only when asked for.
    #[test]
    fn stage_times_are_logged_per_call_only_when_asked() {
        let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/fomovla"));
        let timed = FomoVlaPolicy::load(dir, RuntimeOptions { log_stages: true, ..Default::default() }).unwrap();
        let batch = [observation(0), observation(1)];
        assert!(timed.act(&batch).iter().all(|r| r.is_ok()));
        assert!(timed.act(&batch[..1]).iter().all(|r| r.is_ok()));
        let calls = timed.take_stage_times();
        assert_eq!(calls.len(), 2);
        let names: Vec<&str> = calls[0].iter().map(|(n, _)| *n).collect();
        assert_eq!(names, ["inputs", "vision", "decoder", "action head"]);
        assert!(calls.iter().flatten().all(|(_, ms)| *ms > 0.0), "{calls:?}");
        assert!(timed.take_stage_times().is_empty(), "taken once");
        let plain = FomoVlaPolicy::load(dir, RuntimeOptions::default()).unwrap();
        plain.act(&batch[..1]);
        assert!(plain.take_stage_times().is_empty());
    }
}
