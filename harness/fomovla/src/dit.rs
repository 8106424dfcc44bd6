//! The GR00T / StarVLA flow-matching action head: a DiT over [state?, future tokens, action tokens]
//! that cross-attends to the VLM's last hidden states on even blocks (self-attention on odd ones
//! when interleaved), with AdaLayerNorm conditioning on the flow time, integrated with Euler steps
//! from noise (t = 0) to actions (t = 1).
//!
//! Variable paths mirror StarVLA's state_dict (`action_model.model.transformer_blocks.0.attn1.to_q`,
//! ...), so a converted checkpoint loads by name.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::config::{ActionHeadConfig, DitConfig};

fn linear(p: nn::Path, i: usize, o: usize) -> nn::Linear {
    nn::linear(p, i as i64, o as i64, Default::default())
}

fn plain_layer_norm(p: nn::Path, dim: usize, eps: f64) -> nn::LayerNorm {
    nn::layer_norm(p, vec![dim as i64], nn::LayerNormConfig { elementwise_affine: false, eps, ..Default::default() })
}

/// diffusers' `Timesteps(256, flip_sin_to_cos=True, downscale_freq_shift=1)`: [cos | sin] of
/// t · exp(-ln(10000) · k / (half - 1)). The float32 operations run in diffusers' order: at flow
/// times up to 750 a different rounding of the frequencies is visible in the output.
pub fn timestep_projection(t: &Tensor, channels: i64) -> Tensor {
    let half = channels / 2;
    let k = Tensor::arange(half, (Kind::Float, t.device()));
    let freqs = ((k * -(10000f64.ln())) / (half - 1) as f64).exp();
    let args = t.to_kind(Kind::Float).unsqueeze(-1) * freqs.unsqueeze(0);
    Tensor::cat(&[args.cos(), args.sin()], -1)
}

/// GR00T's `SinusoidalPositionalEncoding` of the discretized time, per action token: [sin | cos]
/// of t · exp(-k · ln(10000) / half), with ln(10000) / half computed in float32 as GR00T does.
pub fn action_time_encoding(t: &Tensor, dim: i64) -> Tensor {
    let half = dim / 2;
    let step = Tensor::from(10000f32).log() / half as f64;
    let k = Tensor::arange(half, (Kind::Float, t.device()));
    let freqs = (k.neg() * step.to_device(t.device())).exp();
    let args = t.to_kind(Kind::Float).unsqueeze(-1) * freqs;
    Tensor::cat(&[args.sin(), args.cos()], -1)
}

/// diffusers' `SinusoidalPositionalEmbedding`: pe[pos, 2k] = sin(pos · w_k), pe[pos, 2k+1] = cos(pos · w_k).
fn sinusoidal_table(len: usize, dim: usize) -> Tensor {
    let pos = Tensor::arange(len as i64, (Kind::Float, tch::Device::Cpu)).unsqueeze(1);
    let div = (Tensor::arange_start_step(0, dim as i64, 2, (Kind::Float, tch::Device::Cpu)) * (-(10000f64.ln()) / dim as f64)).exp();
    let args = pos * div.unsqueeze(0);
    // Interleave sin and cos along the last dimension.
    Tensor::stack(&[args.sin(), args.cos()], -1).view([len as i64, dim as i64])
}

struct Attention {
    to_q: nn::Linear,
    to_k: nn::Linear,
    to_v: nn::Linear,
    to_out: nn::Linear,
    heads: i64,
    head_dim: i64,
}

impl Attention {
    fn new(p: nn::Path, dim: usize, context_dim: usize, heads: usize, head_dim: usize) -> Self {
        let inner = heads * head_dim;
        Attention {
            to_q: linear(&p / "to_q", dim, inner),
            to_k: linear(&p / "to_k", context_dim, inner),
            to_v: linear(&p / "to_v", context_dim, inner),
            to_out: linear(&p / "to_out" / 0, inner, dim),
            heads: heads as i64,
            head_dim: head_dim as i64,
        }
    }

    fn split(&self, t: Tensor) -> Tensor {
        let (b, len, _) = t.size3().expect("attention input is [B, N, D]");
        t.view([b, len, self.heads, self.head_dim]).transpose(1, 2)
    }

