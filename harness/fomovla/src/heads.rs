//! FoMoVLA's optional visualization heads, run on the decoder's last states (after the final
//! norm, the states the action head reads). Their architecture is not published beyond "LayerNorm
//! -> Linear -> GELU -> Linear" for the track projector, so fomo-eval fixes one, written down in
//! docs/fomovla.md ("Optional heads") with PyTorch module names (nn.Sequential indices,
//! nn.MultiheadAttention's packed projection), and holds it to a PyTorch reference
//! (tests/support/make_fomovla_fixture.py):
//!
//! - `track_projector`: per image token, T future displacements (dx, dy) of the point at the
//!   token's centre, in fractions of the image width and height;
//! - `visibility_head`: per image token, T visibility logits;
//! - `foresight_decoder`: learned per-token queries cross-attend to the K foresight states and
//!   predict each image token's future features; the change heatmap is their cosine distance to
//!   the token's current features (the vision tower's merged output).
//!
//! A head is built only when the checkpoint carries its tensors, and runs only when asked
//! (recorded episodes), so inference without it costs exactly what it did.

use tch::{nn, nn::Module, Kind, Tensor};

use super::config::HeadsConfig;

pub const TRACK: &str = "track_projector";
pub const VISIBILITY: &str = "visibility_head";
pub const DECODER: &str = "foresight_decoder";
/// The heads fomo-eval can run (FCCA only shapes training features; it has no output to show).
pub const RUNNABLE: [&str; 3] = [TRACK, VISIBILITY, DECODER];

