//! TensorFlow's image operations as the OpenVLA family's LIBERO clients call them, reproduced so
//! the images fomo-eval sends are the ones their reference clients send:
//!
//! - [`jpeg_round_trip`]: `tf.io.decode_image(tf.image.encode_jpeg(img))` with TensorFlow's
//!   defaults (quality 95, 4:2:0; decoded with the fast integer IDCT), through [`crate::jpeg`];
//! - [`resize_lanczos3`]: `tf.image.resize(method="lanczos3", antialias=True)` (its
//!   `ScaleAndTranslate` kernel in float32: rows first, then columns), rounded half to even and
//!   clipped to 8 bits as the clients do;
//! - together, [`rlds_resize`]: the RLDS dataset builder's resize that OpenVLA and OpenVLA-OFT
//!   apply to every observation (`libero_utils.py::resize_image`, `resize_image_for_policy`);
//! - [`center_crop`]: `tf.image.crop_and_resize` of the central area, bilinear in float32
//!   (`openvla_utils.py::crop_and_resize`).
//!
//! Checked byte for byte against TensorFlow (tests/fixtures/tf_image.json, written by
//! tests/support/tf_image_fixture.py with TensorFlow's own calls).

use crate::image::Image;
use crate::jpeg::{self, Idct, Settings};

/// `tf.io.decode_image(tf.image.encode_jpeg(img), expand_animations=False, dtype=tf.uint8)`.
pub fn jpeg_round_trip(img: &Image) -> Image {
    jpeg::round_trip(img, Settings { quality: 95, chroma_420: true, idct: Idct::Fast })
}

/// The RLDS builder's resize: the JPEG round trip, then lanczos3 (the round trip happens even when
/// the size does not change, as in the clients).
pub fn rlds_resize(img: &Image, height: usize, width: usize) -> Image {
    resize_lanczos3(&jpeg_round_trip(img), height, width)
}

/// `tf.image.resize(img, (height, width), method="lanczos3", antialias=True)`, then
/// `tf.cast(tf.clip_by_value(tf.round(x), 0, 255), tf.uint8)`.
pub fn resize_lanczos3(img: &Image, height: usize, width: usize) -> Image {
    let rows = Spans::new(height, img.height);
    let cols = Spans::new(width, img.width);
    let channels = 3;
    // Rows first (GatherRows): each output row is a weighted sum of whole input rows.
    let in_row = img.width * channels;
    let mut inter = vec![0f32; height * in_row];
    for y in 0..height {
        let out = &mut inter[y * in_row..(y + 1) * in_row];
        let start = rows.starts[y];
        let real = (start + rows.span).min(img.height) - start;
        for (k, &w) in rows.weights[y * rows.span..y * rows.span + real].iter().enumerate() {
            let src = &img.data[(start + k) * in_row..(start + k + 1) * in_row];
            for (o, &s) in out.iter_mut().zip(src) {
                *o += w * f32::from(s);
            }
        }
    }
    // Then columns (GatherColumns), per pixel and channel.
    let mut data = Vec::with_capacity(height * width * channels);
    for y in 0..height {
        let row = &inter[y * in_row..(y + 1) * in_row];
        for x in 0..width {
            let start = cols.starts[x];
            let real = (start + cols.span).min(img.width) - start;
            let mut acc = [0f32; 3];
            for (k, &w) in cols.weights[x * cols.span..x * cols.span + real].iter().enumerate() {
                for c in 0..channels {
                    acc[c] += w * row[(start + k) * channels + c];
                }
            }
            data.extend(acc.iter().map(|v| v.round_ties_even().clamp(0.0, 255.0) as u8));
        }
    }
    Image::from_bytes(height, width, data)
}

/// `ComputeSpans` of TensorFlow's scale_and_translate_op.cc for the lanczos3 kernel with
/// antialiasing and no translation.
struct Spans {
    span: usize,
    starts: Vec<usize>,
    /// `span` weights per output index, zero past the index's own span.
    weights: Vec<f32>,
}

