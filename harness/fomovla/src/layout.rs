//! The token sequence around the model: left padding for a batch, the attention mask of the
//! configured layout and Qwen3-VL's multimodal position ids (`get_rope_index`).

use tch::Tensor;

use super::config::AttentionLayout;

#[derive(Debug, Clone, Copy)]
pub struct SpecialIds {
    pub image: i64,
    pub foresight: Option<i64>,
    pub pad: i64,
}

/// A left-padded batch, ready for the decoder. Host-side copies are kept for tests and the head.
pub struct Batch {
    pub input_ids: Tensor,
    /// [B, L] bool: real tokens.
    pub attention: Tensor,
    /// [3, B, L] (t, h, w); 0 at padding.
    pub position_ids: Tensor,
    /// [B, L, L] bool: query i may attend key j.
    pub mask: Tensor,
    /// [B, L] bool: image-token positions.
    pub visual: Tensor,
    /// [B, L] bool: foresight-token positions.
    pub foresight: Tensor,
}

/// Qwen3-VL's M-RoPE positions for one unpadded sequence: text tokens advance all three axes
/// together; an image's tokens share t = start and spread h, w over its merged grid from start;
/// the text after it resumes at start + max(grid_h, grid_w).
pub fn rope_positions(ids: &[i64], image_id: i64, grid: (usize, usize)) -> [Vec<i64>; 3] {
    let (gh, gw) = grid;
    let per_image = gh * gw;
    let mut out: [Vec<i64>; 3] = [Vec::with_capacity(ids.len()), Vec::with_capacity(ids.len()), Vec::with_capacity(ids.len())];
    let mut current = 0i64;
    let mut i = 0;
    while i < ids.len() {
        if ids[i] == image_id {
            let run = ids[i..].iter().take_while(|&&t| t == image_id).count().min(per_image);
            for k in 0..run {
                let (r, c) = ((k / gw) as i64, (k % gw) as i64);
                out[0].push(current);
                out[1].push(current + r);
                out[2].push(current + c);
            }
            current += gh.max(gw) as i64;
            i += run;
        } else {
            for axis in out.iter_mut() {
                axis.push(current);
            }
            current += 1;
            i += 1;
        }
    }
    out
}

/// May query i see key j (both real tokens of one sequence)?
fn allowed(layout: AttentionLayout, i: usize, j: usize, foresight: &[bool]) -> bool {
    j <= i || (layout == AttentionLayout::ForesightBidirectional && foresight[i] && foresight[j])
}

pub fn build(seqs: &[Vec<i64>], ids: SpecialIds, grid: (usize, usize), layout: AttentionLayout) -> Batch {
    let b = seqs.len();
    let l = seqs.iter().map(Vec::len).max().unwrap_or(0);
    let mut input = vec![ids.pad; b * l];
    let mut real = vec![false; b * l];
    let mut pos = vec![0i64; 3 * b * l];
    let mut mask = vec![false; b * l * l];
    let mut visual = vec![false; b * l];
    let mut fs = vec![false; b * l];
    for (s, seq) in seqs.iter().enumerate() {
        let off = l - seq.len();
        let p = rope_positions(seq, ids.image, grid);
        let is_fs: Vec<bool> = seq.iter().map(|&t| Some(t) == ids.foresight).collect();
        for (k, &t) in seq.iter().enumerate() {
            let at = s * l + off + k;
            input[at] = t;
            real[at] = true;
            visual[at] = t == ids.image;
            fs[at] = is_fs[k];
            for (axis, values) in p.iter().enumerate() {
                pos[axis * b * l + at] = values[k];
            }
        }
        for i in 0..l {
            let row = (s * l + i) * l;
            if i < off {
                // A padding query sees only itself; its output is never read.
                mask[row + i] = true;
                continue;
            }
            for j in off..l {
                mask[row + j] = allowed(layout, i - off, j - off, &is_fs);
            }
        }
    }
    let (bi, li) = (b as i64, l as i64);
    Batch {
        input_ids: Tensor::from_slice(&input).view([bi, li]),
        attention: Tensor::from_slice(&real).view([bi, li]),
        position_ids: Tensor::from_slice(&pos).view([3, bi, li]),
        mask: Tensor::from_slice(&mask).view([bi, li, li]),
        visual: Tensor::from_slice(&visual).view([bi, li]),
        foresight: Tensor::from_slice(&fs).view([bi, li]),
    }
}

impl Batch {
    pub fn to_device(&self, device: tch::Device) -> Batch {
        Batch {
            input_ids: self.input_ids.to_device(device),
            attention: self.attention.to_device(device),
            position_ids: self.position_ids.to_device(device),
            mask: self.mask.to_device(device),
            visual: self.visual.to_device(device),
            foresight: self.foresight.to_device(device),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDS: SpecialIds = SpecialIds { image: 5, foresight: Some(7), pad: 0 };

    /// [text text | 4 image | 2 foresight | text], one sequence.
    fn seq() -> Vec<i64> {
        vec![10, 11, 5, 5, 5, 5, 7, 7, 12]
    }

    fn sees(batch: &Batch, b: i64, i: i64, j: i64) -> bool {
        batch.mask.int64_value(&[b, i, j]) != 0
    }

    #[test]
    fn foresight_mask_is_causal_except_within_foresight() {
        let batch = build(&[seq()], IDS, (2, 2), AttentionLayout::ForesightBidirectional);
        // Instruction tokens are causal: the first sees nothing after it.
        assert!(sees(&batch, 0, 0, 0) && !sees(&batch, 0, 0, 1));
        // Image tokens see the instruction and earlier image tokens, not later ones or foresight.
        assert!(sees(&batch, 0, 3, 0) && sees(&batch, 0, 3, 2) && !sees(&batch, 0, 3, 4) && !sees(&batch, 0, 5, 6));
        // Foresight tokens see each other both ways and everything before them, not what follows.
        assert!(sees(&batch, 0, 6, 7) && sees(&batch, 0, 7, 6) && sees(&batch, 0, 6, 2) && !sees(&batch, 0, 6, 8));
        // The token after the foresight block sees everything.
        assert!((0..9).all(|j| sees(&batch, 0, 8, j)));
        let causal = build(&[seq()], IDS, (2, 2), AttentionLayout::Causal);
        assert!(!sees(&causal, 0, 6, 7));
    }

    #[test]
    fn padding_is_on_the_left_and_masked() {
        let batch = build(&[seq(), vec![10, 5, 5, 5, 5, 7, 7, 12]], IDS, (2, 2), AttentionLayout::ForesightBidirectional);
        assert_eq!(batch.input_ids.int64_value(&[1, 0]), 0);
        assert!(!sees(&batch, 1, 5, 0), "real tokens never see padding");
        assert!(sees(&batch, 1, 0, 0) && !sees(&batch, 1, 0, 1), "padding sees only itself");
        // Positions restart at 0 after the padding.
        assert_eq!(batch.position_ids.int64_value(&[0, 1, 1]), 0);
    }

    #[test]
    fn image_positions_follow_the_grid() {
        let p = rope_positions(&seq(), 5, (2, 2));
        assert_eq!(p[0], vec![0, 1, 2, 2, 2, 2, 4, 5, 6]);
        assert_eq!(p[1], vec![0, 1, 2, 2, 3, 3, 4, 5, 6]);
        assert_eq!(p[2], vec![0, 1, 2, 3, 2, 3, 4, 5, 6]);
    }
}