/// `nn.Sequential(LayerNorm(d), Linear(d, hidden), GELU(), Linear(hidden, out))`.
#[derive(Debug)]
struct Mlp {
    norm: nn::LayerNorm,
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl Mlp {
    fn new(p: nn::Path, d: i64, hidden: i64, out: i64) -> Self {
        Mlp {
            norm: nn::layer_norm(&p / "0", vec![d], Default::default()),
            fc1: nn::linear(&p / "1", d, hidden, Default::default()),
            fc2: nn::linear(&p / "3", hidden, out, Default::default()),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        self.fc2.forward(&self.fc1.forward(&self.norm.forward(x)).gelu("none"))
    }
}

/// `x = q + MHA(norm_q(q), norm_kv(f), norm_kv(f)); out = mlp(x)` with learned queries q.
#[derive(Debug)]
struct ForesightDecoder {
    queries: Tensor,
    norm_q: nn::LayerNorm,
    norm_kv: nn::LayerNorm,
    in_proj_weight: Tensor,
    in_proj_bias: Tensor,
    out_proj: nn::Linear,
    mlp: Mlp,
    heads: i64,
}

impl ForesightDecoder {
    fn new(p: nn::Path, d: i64, tokens: i64, c: &HeadsConfig) -> Self {
        let attn = &p / "attn";
        ForesightDecoder {
            queries: p.var("query_embed", &[tokens, d], nn::Init::Const(0.0)),
            norm_q: nn::layer_norm(&p / "norm_q", vec![d], Default::default()),
            norm_kv: nn::layer_norm(&p / "norm_kv", vec![d], Default::default()),
            in_proj_weight: attn.var("in_proj_weight", &[3 * d, d], nn::Init::Const(0.0)),
            in_proj_bias: attn.var("in_proj_bias", &[3 * d], nn::Init::Const(0.0)),
            out_proj: nn::linear(&attn / "out_proj", d, d, Default::default()),
            mlp: Mlp::new(&p / "mlp", d, c.hidden_size as i64, d),
            heads: c.decoder_num_heads as i64,
        }
    }

    /// `foresight`: [B, K, D] -> predicted future features [B, N, D].
    fn forward(&self, foresight: &Tensor) -> Tensor {
        let (b, _, d) = foresight.size3().expect("[B, K, D]");
        let hd = d / self.heads;
        let w = self.in_proj_weight.chunk(3, 0);
        let bias = self.in_proj_bias.chunk(3, 0);
        let q = self.norm_q.forward(&self.queries).unsqueeze(0).expand([b, -1, -1], false);
        let kv = self.norm_kv.forward(foresight);
        let split = |x: Tensor| x.view([b, -1, self.heads, hd]).transpose(1, 2);
        let q = split(q.linear(&w[0], Some(&bias[0])));
        let k = split(kv.linear(&w[1], Some(&bias[1])));
        let v = split(kv.linear(&w[2], Some(&bias[2])));
        let att = (q.matmul(&k.transpose(-2, -1)) / (hd as f64).sqrt()).softmax(-1, Kind::Float);
        let merged = att.matmul(&v).transpose(1, 2).reshape([b, -1, d]);
        let x = self.queries.unsqueeze(0) + self.out_proj.forward(&merged);
        self.mlp.forward(&x)
    }
}

#[derive(Debug)]
pub struct Heads {
    track: Option<Mlp>,
    visibility: Option<Mlp>,
    decoder: Option<ForesightDecoder>,
    horizon: i64,
}

/// The heads' raw outputs for a batch (what the parity test compares).
#[derive(Debug)]
pub struct HeadOutput {
    /// [B, N, T, 2] displacements from each token's centre.
    pub displacements: Option<Tensor>,
    /// [B, N, T] probabilities (sigmoid of the logits).
    pub visibility: Option<Tensor>,
    /// [B, N] cosine distance between current and predicted future features.
    pub change: Option<Tensor>,
}

impl Heads {
    /// `which`: the heads to build (those the checkpoint carries); `tokens`: image tokens per sample.
    pub fn new(root: &nn::Path, c: &HeadsConfig, d: usize, tokens: usize, which: &[&str]) -> Self {
        let (d, hidden, t) = (d as i64, c.hidden_size as i64, c.track_horizon as i64);
        let has = |h: &str| which.contains(&h);
        Heads {
            track: has(TRACK).then(|| Mlp::new(root / TRACK, d, hidden, 2 * t)),
            visibility: has(VISIBILITY).then(|| Mlp::new(root / VISIBILITY, d, hidden, t)),
            decoder: has(DECODER).then(|| ForesightDecoder::new(root / DECODER, d, tokens as i64, c)),
            horizon: t,
        }
    }

    pub fn none() -> Self {
        Heads { track: None, visibility: None, decoder: None, horizon: 0 }
    }

    pub fn is_empty(&self) -> bool {
        self.track.is_none() && self.visibility.is_none() && self.decoder.is_none()
    }

    /// `last_hidden`: [B, L, D] float; `visual`/`foresight`: [B, L] masks; `current`: [B, N, D]
    /// the merged vision features that were placed at the image positions.
    pub fn forward(&self, last_hidden: &Tensor, visual: &Tensor, foresight: &Tensor, current: &Tensor) -> HeadOutput {
        let (b, _, d) = last_hidden.size3().expect("[B, L, D]");
        let gather = |mask: &Tensor| last_hidden.masked_select(&mask.unsqueeze(-1)).view([b, -1, d]);
        let image = (self.track.is_some() || self.visibility.is_some()).then(|| gather(visual));
        let image = image.as_ref();
        HeadOutput {
            displacements: self.track.as_ref().zip(image).map(|(m, x)| m.forward(x).view([b, -1, self.horizon, 2])),
            visibility: self.visibility.as_ref().zip(image).map(|(m, x)| m.forward(x).sigmoid()),
            change: self.predict_future(last_hidden, foresight).map(|predicted| cosine_distance(&predicted, current)),
        }
    }

    /// The foresight decoder's predicted future features [B, N, D] from the states at the
    /// foresight positions (`foresight`: [B, L] mask); None without a decoder. The foresight
    /// objective of training and the change heatmap of evaluation both read it.
    pub fn predict_future(&self, last_hidden: &Tensor, foresight: &Tensor) -> Option<Tensor> {
        let (b, _, d) = last_hidden.size3().expect("[B, L, D]");
        self.decoder.as_ref().map(|m| m.forward(&last_hidden.masked_select(&foresight.unsqueeze(-1)).view([b, -1, d])))
    }
}

/// 1 - cos(a, b) along the last axis ([B, N, D] -> [B, N]), in float32.
pub fn cosine_distance(a: &Tensor, b: &Tensor) -> Tensor {
    let (a, b) = (a.to_kind(Kind::Float), b.to_kind(Kind::Float));
    let dot = (&a * &b).sum_dim_intlist(-1, false, Kind::Float);
    let norms = a.norm_scalaropt_dim(2.0, [-1], false) * b.norm_scalaropt_dim(2.0, [-1], false);
    1.0 - dot / norms.clamp_min(1e-8)
}