impl Spans {
    fn new(output: usize, input: usize) -> Spans {
        const RADIUS: f32 = 3.0;
        // resize_images_v2: scale = float32(new size) / float32(old size); the kernel keeps the
        // float inverse (`1.0 / scale` computed in double, then stored as float).
        let scale = output as f32 / input as f32;
        let inv_scale = (1.0f64 / f64::from(scale)) as f32;
        let kernel_scale = inv_scale.max(1.0);
        let one_over_kernel_scale = 1.0 / kernel_scale;
        let span = ((2.0 * (RADIUS * kernel_scale).ceil()) as usize + 1).min(input);
        let mut starts = vec![0usize; output];
        let mut weights = vec![0f32; output * span];
        for x in 0..output {
            let sample = (x as f32 + 0.5) * inv_scale;
            if sample < 0.0 || sample > input as f32 {
                continue;
            }
            let lo = (sample - RADIUS * kernel_scale - 0.5).ceil() as i64;
            let hi = (sample + RADIUS * kernel_scale - 0.5).floor() as i64;
            let lo = lo.clamp(0, input as i64 - 1) as usize;
            let hi = hi.clamp(0, input as i64 - 1) as usize + 1;
            let w: Vec<f32> = (lo..hi).map(|s| lanczos3(((s as f32 + 0.5 - sample) * one_over_kernel_scale).abs())).collect();
            let total: f32 = w.iter().fold(0.0, |a, &b| a + b);
            if total.abs() >= 1000.0 * f32::MIN_POSITIVE {
                let inv = 1.0 / total;
                for (k, wk) in w.iter().enumerate() {
                    weights[x * span + k] = wk * inv;
                }
            }
            starts[x] = lo;
        }
        Spans { span, starts, weights }
    }
}

/// TensorFlow's `LanczosKernelFunc(3)` in float (its pi, 3.14159265359, is f32's PI once stored).
fn lanczos3(x: f32) -> f32 {
    use std::f32::consts::PI;
    const RADIUS: f32 = 3.0;
    let x = x.abs();
    if x > RADIUS {
        return 0.0;
    }
    if x <= 1e-3 {
        return 1.0;
    }
    RADIUS * (PI * x).sin() * (PI * x / RADIUS).sin() / (PI * PI * x * x)
}

