//! Qwen3-VL's language model: RMSNorm pre-norm decoder layers with grouped-query attention,
//! per-head RMSNorm on q and k before the rotary embedding, interleaved multimodal RoPE
//! (frequencies alternate between the t, h and w position axes), a SiLU-gated MLP, and DeepStack:
//! vision features added to the image positions after the first decoder layers.
//!
//! Variable paths mirror transformers' `Qwen3VLTextModel` (`language_model.layers.0.self_attn.q_proj`, ...).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::config::TextConfig;
use super::vision::{linear, rotate_half};

struct RmsNorm {
    weight: Tensor,
    eps: f64,
}

impl RmsNorm {
    fn new(p: nn::Path, dim: usize, eps: f64) -> Self {
        RmsNorm { weight: p.var("weight", &[dim as i64], nn::Init::Const(1.0)), eps }
    }

    /// Normalizes in float32, scales in the input's dtype (as transformers does).
    fn forward(&self, x: &Tensor) -> Tensor {
        let kind = x.kind();
        let h = x.to_kind(Kind::Float);
        let var = h.pow_tensor_scalar(2).mean_dim([-1i64].as_slice(), true, Kind::Float);
        let h = h * (var + self.eps).rsqrt();
        &self.weight * h.to_kind(kind)
    }
}

struct Layer {
    input_norm: RmsNorm,
    post_norm: RmsNorm,
    q: nn::Linear,
    k: nn::Linear,
    v: nn::Linear,
    o: nn::Linear,
    q_norm: RmsNorm,
    k_norm: RmsNorm,
    gate: nn::Linear,
    up: nn::Linear,
    down: nn::Linear,
    heads: i64,
    kv_heads: i64,
    head_dim: i64,
}

impl Layer {
    fn new(p: nn::Path, c: &TextConfig) -> Self {
        let (h, hd) = (c.hidden_size, c.head_dim);
        let a = &p / "self_attn";
        let m = &p / "mlp";
        Layer {
            input_norm: RmsNorm::new(&p / "input_layernorm", h, c.rms_norm_eps),
            post_norm: RmsNorm::new(&p / "post_attention_layernorm", h, c.rms_norm_eps),
            q: linear(&a / "q_proj", h, c.num_attention_heads * hd, false),
            k: linear(&a / "k_proj", h, c.num_key_value_heads * hd, false),
            v: linear(&a / "v_proj", h, c.num_key_value_heads * hd, false),
            o: linear(&a / "o_proj", c.num_attention_heads * hd, h, false),
            q_norm: RmsNorm::new(&a / "q_norm", hd, c.rms_norm_eps),
            k_norm: RmsNorm::new(&a / "k_norm", hd, c.rms_norm_eps),
            gate: linear(&m / "gate_proj", h, c.intermediate_size, false),
            up: linear(&m / "up_proj", h, c.intermediate_size, false),
            down: linear(&m / "down_proj", c.intermediate_size, h, false),
            heads: c.num_attention_heads as i64,
            kv_heads: c.num_key_value_heads as i64,
            head_dim: hd as i64,
        }
    }

    /// `cos`/`sin`: [B, 1, L, head_dim]; `mask`: [B, 1, L, L] bool, true = may attend.
    fn forward(&self, x: &Tensor, cos: &Tensor, sin: &Tensor, mask: &Tensor) -> Tensor {
        let (b, l, _) = x.size3().unwrap();
        let h = self.input_norm.forward(x);
        let q = self.q_norm.forward(&self.q.forward(&h).view([b, l, self.heads, self.head_dim])).transpose(1, 2);
        let k = self.k_norm.forward(&self.k.forward(&h).view([b, l, self.kv_heads, self.head_dim])).transpose(1, 2);
        let v = self.v.forward(&h).view([b, l, self.kv_heads, self.head_dim]).transpose(1, 2);
        let q = &q * cos + rotate_half(&q) * sin;
        let k = &k * cos + rotate_half(&k) * sin;
        let rep = self.heads / self.kv_heads;
        let repeat = |t: Tensor| {
            if rep == 1 {
                t
            } else {
                t.unsqueeze(2).expand([b, self.kv_heads, rep, l, self.head_dim], false).reshape([b, self.heads, l, self.head_dim])
            }
        };
        let (k, v) = (repeat(k), repeat(v));
        let attn = Tensor::scaled_dot_product_attention(&q, &k, &v, Some(mask), 0.0, false, None, false);
        let x = x + self.o.forward(&attn.transpose(1, 2).reshape([b, l, self.heads * self.head_dim]));
        let h = self.post_norm.forward(&x);
        let mlp = self.down.forward(&(self.gate.forward(&h).silu() * self.up.forward(&h)));
        x + mlp
    }
}