    /// Keys and values of `context`, split into heads: [B, heads, M, head_dim] each.
    fn keys_values(&self, context: &Tensor) -> (Tensor, Tensor) {
        (self.split(self.to_k.forward(context)), self.split(self.to_v.forward(context)))
    }

    /// `key_mask`: [B, M] bool, false for context positions to ignore (padding).
    fn attend(&self, x: &Tensor, (k, v): &(Tensor, Tensor), key_mask: Option<&Tensor>) -> Tensor {
        let (b, n, _) = x.size3().expect("attention input is [B, N, D]");
        let m = k.size()[2];
        let q = self.split(self.to_q.forward(x));
        let mut scores = q.matmul(&k.transpose(-2, -1)) / (self.head_dim as f64).sqrt();
        if let Some(mask) = key_mask {
            scores = scores.masked_fill(&mask.logical_not().view([b, 1, 1, m]), f64::NEG_INFINITY);
        }
        let out = scores.softmax(-1, Kind::Float).matmul(v);
        self.to_out.forward(&out.transpose(1, 2).contiguous().view([b, n, self.heads * self.head_dim]))
    }
}

struct Block {
    ada_norm: nn::Linear,
    norm1: nn::LayerNorm,
    attn: Attention,
    cross: bool,
    norm3: nn::LayerNorm,
    ff_in: nn::Linear,
    ff_out: nn::Linear,
    pos: Tensor,
}

impl Block {
    fn new(p: nn::Path, c: &DitConfig, cross: bool) -> Self {
        let dim = c.inner_dim();
        let ctx = if cross { c.cross_attention_dim } else { dim };
        Block {
            ada_norm: linear(&p / "norm1" / "linear", dim, 2 * dim),
            norm1: plain_layer_norm(&p / "norm1" / "norm", dim, c.norm_eps),
            attn: Attention::new(&p / "attn1", dim, ctx, c.num_attention_heads, c.attention_head_dim),
            cross,
            norm3: plain_layer_norm(&p / "norm3", dim, c.norm_eps),
            ff_in: linear(&p / "ff" / "net" / 0 / "proj", dim, 4 * dim),
            ff_out: linear(&p / "ff" / "net" / 2, 4 * dim, dim),
            // Built once on the model's device, not copied there on every call.
            pos: sinusoidal_table(c.max_num_positional_embeddings, dim).to_device(p.device()),
        }
    }

    /// `context_kv`: this block's keys and values of the VLM states (cross-attention blocks only).
    fn forward(&self, x: &Tensor, context_kv: Option<&(Tensor, Tensor)>, context_mask: Option<&Tensor>, temb: &Tensor) -> Tensor {
        // AdaLayerNorm: (scale, shift) in that order.
        let mod_ = self.ada_norm.forward(&temb.silu());
        let parts = mod_.chunk(2, 1);
        let (scale, shift) = (&parts[0], &parts[1]);
        let h = self.norm1.forward(x) * (scale.unsqueeze(1) + 1.0) + shift.unsqueeze(1);
        let n = h.size()[1];
        let h = h + self.pos.narrow(0, 0, n).unsqueeze(0);
        let attn = match context_kv {
            Some(kv) => self.attn.attend(&h, kv, context_mask),
            None => self.attn.attend(&h, &self.attn.keys_values(&h), None),
        };
        let x = attn + x;
        let ff = self.ff_out.forward(&self.ff_in.forward(&self.norm3.forward(&x)).gelu("tanh"));
        ff + x
    }
}

pub struct Dit {
    t_lin1: nn::Linear,
    t_lin2: nn::Linear,
    blocks: Vec<Block>,
    norm_out: nn::LayerNorm,
    proj_out_1: nn::Linear,
    proj_out_2: nn::Linear,
}

impl Dit {
    pub fn new(p: nn::Path, c: &DitConfig) -> Self {
        let dim = c.inner_dim();
        let te = &p / "timestep_encoder" / "timestep_embedder";
        let blocks =
            (0..c.num_layers).map(|i| Block::new(&p / "transformer_blocks" / i, c, !(c.interleave_self_attention && i % 2 == 1))).collect();
        Dit {
            t_lin1: linear(&te / "linear_1", 256, dim),
            t_lin2: linear(&te / "linear_2", dim, dim),
            blocks,
            norm_out: plain_layer_norm(&p / "norm_out", dim, 1e-6),
            proj_out_1: linear(&p / "proj_out_1", dim, 2 * dim),
            proj_out_2: linear(&p / "proj_out_2", dim, c.output_dim),
        }
    }