/// OpenVLA's center crop (`crop_and_resize` with `crop_scale = area`): the central `area`
/// fraction of the image (each side scaled by its square root) resized back to the same size by
/// `tf.image.crop_and_resize`'s bilinear rule, in float32 on [0, 1] (`convert_image_dtype`
/// multiplies by 1/255), clipped and converted back as `convert_image_dtype(saturate=True)` does
/// (times 255.5, truncated).
pub fn center_crop(img: &Image, area: f32) -> Image {
    let (h, w) = (img.height, img.width);
    let side = area.sqrt().clamp(0.0, 1.0);
    let offset = (1.0 - side) / 2.0;
    let (y1, x1, y2, x2) = (offset, offset, offset + side, offset + side);
    let scale = 1.0f32 / 255.0;
    let px = |y: usize, x: usize, c: usize| f32::from(img.data[(y * w + x) * 3 + c]) * scale;
    let height_scale = if h > 1 { (y2 - y1) * (h - 1) as f32 / (h - 1) as f32 } else { 0.0 };
    let width_scale = if w > 1 { (x2 - x1) * (w - 1) as f32 / (w - 1) as f32 } else { 0.0 };
    let mut out = Vec::with_capacity(img.data.len());
    for y in 0..h {
        let in_y = y1 * (h - 1) as f32 + y as f32 * height_scale;
        let (top, bottom) = (in_y.floor() as usize, (in_y.ceil() as usize).min(h - 1));
        let y_lerp = in_y - in_y.floor();
        for x in 0..w {
            let in_x = x1 * (w - 1) as f32 + x as f32 * width_scale;
            let (left, right) = (in_x.floor() as usize, (in_x.ceil() as usize).min(w - 1));
            let x_lerp = in_x - in_x.floor();
            for c in 0..3 {
                let upper = px(top, left, c) + (px(top, right, c) - px(top, left, c)) * x_lerp;
                let lower = px(bottom, left, c) + (px(bottom, right, c) - px(bottom, left, c)) * x_lerp;
                let v = (upper + (lower - upper) * y_lerp).clamp(0.0, 1.0);
                out.push((v * 255.5).clamp(0.0, 255.0) as u8);
            }
        }
    }
    Image::from_bytes(h, w, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sha2::Digest;

    fn fixture() -> serde_json::Value {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tf_image.json");
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    }

    /// tf_image_fixture.py's `pattern`.
    fn pattern(h: usize, w: usize) -> Image {
        let mut data = Vec::with_capacity(h * w * 3);
        for y in 0..h as u64 {
            for x in 0..w as u64 {
                for c in 0..3u64 {
                    let noise = ((x * 7919 + y * 104729 + c * 1299709) * 2654435761 % 4294967296) >> 24;
                    let ramp = (x * 3 + y * 2 + c * 60) % 256;
                    let edge = if (x / 9 + y / 13) % 2 == 0 { 40 } else { 0 };
                    data.push(((ramp + edge + noise / 4) % 256) as u8);
                }
            }
        }
        Image::from_bytes(h, w, data)
    }

    fn compare(name: &str, got: &Image, want: &[u8]) -> String {
        assert_eq!(got.data.len(), want.len(), "{name}: size");
        let off = got.data.iter().zip(want).filter(|(a, b)| a != b).count();
        let max = got.data.iter().zip(want).map(|(&a, &b)| (i32::from(a) - i32::from(b)).abs()).max().unwrap_or(0);
        if off == 0 {
            String::new()
        } else {
            format!("{name}: {off} of {} values differ, by up to {max}\n", want.len())
        }
    }

    #[test]
    fn matches_tensorflow_on_the_small_image() {
        let doc = fixture();
        let img = pattern(64, 48);
        let case = |k: &str| hex::decode(doc["small"]["cases"][k]["hex"].as_str().unwrap()).unwrap();
        let mut report = String::new();
        report += &compare("lanczos3_56x42", &resize_lanczos3(&img, 56, 42), &case("lanczos3_56x42"));
        report += &compare("lanczos3_40x60", &resize_lanczos3(&img, 40, 60), &case("lanczos3_40x60"));
        report += &compare("center_crop", &center_crop(&img, 0.9), &case("center_crop"));
        report += &compare("jpeg", &jpeg_round_trip(&img), &case("jpeg"));
        for (key, chroma_420) in [("jpeg_q80_444_islow", false), ("jpeg_q80_420_islow", true)] {
            let got = jpeg::round_trip(&img, Settings { quality: 80, chroma_420, idct: Idct::Accurate });
            report += &compare(key, &got, &case(key));
        }
        report += &compare("client_56", &center_crop(&rlds_resize(&img, 56, 56), 0.9), &case("client_56"));
        let odd = pattern(37, 50);
        let odd_case = |k: &str| hex::decode(doc["odd"]["cases"][k]["hex"].as_str().unwrap()).unwrap();
        report += &compare("odd jpeg", &jpeg_round_trip(&odd), &odd_case("jpeg"));
        assert!(report.is_empty(), "differs from TensorFlow {}:\n{report}", doc["tensorflow"]);
    }

    #[test]
    fn matches_tensorflow_at_the_clients_sizes() {
        let doc = fixture();
        let img = pattern(256, 256);
        let sha = |i: &Image| hex::encode(sha2::Sha256::digest(&i.data));
        let want = |k: &str| doc["full"]["cases"][k]["sha256"].as_str().unwrap().to_string();
        assert_eq!(sha(&resize_lanczos3(&img, 224, 224)), want("lanczos3_224"));
        assert_eq!(sha(&jpeg_round_trip(&img)), want("jpeg"));
        assert_eq!(sha(&center_crop(&rlds_resize(&img, 224, 224), 0.9)), want("client_224"));
    }
}