pub struct TextModel {
    pub config: TextConfig,
    pub embed_tokens: Tensor,
    layers: Vec<Layer>,
    norm: RmsNorm,
}

/// The decoder's outputs: the final (normed) states the action head reads, and each layer's
/// output before DeepStack for parity tests.
#[cfg_attr(not(test), allow(dead_code))]
pub struct TextOutput {
    pub last_hidden: Tensor,
    pub layers: Vec<Tensor>,
}

impl TextModel {
    pub fn new(p: nn::Path, c: &TextConfig) -> Self {
        TextModel {
            config: c.clone(),
            embed_tokens: (&p / "embed_tokens").var("weight", &[c.vocab_size as i64, c.hidden_size as i64], nn::Init::Const(0.0)),
            layers: (0..c.num_hidden_layers).map(|i| Layer::new(&p / "layers" / i, c)).collect(),
            norm: RmsNorm::new(&p / "norm", c.hidden_size, c.rms_norm_eps),
        }
    }

    pub fn embed(&self, ids: &Tensor) -> Tensor {
        self.embed_tokens.index_select(0, &ids.flatten(0, -1)).view([ids.size()[0], ids.size()[1], -1])
    }

    /// Interleaved M-RoPE tables [B, 1, L, head_dim] from position ids [3, B, L]: frequency j
    /// follows h when j % 3 == 1 (j < 3 * section_h), w when j % 3 == 2 (j < 3 * section_w), t otherwise.
    pub fn rope(&self, position_ids: &Tensor, kind: Kind) -> (Tensor, Tensor) {
        let hd = self.config.head_dim as i64;
        let dev = position_ids.device();
        let exps = Tensor::arange_start_step(0, hd, 2, (Kind::Float, dev)) / hd as f64;
        let inv_freq = Tensor::pow_scalar(self.config.rope_theta, &exps).reciprocal();
        let [_, sh, sw] = self.config.mrope_section;
        let axis = |j: usize| {
            if j % 3 == 1 && j < 3 * sh {
                1
            } else if j % 3 == 2 && j < 3 * sw {
                2
            } else {
                0
            }
        };
        let pos = position_ids.to_kind(Kind::Float);
        let mut angles: Option<Tensor> = None;
        for a in 0..3 {
            let sel: Vec<f32> = (0..(hd / 2) as usize).map(|j| if axis(j) == a { 1.0 } else { 0.0 }).collect();
            let f = &inv_freq * Tensor::from_slice(&sel).to_device(dev);
            let part = pos.get(a).unsqueeze(-1) * f;
            angles = Some(match angles {
                None => part,
                Some(acc) => acc + part,
            });
        }
        let angles = angles.unwrap();
        let emb = Tensor::cat(&[&angles, &angles], -1).unsqueeze(1);
        (emb.cos().to_kind(kind), emb.sin().to_kind(kind))
    }

    /// `embeds`: [B, L, H]; `visual`: [B, L] bool image positions; `deepstack[i]`: [n_visual, H]
    /// added at those positions after layer i.
    pub fn forward(&self, embeds: &Tensor, position_ids: &Tensor, mask: &Tensor, visual: &Tensor, deepstack: &[Tensor]) -> TextOutput {
        let (cos, sin) = self.rope(position_ids, embeds.kind());
        let mask = mask.unsqueeze(1);
        let visual = visual.unsqueeze(-1);
        let mut h = embeds.shallow_clone();
        let mut layers = Vec::with_capacity(self.layers.len());
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h, &cos, &sin, &mask);
            layers.push(h.shallow_clone());
            if let Some(ds) = deepstack.get(i) {
                h = &h + h.zeros_like().masked_scatter(&visual, &ds.to_kind(h.kind()));
            }
        }
        TextOutput { last_hidden: self.norm.forward(&h), layers }
    }
}
