//! The whole FoMoVLA / StarVLA-GR00T inference path: images through the processor and vision tower,
//! the prompt through the tokenizer, image features and foresight tokens placed into the token
//! embeddings, the decoder under the layout's mask with DeepStack, and the flow-matching head on
//! the decoder's last states.

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use tch::{nn, Device, Kind, Tensor};

use super::config::FomoVlaConfig;
use super::dit::{Denoised, FlowMatchingHead};
use super::heads::{self, HeadOutput, Heads};
use super::layout::{self, Batch};
use super::processor::ImageProcessor;
use super::prompt::PromptBuilder;
use super::text::{TextModel, TextOutput};
use super::vision::{VisionOutput, VisionTower};
use super::weights::{optional_head, Checkpoint};
use crate::image::Image;
use fomo_policy::actions::{self, ActionStats, Unnormalizer};
use fomo_policy::{ActionChunk, CameraVisuals, PointTracks, PolicyVisuals};

/// The VLM's variables live under StarVLA's prefix; see docs/fomovla.md for the full name map.
pub const VLM_PREFIX: &str = "qwen_vl_interface.model.model";
pub const FORESIGHT: &str = "foresight_tokens";
pub const ACTION_MODEL: &str = "action_model";

pub struct FomoVla {
    pub config: FomoVlaConfig,
    pub vs: nn::VarStore,
    vision: VisionTower,
    text: TextModel,
    foresight: Option<Tensor>,
    head: FlowMatchingHead,
    /// Optional visualization heads (empty unless the checkpoint carries them).
    heads: Heads,
    processor: ImageProcessor,
    pub prompt: PromptBuilder,
    unnormalizer: Unnormalizer,
    pub device: Device,
    /// The VLM's compute dtype (the action head always runs in float32, as StarVLA does).
    pub kind: Kind,
    /// `policy bench --stages`: each forward pass's stage times, when enabled.
    pub stage_log: Option<std::sync::Mutex<Vec<StageTimes>>>,
}

/// Wall time of one forward pass per stage, in ms.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    /// Image processing, tokenization, layout (CPU, before any model op).
    pub inputs: f64,
    pub vision: f64,
    pub decoder: f64,
    /// The flow-matching head's Euler steps.
    pub action_head: f64,
}