    /// Keys and values of the VLM states for every cross-attending block. They do not change
    /// between Euler steps, so one denoising run computes them once.
    pub fn context_kv(&self, context: &Tensor) -> Vec<Option<(Tensor, Tensor)>> {
        self.blocks.iter().map(|b| b.cross.then(|| b.attn.keys_values(context))).collect()
    }

    /// `x`: [B, N, D] tokens, `context_kv`: from [`Dit::context_kv`] of the VLM states
    /// (`context_mask` [B, S]: real tokens), `t`: [B] discretized flow time.
    pub fn forward(&self, x: &Tensor, context_kv: &[Option<(Tensor, Tensor)>], context_mask: Option<&Tensor>, t: &Tensor) -> Tensor {
        let temb = self.t_lin2.forward(&self.t_lin1.forward(&timestep_projection(t, 256)).silu());
        let mut h = x.shallow_clone();
        for (block, kv) in self.blocks.iter().zip(context_kv) {
            h = block.forward(&h, kv.as_ref(), context_mask, &temb);
        }
        // Output modulation: (shift, scale) in this order, unlike AdaLayerNorm.
        let parts = self.proj_out_1.forward(&temb.silu()).chunk(2, 1);
        let (shift, scale) = (&parts[0], &parts[1]);
        let h = self.norm_out.forward(&h) * (scale.unsqueeze(1) + 1.0) + shift.unsqueeze(1);
        self.proj_out_2.forward(&h)
    }
}

struct Mlp {
    layer1: nn::Linear,
    layer2: nn::Linear,
}

impl Mlp {
    fn new(p: nn::Path, i: usize, h: usize, o: usize) -> Self {
        Mlp { layer1: linear(&p / "layer1", i, h), layer2: linear(&p / "layer2", h, o) }
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        self.layer2.forward(&self.layer1.forward(x).relu())
    }
}

/// The whole head: action encoder, future tokens, position embedding, DiT, action decoder.
pub struct FlowMatchingHead {
    pub config: ActionHeadConfig,
    dit: Dit,
    enc1: nn::Linear,
    enc2: nn::Linear,
    enc3: nn::Linear,
    decoder: Mlp,
    state_encoder: Option<Mlp>,
    future_tokens: Tensor,
    position_embedding: Option<Tensor>,
}

/// Everything one denoising run produced; the velocities exist for the parity tests.
#[cfg_attr(not(test), allow(dead_code))]
pub struct Denoised {
    pub actions: Tensor,
    /// Predicted velocity of each Euler step, [steps] × [B, T, action_dim].
    pub velocities: Vec<Tensor>,
}

impl FlowMatchingHead {
    pub fn new(p: nn::Path, config: &ActionHeadConfig) -> Self {
        let w = config.dit.inner_dim();
        let enc = &p / "action_encoder";
        FlowMatchingHead {
            config: config.clone(),
            dit: Dit::new(&p / "model", &config.dit),
            enc1: linear(&enc / "layer1", config.action_dim, w),
            enc2: linear(&enc / "layer2", 2 * w, w),
            enc3: linear(&enc / "layer3", w, w),
            decoder: Mlp::new(&p / "action_decoder", config.hidden_size, config.hidden_size, config.action_dim),
            state_encoder: config.state_dim.map(|s| Mlp::new(&p / "state_encoder", s, config.hidden_size, w)),
            future_tokens: (&p / "future_tokens").var("weight", &[config.num_target_vision_tokens as i64, w as i64], nn::Init::Const(0.0)),
            position_embedding: config
                .add_pos_embed
                .then(|| (&p / "position_embedding").var("weight", &[config.max_seq_len as i64, w as i64], nn::Init::Const(0.0))),
        }
    }

    fn encode_actions(&self, actions: &Tensor, t: &Tensor) -> Tensor {
        let (b, horizon, _) = actions.size3().expect("actions are [B, T, D]");
        let w = self.config.dit.inner_dim() as i64;
        let a = self.enc1.forward(actions);
        let tau = action_time_encoding(&t.unsqueeze(1).expand([b, horizon], false), w);
        let x = self.enc2.forward(&Tensor::cat(&[a, tau], -1));
        let x = &x * x.sigmoid(); // swish
        let mut x = self.enc3.forward(&x);
        if let Some(pe) = &self.position_embedding {
            x += pe.narrow(0, 0, horizon).unsqueeze(0);
        }
        x
    }

