//! Qwen3-VL's image processor: the pixel-bounds resize rule (`smart_resize`), bicubic resampling
//! as PIL does it, rescale + normalize, and the patch order the vision tower expects (merge blocks
//! of 2x2 patches, each patch flattened as channel, row, column).
//!
//! Qwen's processor repeats a still image `temporal_patch_size` times inside every patch; the
//! vision tower folds that repetition into its patch-embedding weights instead (the sum over the
//! temporal taps), which is the same linear map at half the work.

use anyhow::{bail, Result};
use tch::Tensor;

use super::config::{ProcessorConfig, VisionConfig};
use crate::image::{Image, ResizeMethod};

/// Qwen2-VL's `smart_resize`: both sides multiples of `factor`, the area within
/// [min_pixels, max_pixels], the aspect ratio kept as well as possible. Python's `round` rounds half
/// to even, and so does this.
pub fn smart_resize(height: usize, width: usize, factor: usize, min_pixels: usize, max_pixels: usize) -> Result<(usize, usize)> {
    let (h, w, f) = (height as f64, width as f64, factor as f64);
    if height == 0 || width == 0 {
        bail!("image of size {height}x{width}");
    }
    if h.max(w) / h.min(w) > 200.0 {
        bail!("absolute aspect ratio must be smaller than 200, got {}", h.max(w) / h.min(w));
    }
    let mut hb = (h / f).round_ties_even() * f;
    let mut wb = (w / f).round_ties_even() * f;
    if hb * wb > max_pixels as f64 {
        let beta = ((h * w) / max_pixels as f64).sqrt();
        hb = f.max((h / beta / f).floor() * f);
        wb = f.max((w / beta / f).floor() * f);
    } else if hb * wb < min_pixels as f64 {
        let beta = (min_pixels as f64 / (h * w)).sqrt();
        hb = (h * beta / f).ceil() * f;
        wb = (w * beta / f).ceil() * f;
    }
    Ok((hb as usize, wb as usize))
}

/// What one image becomes: flattened patches and the patch grid.
pub struct Processed {
    /// [grid_h * grid_w, C * patch * patch], float32 (one frame; see the module doc).
    pub pixel_values: Tensor,
    pub grid_h: usize,
    pub grid_w: usize,
}

pub struct ImageProcessor {
    vision: VisionConfig,
    config: ProcessorConfig,
}

impl ImageProcessor {
    pub fn new(vision: &VisionConfig, config: &ProcessorConfig) -> Self {
        ImageProcessor { vision: vision.clone(), config: config.clone() }
    }

    /// The resized size and the grid of merged tokens for an input of this size.
    pub fn target_size(&self, height: usize, width: usize) -> Result<(usize, usize)> {
        let factor = self.vision.patch_size * self.vision.spatial_merge_size;
        smart_resize(height, width, factor, self.config.min_pixels, self.config.max_pixels)
    }

    pub fn tokens_per_image(&self) -> Result<usize> {
        let [h, w] = self.config.input_size;
        let (th, tw) = self.target_size(h as usize, w as usize)?;
        let cell = self.vision.patch_size * self.vision.spatial_merge_size;
        Ok((th / cell) * (tw / cell))
    }

    /// Processes images on all cores (the model's threads are idle meanwhile).
    pub fn process_all(&self, images: &[&Image]) -> Result<Vec<Processed>> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(images.len()).max(1);
        if threads == 1 {
            // A thread of its own would only compete with libtorch's idle-spinning workers.
            return images.iter().map(|i| self.process(i)).collect();
        }
        let per = images.len().div_ceil(threads);
        std::thread::scope(|s| {
            let jobs: Vec<_> = images
                .chunks(per)
                .map(|chunk| s.spawn(move || chunk.iter().map(|i| self.process(i)).collect::<Result<Vec<_>>>()))
                .collect();
            let mut out = Vec::with_capacity(images.len());
            for j in jobs {
                out.extend(j.join().map_err(|_| anyhow::anyhow!("image processing panicked"))??);
            }
            Ok(out)
        })
    }

    pub fn process(&self, image: &Image) -> Result<Processed> {
        let (th, tw) = self.target_size(image.height, image.width)?;
        let resized = if (th, tw) == (image.height, image.width) { image.clone() } else { image.resize(th, tw, ResizeMethod::Bicubic) };
        let (p, m, c) = (self.vision.patch_size, self.vision.spatial_merge_size, self.vision.in_channels);
        if c != 3 {
            bail!("the processor reads RGB images; in_channels is {c}");
        }
        let (gh, gw) = (th / p, tw / p);
        // Per channel: x / 255, then (x - mean) / std, in float32 as the processor does.
        let scale: Vec<(f32, f32)> = (0..3).map(|ch| (self.config.image_mean[ch] as f32, self.config.image_std[ch] as f32)).collect();
        let patch_len = c * p * p;
        let mut out = vec![0f32; gh * gw * patch_len];
        let mut row = 0;
        for bh in 0..gh / m {
            for bw in 0..gw / m {
                for mh in 0..m {
                    for mw in 0..m {
                        let (py, px) = ((bh * m + mh) * p, (bw * m + mw) * p);
                        let base = row * patch_len;
                        for ch in 0..c {
                            let (mean, std) = scale[ch];
                            for y in 0..p {
                                let src = &resized.data[((py + y) * tw + px) * 3..];
                                let dst = &mut out[base + (ch * p + y) * p..][..p];
                                for (x, d) in dst.iter_mut().enumerate() {
                                    *d = (src[x * 3 + ch] as f32 * (1.0 / 255.0) - mean) / std;
                                }
                            }
                        }
                        row += 1;
                    }
                }
            }
        }
        let pixel_values = Tensor::from_slice(&out).view([(gh * gw) as i64, patch_len as i64]);
        Ok(Processed { pixel_values, grid_h: gh, grid_w: gw })
    }
}