impl StageTimes {
    pub const NAMES: [&'static str; 4] = ["inputs", "vision", "decoder", "action head"];

    pub fn values(&self) -> [f64; 4] {
        [self.inputs, self.vision, self.decoder, self.action_head]
    }
}

/// One batch's inputs on the model's device ([`FomoVla::inputs`]).
pub struct Inputs {
    pub batch: Batch,
    /// [images, patches, channels·patch²]: every sample's cameras in order.
    pixels: Tensor,
    /// (rows, cols) of each image's patch grid, before the merger.
    patches: (usize, usize),
    /// (rows, cols) of each image's token grid.
    pub grid: (usize, usize),
}

/// Processed images of one batch ([`FomoVla::pixels`]).
pub struct Pixels {
    /// [images, patches, channels·patch²]: every sample's cameras in order.
    values: Tensor,
    /// (rows, cols) of each image's patch grid, before the merger.
    patches: (usize, usize),
}

/// The training objectives' values on one batch ([`FomoVla::losses`]): scalars with gradients.
pub struct Losses {
    pub action: Tensor,
    pub foresight: Option<Tensor>,
}

/// Every stage's output of one batch; the intermediates exist for the parity tests.
#[cfg_attr(not(test), allow(dead_code))]
pub struct Forward {
    pub batch: Batch,
    pub vision: VisionOutput,
    pub text: TextOutput,
    pub denoised: Denoised,
    /// (rows, cols) of each image's token grid.
    pub grid: (usize, usize),
    /// Only when asked for and the checkpoint has heads.
    pub heads: Option<HeadOutput>,
}

impl FomoVla {
    /// Builds the (uninitialized) model for a config; `load` and `init-demo` fill it. `with_heads`:
    /// the optional heads to build (docs/fomovla.md), given the config has a `heads` section.
    pub fn build(config: FomoVlaConfig, prompt: PromptBuilder, stats: &ActionStats, device: Device, with_heads: &[&str]) -> Result<Self> {
        config.validate()?;
        if prompt.vocab_size() > config.text.vocab_size {
            bail!("the tokenizer has {} tokens, the embedding only {}", prompt.vocab_size(), config.text.vocab_size);
        }
        let unnormalizer = Unnormalizer::per_dimension(stats, &config.actions.normalization, config.actions.gripper_index)
            .with_context(|| format!("dataset statistics {:?}", stats.dataset))?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut vlm = root.clone();
        for part in VLM_PREFIX.split('.') {
            vlm = &vlm / part;
        }
        let vision = VisionTower::new(&vlm / "visual", &config.vision);
        let text = TextModel::new(&vlm / "language_model", &config.text);
        let k = config.layout.num_foresight_tokens as i64;
        let foresight = (k > 0).then(|| (&root / FORESIGHT).var("weight", &[k, config.text.hidden_size as i64], nn::Init::Const(0.0)));
        let head = FlowMatchingHead::new(&root / ACTION_MODEL, &config.action_model);
        let processor = ImageProcessor::new(&config.vision, &config.processor);
        let heads = match &config.heads {
            Some(hc) if !with_heads.is_empty() => {
                if with_heads.contains(&heads::DECODER) && k == 0 {
                    bail!("the checkpoint has a {} but no foresight tokens to decode", heads::DECODER);
                }
                let tokens = processor.tokens_per_image()? * config.cameras.len();
                Heads::new(&root, hc, config.text.hidden_size, tokens, with_heads)
            }
            _ => Heads::none(),
        };
        Ok(FomoVla {
            config,
            vs,
            vision,
            text,
            foresight,
            head,
            heads,
            processor,
            prompt,
            unnormalizer,
            device,
            kind: Kind::Float,
            stage_log: None,
        })
    }

    /// Loads a checkpoint directory: config.json, tokenizer.json, dataset_statistics.json and the
    /// safetensors weights (memory-mapped, strict).
    pub fn load(dir: &Path, device: Device, kind: Kind) -> Result<Self> {
        let read =
            |name: &str| std::fs::read_to_string(dir.join(name)).with_context(|| format!("cannot read {}", dir.join(name).display()));
        let config = FomoVlaConfig::from_json(&read("config.json")?).with_context(|| format!("{}", dir.join("config.json").display()))?;
        let prompt = PromptBuilder::load(&dir.join("tokenizer.json"), &config.prompt, &config.layout)?;
        let stats = ActionStats::load(&dir.join("dataset_statistics.json"), Some(&config.actions.dataset))?;
        let ckpt = Checkpoint::open_dir(dir)?;
        let present = heads::RUNNABLE.into_iter().filter(|h| ckpt.tensors.keys().any(|n| optional_head(n) == Some(*h))).collect::<Vec<_>>();
        let mut model = Self::build(config, prompt, &stats, device, &present)?;
        ckpt.load_strict(&mut model.vs).with_context(|| format!("loading {}", dir.display()))?;
        model.set_kind(kind)?;
        Ok(model)
    }

    /// Casts the VLM to `kind` (float32 or bfloat16); the action and visualization heads stay float32.
    pub fn set_kind(&mut self, kind: Kind) -> Result<()> {
        if !matches!(kind, Kind::Float | Kind::BFloat16 | Kind::Half) {
            bail!("unsupported compute dtype {kind:?} (float32, bfloat16, float16)");
        }
        tch::no_grad(|| {
            for (name, mut var) in self.vs.variables() {
                if !name.starts_with(ACTION_MODEL) && optional_head(&name).is_none() {
                    var.set_data(&var.to_kind(kind));
                }
            }
        });
        self.kind = kind;
        Ok(())
    }

    #[cfg(test)]
    pub fn tokens_per_image(&self) -> Result<usize> {
        self.processor.tokens_per_image()
    }

