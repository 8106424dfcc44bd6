//! Qwen3-VL's vision tower: patch embedding, the learned position table resampled bilinearly to the
//! image's grid, 2D rotary attention blocks, the 2x2 patch merger and the DeepStack mergers tapped
//! after selected blocks.
//!
//! Variable paths mirror transformers' `Qwen3VLVisionModel` (`visual.blocks.0.attn.qkv`, ...).
//! Patches arrive in merge-block order (see `processor`), so every table here is built in that order.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::config::VisionConfig;

pub fn linear(p: nn::Path, i: usize, o: usize, bias: bool) -> nn::Linear {
    nn::linear(p, i as i64, o as i64, nn::LinearConfig { bias, ..Default::default() })
}

fn layer_norm(p: nn::Path, dim: usize) -> nn::LayerNorm {
    nn::layer_norm(p, vec![dim as i64], nn::LayerNormConfig { eps: 1e-6, ..Default::default() })
}

pub fn rotate_half(x: &Tensor) -> Tensor {
    let half = x.size().last().copied().unwrap() / 2;
    let x1 = x.narrow(-1, 0, half);
    let x2 = x.narrow(-1, half, half);
    Tensor::cat(&[x2.neg(), x1], -1)
}

/// (row, col) of every patch of a gh x gw grid in merge-block order.
fn block_order(gh: usize, gw: usize, m: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::with_capacity(gh * gw);
    for bh in 0..gh / m {
        for bw in 0..gw / m {
            for ih in 0..m {
                for iw in 0..m {
                    out.push((bh * m + ih, bw * m + iw));
                }
            }
        }
    }
    out
}

/// transformers' bilinear, align-corners resampling of a side x side table to `size` positions
/// along one axis: two taps and their weights per position, in float32 as there.
fn axis_taps(index: usize, size: usize, side: usize) -> ([i64; 2], [f32; 2]) {
    let src = index as f32 * (side - 1) as f32 / (size.max(2) - 1) as f32;
    let floor = src.floor();
    let mut taps = [0i64; 2];
    let mut weights = [0f32; 2];
    for k in 0..2 {
        taps[k] = ((floor as i64) + k as i64).clamp(0, side as i64 - 1);
        weights[k] = (1.0 - (src - floor - k as f32).abs()).max(0.0);
    }
    (taps, weights)
}

struct Block {
    norm1: nn::LayerNorm,
    norm2: nn::LayerNorm,
    qkv: nn::Linear,
    proj: nn::Linear,
    fc1: nn::Linear,
    fc2: nn::Linear,
    heads: i64,
}

impl Block {
    fn new(p: nn::Path, c: &VisionConfig) -> Self {
        let d = c.hidden_size;
        Block {
            norm1: layer_norm(&p / "norm1", d),
            norm2: layer_norm(&p / "norm2", d),
            qkv: linear(&p / "attn" / "qkv", d, 3 * d, true),
            proj: linear(&p / "attn" / "proj", d, d, true),
            fc1: linear(&p / "mlp" / "linear_fc1", d, c.intermediate_size, true),
            fc2: linear(&p / "mlp" / "linear_fc2", c.intermediate_size, d, true),
            heads: c.num_heads as i64,
        }
    }

    /// `x`: [B, N, D] (attention stays within one image), `cos`/`sin`: [N, head_dim].
    fn forward(&self, x: &Tensor, cos: &Tensor, sin: &Tensor) -> Tensor {
        let (b, n, d) = x.size3().unwrap();
        let hd = d / self.heads;
        let qkv = self.qkv.forward(&self.norm1.forward(x)).view([b, n, 3, self.heads, hd]).permute([2, 0, 3, 1, 4]);
        let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2));
        let kind = q.kind();
        let rope = |t: &Tensor| {
            let t = t.to_kind(Kind::Float);
            (&t * cos + rotate_half(&t) * sin).to_kind(kind)
        };
        let (q, k) = (rope(&q), rope(&k));
        let attn = Tensor::scaled_dot_product_attention(&q, &k, &v, None::<Tensor>, 0.0, false, None, false);
        let h = x + self.proj.forward(&attn.transpose(1, 2).reshape([b, n, d]));
        let mlp = self.fc2.forward(&self.fc1.forward(&self.norm2.forward(&h)).gelu("tanh"));
        h + mlp
    }
}

/// LayerNorm (before or after gathering 2x2 patches) -> Linear -> exact GELU -> Linear.
struct Merger {
    norm: nn::LayerNorm,
    fc1: nn::Linear,
    fc2: nn::Linear,
    postshuffle: bool,
    merged: i64,
}

impl Merger {
    fn new(p: nn::Path, c: &VisionConfig, postshuffle: bool) -> Self {
        let merged = c.hidden_size * c.spatial_merge_size * c.spatial_merge_size;
        Merger {
            norm: layer_norm(&p / "norm", if postshuffle { merged } else { c.hidden_size }),
            fc1: linear(&p / "linear_fc1", merged, merged, true),
            fc2: linear(&p / "linear_fc2", merged, c.out_hidden_size, true),
            postshuffle,
            merged: merged as i64,
        }
    }

    /// [B, N, D] patches -> [B, N / merge^2, out] tokens.
    fn forward(&self, x: &Tensor) -> Tensor {
        let b = x.size()[0];
        let h = if self.postshuffle {
            self.norm.forward(&x.reshape([b, -1, self.merged]))
        } else {
            self.norm.forward(x).reshape([b, -1, self.merged])
        };
        self.fc2.forward(&self.fc1.forward(&h).gelu("none"))
    }
}

