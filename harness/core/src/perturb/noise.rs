//! The Noise family of the native engine: seeded sensor corruptions of a camera image, applied to
//! the render (after the 180° rotation, before the resize to the policy's input) and never to the
//! simulator state. Every corruption is a pure function of (image, kind, severity, seed stream), so a
//! run is reproducible; the stream is (episode's noise seed, camera, frame).

use serde::{Deserialize, Serialize};

use super::Rng;
use crate::image::Image;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum NoiseKind {
    Gaussian,
    Shot,
    MotionBlur,
    GaussianBlur,
    Fog,
    Jpeg,
    BrightnessContrast,
}

impl NoiseKind {
    pub const ALL: [NoiseKind; 7] = [
        NoiseKind::Gaussian,
        NoiseKind::Shot,
        NoiseKind::MotionBlur,
        NoiseKind::GaussianBlur,
        NoiseKind::Fog,
        NoiseKind::Jpeg,
        NoiseKind::BrightnessContrast,
    ];
}

fn level(severity: u8, table: [f64; 5]) -> f64 {
    table[(severity.clamp(1, 5) - 1) as usize]
}

fn to_f(img: &Image) -> Vec<f64> {
    img.data.iter().map(|&v| v as f64).collect()
}

fn to_image(img: &Image, v: &[f64]) -> Image {
    Image::from_bytes(img.height, img.width, v.iter().map(|x| x.round().clamp(0.0, 255.0) as u8).collect())
}

/// Per-channel separable convolution with edge clamping.
fn convolve(img: &Image, v: &[f64], kernel: &[(isize, isize, f64)]) -> Vec<f64> {
    let (h, w) = (img.height as isize, img.width as isize);
    let mut out = vec![0.0; v.len()];
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let mut acc = 0.0;
                for &(dy, dx, k) in kernel {
                    let (yy, xx) = ((y + dy).clamp(0, h - 1), (x + dx).clamp(0, w - 1));
                    acc += k * v[((yy * w + xx) * 3 + c) as usize];
                }
                out[((y * w + x) * 3 + c) as usize] = acc;
            }
        }
    }
    out
}