    /// Whether any optional head was built (a checkpoint that carries them, a config with `heads`).
    pub fn has_heads(&self) -> bool {
        !self.heads.is_empty()
    }

    /// One batch's model inputs, built on the CPU: each sample's camera images (in `config.cameras`
    /// order) through the processor, each instruction through the prompt and the layout.
    pub fn inputs(&self, images: &[Vec<&Image>], instructions: &[&str]) -> Result<Inputs> {
        let b = images.len();
        if instructions.len() != b {
            bail!("{b} image sets, {} instructions", instructions.len());
        }
        let Pixels { values, patches: (gh, gw) } = self.pixels(images)?;
        let m = self.config.vision.spatial_merge_size;
        let per_image = (gh / m) * (gw / m);
        let cams = self.config.cameras.len();
        let seqs = instructions.iter().map(|i| self.prompt.encode(i, cams, per_image)).collect::<Result<Vec<_>>>()?;
        let batch = layout::build(&seqs, self.prompt.ids, (gh / m, gw / m), self.config.layout.attention).to_device(self.device);
        Ok(Inputs { batch, pixels: values, patches: (gh, gw), grid: (gh / m, gw / m) })
    }

    /// Every sample's camera images through the processor, on the model's device: the vision
    /// tower's input without the text (what the foresight teacher needs of the future frames).
    pub fn pixels(&self, images: &[Vec<&Image>]) -> Result<Pixels> {
        let cams = self.config.cameras.len();
        if let Some(set) = images.iter().find(|s| s.len() != cams) {
            bail!("{} images for {} cameras", set.len(), cams);
        }
        let flat: Vec<&Image> = images.iter().flatten().copied().collect();
        let mut pixels = Vec::with_capacity(flat.len());
        let mut grid = None;
        for p in self.processor.process_all(&flat)? {
            if *grid.get_or_insert((p.grid_h, p.grid_w)) != (p.grid_h, p.grid_w) {
                bail!("images of one batch must share a size");
            }
            pixels.push(p.pixel_values);
        }
        let patches = grid.ok_or_else(|| anyhow!("empty batch"))?;
        Ok(Pixels { values: Tensor::stack(&pixels, 0).to_device(self.device), patches })
    }

    /// The vision tower on the inputs' pixels. Gradients flow unless the caller turned them off.
    pub fn vision(&self, inputs: &Inputs) -> VisionOutput {
        self.vision.forward(&inputs.pixels, inputs.patches.0, inputs.patches.1)
    }

    /// The decoder: token embeddings with the image features and foresight tokens placed in them,
    /// under the layout's mask, with DeepStack.
    pub fn decode(&self, inputs: &Inputs, vision: &VisionOutput) -> TextOutput {
        let batch = &inputs.batch;
        let b = batch.input_ids.size()[0];
        let hidden = self.config.text.hidden_size as i64;
        let mut embeds = self.text.embed(&batch.input_ids);
        let visual = batch.visual.unsqueeze(-1);
        embeds = embeds.masked_scatter(&visual, &vision.merged.reshape([-1, hidden]).to_kind(embeds.kind()));
        if let Some(fs) = &self.foresight {
            let rows = fs.repeat([b, 1]);
            embeds = embeds.masked_scatter(&batch.foresight.unsqueeze(-1), &rows);
        }
        let deepstack: Vec<Tensor> = vision.deepstack.iter().map(|d| d.reshape([-1, hidden])).collect();
        self.text.forward(&embeds, &batch.position_ids, &batch.mask, &batch.visual, &deepstack)
    }