pub struct VisionTower {
    config: VisionConfig,
    patch_weight: Tensor,
    patch_bias: Tensor,
    pos_embed: Tensor,
    blocks: Vec<Block>,
    merger: Merger,
    deepstack: Vec<Merger>,
}

/// What the tower gives the language model, per image, in merged-token order.
#[cfg_attr(not(test), allow(dead_code))]
pub struct VisionOutput {
    /// [B, tokens, out_hidden]
    pub merged: Tensor,
    /// One [B, tokens, out_hidden] per DeepStack tap.
    pub deepstack: Vec<Tensor>,
    /// [B, patches, hidden] after the last block (for parity tests).
    pub last: Tensor,
}

impl VisionTower {
    pub fn new(p: nn::Path, c: &VisionConfig) -> Self {
        let d = c.hidden_size as i64;
        let pe = &p / "patch_embed" / "proj";
        let shape = [d, c.in_channels as i64, c.temporal_patch_size as i64, c.patch_size as i64, c.patch_size as i64];
        VisionTower {
            config: c.clone(),
            patch_weight: pe.var("weight", &shape, nn::Init::Const(0.0)),
            patch_bias: pe.var("bias", &[d], nn::Init::Const(0.0)),
            pos_embed: (&p / "pos_embed").var("weight", &[c.num_position_embeddings as i64, d], nn::Init::Const(0.0)),
            blocks: (0..c.depth).map(|i| Block::new(&p / "blocks" / i, c)).collect(),
            merger: Merger::new(&p / "merger", c, false),
            deepstack: (0..c.deepstack_visual_indexes.len()).map(|i| Merger::new(&p / "deepstack_merger_list" / i, c, true)).collect(),
        }
    }

    /// The learned position table resampled to a gh x gw grid, rows in merge-block order.
    fn position_embeddings(&self, gh: usize, gw: usize) -> Tensor {
        let side = (self.config.num_position_embeddings as f64).sqrt() as usize;
        let order = block_order(gh, gw, self.config.spatial_merge_size);
        let mut idx = Vec::with_capacity(order.len() * 4);
        let mut w = Vec::with_capacity(order.len() * 4);
        for &(r, c) in &order {
            let (ht, hw) = axis_taps(r, gh, side);
            let (wt, ww) = axis_taps(c, gw, side);
            for i in 0..2 {
                for j in 0..2 {
                    idx.push(ht[i] * side as i64 + wt[j]);
                    w.push(hw[i] * ww[j]);
                }
            }
        }
        let dev = self.pos_embed.device();
        let n = order.len() as i64;
        let idx = Tensor::from_slice(&idx).to_device(dev);
        let w = Tensor::from_slice(&w).view([n, 4, 1]).to_device(dev);
        (self.pos_embed.to_kind(Kind::Float).index_select(0, &idx).view([n, 4, -1]) * w).sum_dim_intlist(
            [1i64].as_slice(),
            false,
            Kind::Float,
        )
    }

    /// 2D rotary tables [N, head_dim]: half the frequencies follow the row, half the column.
    fn rotary(&self, gh: usize, gw: usize) -> (Tensor, Tensor) {
        let head_dim = self.config.hidden_size / self.config.num_heads;
        let spatial = (head_dim / 2) as i64;
        let dev = self.pos_embed.device();
        let exps = Tensor::arange_start_step(0, spatial, 2, (Kind::Float, dev)) / spatial as f64;
        let inv_freq = Tensor::pow_scalar(self.config.rope_theta, &exps).reciprocal();
        let order = block_order(gh, gw, self.config.spatial_merge_size);
        let rows: Vec<f32> = order.iter().map(|&(r, _)| r as f32).collect();
        let cols: Vec<f32> = order.iter().map(|&(_, c)| c as f32).collect();
        let fr = Tensor::from_slice(&rows).to_device(dev).unsqueeze(1) * inv_freq.unsqueeze(0);
        let fc = Tensor::from_slice(&cols).to_device(dev).unsqueeze(1) * inv_freq.unsqueeze(0);
        let f = Tensor::cat(&[fr, fc], -1);
        let f = Tensor::cat(&[&f, &f], -1);
        (f.cos(), f.sin())
    }

    /// `pixel_values`: [B, gh * gw, C * patch * patch] (one frame) for B images of the same grid.
    pub fn forward(&self, pixel_values: &Tensor, gh: usize, gw: usize) -> VisionOutput {
        let (b, n, len) = pixel_values.size3().unwrap();
        let kind = self.patch_weight.kind();
        let d = self.config.hidden_size as i64;
        // A still image repeats in every temporal tap of the Conv3d: sum the taps once.
        let w = self.patch_weight.sum_dim_intlist([2i64].as_slice(), false, kind).view([d, len]);
        let x = pixel_values.to_kind(kind).matmul(&w.tr()) + &self.patch_bias;
        let x = x + self.position_embeddings(gh, gw).to_kind(kind).unsqueeze(0);
        // [N, head_dim] broadcasts against [B, heads, N, head_dim].
        let (cos, sin) = self.rotary(gh, gw);
        let mut h = x.view([b, n, d]);
        let mut deepstack = Vec::new();
        for (i, block) in self.blocks.iter().enumerate() {
            h = block.forward(&h, &cos, &sin);
            if let Some(k) = self.config.deepstack_visual_indexes.iter().position(|&t| t == i) {
                deepstack.push(self.deepstack[k].forward(&h));
            }
        }
        VisionOutput { merged: self.merger.forward(&h), deepstack, last: h }
    }
}