    /// The sequence the DiT reads, [state?, future tokens, action tokens], run once: the
    /// predicted velocity of `actions` ([B, T, action_dim]) at discretized time `t` ([B]).
    fn velocity(
        &self,
        context_kv: &[Option<(Tensor, Tensor)>],
        vl_mask: Option<&Tensor>,
        state_tokens: Option<&Tensor>,
        actions: &Tensor,
        t: &Tensor,
    ) -> Tensor {
        let b = actions.size()[0];
        let future = self.future_tokens.unsqueeze(0).expand([b, -1, -1], false);
        let action_tokens = self.encode_actions(actions, t);
        let mut seq: Vec<&Tensor> = Vec::new();
        if let Some(s) = state_tokens {
            seq.push(s);
        }
        seq.push(&future);
        seq.push(&action_tokens);
        let out = self.decoder.forward(&self.dit.forward(&Tensor::cat(&seq, 1), context_kv, vl_mask, t));
        let horizon = self.config.action_horizon as i64;
        let n = out.size()[1];
        out.narrow(1, n - horizon, horizon)
    }

    fn state_tokens(&self, state: Option<&Tensor>) -> Option<Tensor> {
        match (&self.state_encoder, state) {
            (Some(enc), Some(s)) => Some(enc.forward(s)),
            _ => None,
        }
    }

    /// Euler integration from `noise` ([B, T, action_dim]) at t = 0 to t = 1 in
    /// `num_inference_timesteps` steps, time buckets t·num_timestep_buckets, conditioned on the VLM
    /// states `vl_embs` ([B, S, C]; `vl_mask` [B, S] marks real tokens so a left-padded batch gives
    /// each sample what it would get alone) and an optional state ([B, 1, state_dim]).
    pub fn denoise(&self, vl_embs: &Tensor, vl_mask: Option<&Tensor>, noise: &Tensor, state: Option<&Tensor>) -> Denoised {
        tch::no_grad(|| {
            let b = vl_embs.size()[0];
            let steps = self.config.num_inference_timesteps;
            let dt = 1.0 / steps as f64;
            let state_tokens = self.state_tokens(state);
            let context_kv = self.dit.context_kv(vl_embs);
            let mut actions = noise.shallow_clone();
            let mut velocities = Vec::with_capacity(steps);
            for k in 0..steps {
                let bucket = ((k as f64 / steps as f64) * self.config.num_timestep_buckets as f64) as i64;
                let t = Tensor::full([b], bucket, (Kind::Int64, vl_embs.device()));
                let velocity = self.velocity(&context_kv, vl_mask, state_tokens.as_ref(), &actions, &t);
                actions = &actions + &velocity * dt;
                velocities.push(velocity);
            }
            Denoised { actions, velocities }
        })
    }

    /// GR00T's flow-matching objective (`FlowmatchingActionHead.forward`, as StarVLA trains it):
    /// the point `(1 - t)·noise + t·actions` on the straight path from noise to the normalized
    /// `actions` ([B, T, action_dim]), its time discretized to `floor(t·num_timestep_buckets)`, and
    /// the mean squared error between the predicted velocity and `actions - noise`. `t` ([B],
    /// float in [0, 1)) and `noise` come from the caller, so a fixed draw gives a fixed loss.
    pub fn flow_matching_loss(
        &self,
        vl_embs: &Tensor,
        vl_mask: Option<&Tensor>,
        actions: &Tensor,
        noise: &Tensor,
        t: &Tensor,
        state: Option<&Tensor>,
    ) -> Tensor {
        let tt = t.to_kind(Kind::Float).view([-1, 1, 1]);
        let noisy = noise * (1.0 - &tt) + actions * &tt;
        let target = actions - noise;
        let buckets = (t.to_kind(Kind::Float) * self.config.num_timestep_buckets as f64).floor().to_kind(Kind::Int64);
        let context_kv = self.dit.context_kv(vl_embs);
        let pred = self.velocity(&context_kv, vl_mask, self.state_tokens(state).as_ref(), &noisy, &buckets);
        (pred - target).square().mean(Kind::Float)
    }
}