    /// The training objectives on one batch (docs/fomovla.md, "Training"), from one forward pass:
    /// the flow-matching loss of the action head on the decoder's last states (`actions`:
    /// normalized, [B, T, D]; `noise` like it; `t`: [B] flow times in [0, 1)), and, given the
    /// teacher's features of the future frame (`future`: [B, N, D]), the foresight loss: the mean
    /// cosine distance of the foresight decoder's prediction to them. Differentiable in every
    /// variable of the model.
    pub fn losses(&self, inputs: &Inputs, actions: &Tensor, noise: &Tensor, t: &Tensor, future: Option<&Tensor>) -> Result<Losses> {
        let vision = self.vision(inputs);
        let states = self.decode(inputs, &vision).last_hidden.to_kind(Kind::Float);
        let d = self.device;
        let action = self.head.flow_matching_loss(
            &states,
            Some(&inputs.batch.attention),
            &actions.to_device(d),
            &noise.to_device(d),
            &t.to_device(d),
            None,
        );
        let foresight = match future {
            None => None,
            Some(target) => {
                let predicted = self
                    .heads
                    .predict_future(&states, &inputs.batch.foresight)
                    .ok_or_else(|| anyhow!("the foresight objective needs the model built with its {}", heads::DECODER))?;
                Some(heads::cosine_distance(&predicted, &target.to_device(d)).mean(Kind::Float))
            }
        };
        Ok(Losses { action, foresight })
    }

    /// A vision tower's merged features of `pixels` ([`FomoVla::pixels`] of B samples), [B, N, D]
    /// with N the image tokens of all cameras: what the decoder places at the image positions.
    pub fn image_features(&self, tower: &VisionTower, pixels: &Pixels) -> Tensor {
        let samples = pixels.values.size()[0] / self.config.cameras.len() as i64;
        tower.forward(&pixels.values, pixels.patches.0, pixels.patches.1).merged.reshape([samples, -1, self.config.text.hidden_size as i64])
    }

    /// `images[b]`: the sample's camera images in `config.cameras` order; `noise`: [B, T, D].
    /// `with_heads`: also run the optional heads, if any.
    pub fn forward(&self, images: &[Vec<&Image>], instructions: &[&str], noise: &Tensor, with_heads: bool) -> Result<Forward> {
        let b = images.len();
        if noise.size()[0] != b as i64 {
            bail!("{b} image sets, noise for {}", noise.size()[0]);
        }
        let lap = |since: &mut std::time::Instant| {
            let ms = since.elapsed().as_secs_f64() * 1000.0;
            *since = std::time::Instant::now();
            ms
        };
        let mut since = std::time::Instant::now();
        let inputs = self.inputs(images, instructions)?;
        let mut stages = StageTimes { inputs: lap(&mut since), ..Default::default() };
        // Device work is asynchronous on CUDA: stage times are only meaningful when synchronized.
        let sync = |t: &Tensor| {
            if self.stage_log.is_some() && self.device.is_cuda() {
                let _ = t.sum(Kind::Float).double_value(&[]);
            }
        };
        tch::no_grad(|| {
            let vision = self.vision(&inputs);
            sync(&vision.merged);
            stages.vision = lap(&mut since);
            let text = self.decode(&inputs, &vision);
            let states = text.last_hidden.to_kind(Kind::Float);
            sync(&states);
            stages.decoder = lap(&mut since);
            let denoised =
                self.head.denoise(&states, Some(&inputs.batch.attention), &noise.to_device(self.device).to_kind(Kind::Float), None);
            sync(&denoised.actions);
            stages.action_head = lap(&mut since);
            if let Some(log) = &self.stage_log {
                log.lock().expect("stage log").push(stages);
            }
            let heads = (with_heads && !self.heads.is_empty()).then(|| {
                let current = vision.merged.reshape([b as i64, -1, self.config.text.hidden_size as i64]);
                self.heads.forward(&states, &inputs.batch.visual, &inputs.batch.foresight, &current)
            });
            Ok(Forward { batch: inputs.batch, vision, text, denoised, grid: inputs.grid, heads })
        })
    }

    /// Env-ready action chunks: un-normalized, gripper converted; non-finite output is an error.
    #[cfg(test)]
    pub fn act(&self, images: &[Vec<&Image>], instructions: &[&str], noise: &Tensor) -> Result<Vec<Result<ActionChunk>>> {
        Ok(self.act_with_visuals(images, instructions, noise, false)?.into_iter().map(|r| r.map(|(c, _)| c)).collect())
    }