fn gaussian_kernel_1d(sigma: f64) -> Vec<(isize, f64)> {
    let r = (3.0 * sigma).ceil() as isize;
    let mut k: Vec<(isize, f64)> = (-r..=r).map(|i| (i, (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())).collect();
    let sum: f64 = k.iter().map(|x| x.1).sum();
    k.iter_mut().for_each(|x| x.1 /= sum);
    k
}

fn poisson(mean: f64, rng: &mut Rng) -> f64 {
    if mean > 30.0 {
        return (mean + mean.sqrt() * rng.next_normal()).max(0.0);
    }
    let (l, mut k, mut p) = ((-mean).exp(), 0.0, 1.0);
    loop {
        p *= rng.next_f64();
        if p <= l {
            return k;
        }
        k += 1.0;
    }
}

/// A smooth random field in [0, 1] (bilinear interpolation of a coarse random grid).
fn smooth_field(h: usize, w: usize, cell: usize, rng: &mut Rng) -> Vec<f64> {
    let (gh, gw) = (h / cell + 2, w / cell + 2);
    let grid: Vec<f64> = (0..gh * gw).map(|_| rng.next_f64()).collect();
    let mut out = Vec::with_capacity(h * w);
    for y in 0..h {
        for x in 0..w {
            let (fy, fx) = (y as f64 / cell as f64, x as f64 / cell as f64);
            let (y0, x0) = (fy as usize, fx as usize);
            let (ty, tx) = (fy - y0 as f64, fx - x0 as f64);
            let g = |yy: usize, xx: usize| grid[yy * gw + xx];
            let top = g(y0, x0) * (1.0 - tx) + g(y0, x0 + 1) * tx;
            let bottom = g(y0 + 1, x0) * (1.0 - tx) + g(y0 + 1, x0 + 1) * tx;
            out.push(top * (1.0 - ty) + bottom * ty);
        }
    }
    out
}

/// A JPEG save and load at `quality` as Pillow does it (`Image.save(f, "JPEG", quality=q)`, then
/// `Image.open`): libjpeg's baseline with 4:2:0 chroma and its accurate inverse DCT, pixel for pixel
/// ([`crate::jpeg`], checked against Pillow in tests/recording.rs).
fn jpeg(img: &Image, quality: u8) -> Image {
    crate::jpeg::round_trip(img, crate::jpeg::Settings { quality, chroma_420: true, idct: crate::jpeg::Idct::Accurate })
}

/// The corrupted image. `rng` is the frame's stream.
pub fn apply(img: &Image, kind: NoiseKind, severity: u8, rng: &mut Rng) -> Image {
    let v = to_f(img);
    match kind {
        NoiseKind::Gaussian => {
            let sigma = 255.0 * level(severity, [0.02, 0.04, 0.06, 0.09, 0.12]);
            to_image(img, &v.iter().map(|x| x + sigma * rng.next_normal()).collect::<Vec<_>>())
        }
        NoiseKind::Shot => {
            let photons = level(severity, [60.0, 25.0, 12.0, 5.0, 3.0]);
            to_image(img, &v.iter().map(|x| poisson(x / 255.0 * photons, rng) / photons * 255.0).collect::<Vec<_>>())
        }
        NoiseKind::MotionBlur => {
            let half = severity.clamp(1, 5) as isize;
            let angle = rng.range(0.0, std::f64::consts::PI);
            let taps: Vec<(isize, isize, f64)> = (-half..=half)
                .map(|t| {
                    ((t as f64 * angle.sin()).round() as isize, (t as f64 * angle.cos()).round() as isize, 1.0 / (2 * half + 1) as f64)
                })
                .collect();
            to_image(img, &convolve(img, &v, &taps))
        }
        NoiseKind::GaussianBlur => {
            let k = gaussian_kernel_1d(level(severity, [0.6, 1.0, 1.5, 2.0, 3.0]));
            let horiz: Vec<(isize, isize, f64)> = k.iter().map(|&(i, w)| (0, i, w)).collect();
            let vert: Vec<(isize, isize, f64)> = k.iter().map(|&(i, w)| (i, 0, w)).collect();
            let once = convolve(img, &v, &horiz);
            to_image(img, &convolve(img, &once, &vert))
        }
        NoiseKind::Fog => {
            let strength = level(severity, [0.15, 0.25, 0.35, 0.45, 0.6]);
            let field = smooth_field(img.height, img.width, (img.width / 4).max(4), rng);
            let out: Vec<f64> = v
                .iter()
                .enumerate()
                .map(|(i, x)| {
                    let a = strength * (0.5 + 0.5 * field[i / 3]);
                    x * (1.0 - a) + 200.0 * a
                })
                .collect();
            to_image(img, &out)
        }
        NoiseKind::Jpeg => jpeg(img, level(severity, [80.0, 55.0, 35.0, 18.0, 8.0]) as u8),
        NoiseKind::BrightnessContrast => {
            let b = rng.sign() * 255.0 * level(severity, [0.04, 0.08, 0.12, 0.16, 0.22]);
            let c = 1.0 + rng.sign() * level(severity, [0.1, 0.2, 0.3, 0.4, 0.5]);
            to_image(img, &v.iter().map(|x| (x - 128.0) * c + 128.0 + b).collect::<Vec<_>>())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Image {
        let (h, w) = (32, 40);
        let mut d = Vec::new();
        for y in 0..h {
            for x in 0..w {
                d.extend_from_slice(&[(x * 6) as u8, (y * 7) as u8, if (x / 8 + y / 8) % 2 == 0 { 200 } else { 40 }]);
            }
        }
        Image::from_bytes(h, w, d)
    }

    fn mean_abs_diff(a: &Image, b: &Image) -> f64 {
        a.data.iter().zip(&b.data).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.data.len() as f64
    }

    #[test]
    fn every_kind_changes_pixels_grows_with_severity_and_is_seeded() {
        let img = scene();
        for kind in NoiseKind::ALL {
            let at = |s: u8, seed: u64| apply(&img, kind, s, &mut Rng::for_stream(seed, "agentview/0"));
            let (mild, severe) = (at(1, 3), at(5, 3));
            assert_eq!((mild.height, mild.width), (img.height, img.width));
            assert!(mean_abs_diff(&img, &mild) > 0.0, "{kind:?} changes pixels");
            assert!(mean_abs_diff(&img, &severe) > mean_abs_diff(&img, &mild), "{kind:?} grows with severity");
            assert_eq!(at(3, 9), at(3, 9), "{kind:?} is bit-identical for a seed");
        }
        let g = |seed| apply(&img, NoiseKind::Gaussian, 3, &mut Rng::for_stream(seed, "agentview/0"));
        assert_ne!(g(1), g(2), "another seed, another corruption");
    }

    #[test]
    fn jpeg_is_pillows_save_and_load() {
        // Pillow 13's `Image.save(f, "JPEG", quality=95)` then `Image.open` of this scene differs
        // from it by 6.17265625 on average (its sharp 8-pixel blue edges lose most under 4:2:0):
        // .venv/bin/python -c 'import numpy as np, io; from PIL import Image; a = np.array([[[x*6, y*7,
        // 200 if (x//8+y//8)%2==0 else 40] for x in range(40)] for y in range(32)], np.uint8); b = io.BytesIO();
        // Image.fromarray(a).save(b, "JPEG", quality=95); print(np.abs(np.asarray(Image.open(b)) - a.astype(float)).mean())'
        let img = scene();
        assert_eq!(mean_abs_diff(&img, &jpeg(&img, 95)), 6.17265625);
        assert!(mean_abs_diff(&img, &jpeg(&img, 8)) > 6.17265625);
    }
}