    /// `act`, plus the optional heads' outputs per sample when `visuals` is set and the checkpoint has heads.
    pub fn act_with_visuals(
        &self,
        images: &[Vec<&Image>],
        instructions: &[&str],
        noise: &Tensor,
        visuals: bool,
    ) -> Result<Vec<Result<fomo_policy::ChunkWithVisuals>>> {
        let out = self.forward(images, instructions, noise, visuals)?;
        let mut shown = match &out.heads {
            Some(h) => self.visuals(h, out.grid)?.into_iter().map(Some).collect(),
            None => vec![None; images.len()],
        };
        let actions = out.denoised.actions.to_device(Device::Cpu).to_kind(Kind::Double);
        let (b, t, d) = actions.size3()?;
        let flat = Vec::<f64>::try_from(actions.flatten(0, -1))?;
        Ok((0..b as usize)
            .map(|s| {
                let chunk: ActionChunk =
                    (0..t as usize).map(|k| flat[(s * t as usize + k) * d as usize..][..d as usize].to_vec()).collect();
                if chunk.iter().flatten().any(|v| !v.is_finite()) {
                    bail!("the model produced a non-finite action for {:?}", instructions[s]);
                }
                let mut env = self.unnormalizer.apply(chunk)?;
                if let Some(g) = self.config.actions.gripper_index {
                    actions::gripper_to_env(&mut env, g, self.config.actions.gripper);
                }
                Ok((env, shown[s].take()))
            })
            .collect())
    }

    /// The heads' tensors as per-camera tracks (absolute positions) and change values.
    fn visuals(&self, h: &HeadOutput, (rows, cols): (usize, usize)) -> Result<Vec<PolicyVisuals>> {
        let per_image = rows * cols;
        let floats = |t: &Option<Tensor>| -> Result<Option<(Vec<f32>, Vec<i64>)>> {
            t.as_ref()
                .map(|t| Ok((Vec::<f32>::try_from(t.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))?, t.size())))
                .transpose()
        };
        let (disp, vis, change) = (floats(&h.displacements)?, floats(&h.visibility)?, floats(&h.change)?);
        let b = [&disp, &vis, &change].iter().find_map(|x| x.as_ref().map(|(_, s)| s[0] as usize)).unwrap_or(0);
        let horizon = self.config.heads.as_ref().map_or(0, |c| c.track_horizon);
        let n = per_image * self.config.cameras.len();
        // Every track starts at its token's centre, the same for every sample and camera.
        let queries: Vec<[f32; 2]> =
            (0..per_image).map(|j| [((j % cols) as f32 + 0.5) / cols as f32, ((j / cols) as f32 + 0.5) / rows as f32]).collect();
        let mut out = Vec::with_capacity(b);
        for s in 0..b {
            let cameras = self
                .config
                .cameras
                .iter()
                .enumerate()
                .map(|(c, camera)| {
                    let tokens = (0..per_image).map(|j| s * n + c * per_image + j);
                    let tracks = disp.as_ref().map(|(d, _)| PointTracks {
                        points: tokens
                            .clone()
                            .zip(&queries)
                            .map(|(i, q)| {
                                (0..horizon).map(|t| [q[0] + d[(i * horizon + t) * 2], q[1] + d[(i * horizon + t) * 2 + 1]]).collect()
                            })
                            .collect(),
                        visibility: vis.as_ref().map(|(v, _)| tokens.clone().map(|i| v[i * horizon..(i + 1) * horizon].to_vec()).collect()),
                        queries: queries.clone(),
                    });
                    CameraVisuals {
                        camera: camera.clone(),
                        grid: [rows, cols],
                        tracks,
                        change: change.as_ref().map(|(v, _)| tokens.clone().map(|i| v[i]).collect()),
                    }
                })
                .collect();
            out.push(PolicyVisuals { cameras });
        }
        Ok(out)
    }
}
