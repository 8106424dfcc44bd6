//! Image conventions between simulator and policy: the 180° rotation of OpenGL renders and the
//! resize to the policy's input size, with the resampling filter named explicitly (tools in the
//! field differ here, and the difference moves success rates).

use serde::{Deserialize, Serialize};

/// An 8-bit RGB image, row-major, height × width × 3.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub height: usize,
    pub width: usize,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResizeMethod {
    Nearest,
    Bilinear,
    Bicubic,
    Lanczos,
    /// OpenCV's INTER_AREA (pixel-area averaging), what StarVLA's LIBERO client uses to shrink.
    Area,
    /// The RLDS dataset builder's resize that OpenVLA's LIBERO clients apply: a JPEG round trip
    /// (quality 95), then TensorFlow's antialiased lanczos3 ([`crate::tf_image::rlds_resize`]).
    #[serde(rename = "tf_jpeg_lanczos3")]
    TfJpegLanczos3,
}

impl std::str::FromStr for ResizeMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "nearest" => Ok(Self::Nearest),
            "bilinear" => Ok(Self::Bilinear),
            "bicubic" => Ok(Self::Bicubic),
            "lanczos" => Ok(Self::Lanczos),
            "area" => Ok(Self::Area),
            "tf_jpeg_lanczos3" => Ok(Self::TfJpegLanczos3),
            other => Err(format!("unknown resize method {other:?} (nearest, bilinear, bicubic, lanczos, area, tf_jpeg_lanczos3)")),
        }
    }
}

impl Image {
    pub fn from_bytes(height: usize, width: usize, data: Vec<u8>) -> Self {
        assert_eq!(data.len(), height * width * 3, "image buffer does not match {height}x{width}x3");
        Image { height, width, data }
    }

    /// Rotating by 180° is the usual client convention for LIBERO renders (`img[::-1, ::-1]`).
    pub fn rotate_180(&self) -> Image {
        let mut out = Vec::with_capacity(self.data.len());
        for px in self.data.chunks_exact(3).rev() {
            out.extend_from_slice(px);
        }
        Image { height: self.height, width: self.width, data: out }
    }

    /// What a policy sees of a rendered frame: rotated by 180° when the suite says so (LIBERO's
    /// renders are upside down), then resized to the policy's input size with its filter. The one
    /// definition for evaluation (episode.rs) and training (`policy train`), so both see the same
    /// pixels of the same render.
    pub fn policy_view(&self, rotate_180: bool, height: usize, width: usize, method: ResizeMethod) -> Image {
        if rotate_180 {
            self.rotate_180().resize(height, width, method)
        } else {
            self.resize(height, width, method)
        }
    }

    /// Separable resampling with the filter widened by the scale factor when shrinking (antialiased),
    /// horizontal pass first with its result rounded to 8 bits, then vertical: the order and rounding
    /// of Pillow's `Image.resize`, which the field's LIBERO clients use (checked against Pillow in
    /// the tests, tests/fixtures/pil_resize.json).
    pub fn resize(&self, height: usize, width: usize, method: ResizeMethod) -> Image {
        // Not separable filtering with Pillow's arithmetic, and it changes even a same-size image.
        if method == ResizeMethod::TfJpegLanczos3 {
            return crate::tf_image::rlds_resize(self, height, width);
        }
        if height == self.height && width == self.width {
            return self.clone();
        }
        if method == ResizeMethod::Nearest {
            return self.resize_nearest(height, width);
        }
        if method == ResizeMethod::Area && height <= self.height && width <= self.width {
            return self.resize_area(height, width);
        }
        let horizontal = weights(self.width, width, method);
        let vertical = weights(self.height, height, method);
        // PIL's 8-bit arithmetic: 22-bit fixed-point coefficients and 32-bit accumulators.
        let mut tmp = vec![0u8; self.height * width * 3];
        for (row, out_row) in self.data.chunks_exact(self.width * 3).zip(tmp.chunks_exact_mut(width * 3)) {
            for ((start, ws), out_px) in horizontal.iter().zip(out_row.chunks_exact_mut(3)) {
                let mut acc = [ROUND_HALF; 3];
                for (&w, px) in ws.iter().zip(row[start * 3..].chunks_exact(3)) {
                    for c in 0..3 {
                        acc[c] += w * px[c] as i32;
                    }
                }
                for c in 0..3 {
                    out_px[c] = clip8(acc[c]);
                }
            }
        }
        // Vertically, whole rows at a time: contiguous, so the compiler vectorizes it.
        let mut out = vec![0u8; height * width * 3];
        let mut acc = vec![0i32; width * 3];
        for ((start, ws), out_row) in vertical.iter().zip(out.chunks_exact_mut(width * 3)) {
            acc.iter_mut().for_each(|a| *a = ROUND_HALF);
            for (k, &w) in ws.iter().enumerate() {
                let src = &tmp[(start + k) * width * 3..(start + k + 1) * width * 3];
                for (a, &p) in acc.iter_mut().zip(src) {
                    *a += w * p as i32;
                }
            }
            for (o, &a) in out_row.iter_mut().zip(&acc) {
                *o = clip8(a);
            }
        }
        Image { height, width, data: out }
    }

    fn resize_nearest(&self, height: usize, width: usize) -> Image {
        let rows = nearest_indices(self.height, height);
        let cols = nearest_indices(self.width, width);
        let mut out = Vec::with_capacity(height * width * 3);
        for &sy in &rows {
            for &sx in &cols {
                let i = (sy * self.width + sx) * 3;
                out.extend_from_slice(&self.data[i..i + 3]);
            }
        }
        Image { height, width, data: out }
    }
}

impl Image {
    /// OpenCV's INTER_AREA when shrinking: each output pixel is the area-weighted mean of the input
    /// pixels its footprint covers. Rows are resampled horizontally, then accumulated with their
    /// vertical weights, in f32 and in OpenCV's order, and rounded half to even like `cvRound`.
    fn resize_area(&self, height: usize, width: usize) -> Image {
        if self.height.is_multiple_of(height) && self.width.is_multiple_of(width) {
            return self.resize_area_integer(height, width);
        }
        let xs = area_taps(self.width, width);
        let ys = area_taps(self.height, height);
        let mut out = vec![0u8; height * width * 3];
        let mut row = vec![0f32; width * 3];
        let mut sum = vec![0f32; width * 3];
        for (dy, taps) in ys.iter().enumerate() {
            sum.iter_mut().for_each(|v| *v = 0.0);
            for &(sy, beta) in taps {
                row.iter_mut().for_each(|v| *v = 0.0);
                let src = &self.data[sy * self.width * 3..(sy + 1) * self.width * 3];
                for (dx, xt) in xs.iter().enumerate() {
                    for &(sx, alpha) in xt {
                        for c in 0..3 {
                            row[dx * 3 + c] += src[sx * 3 + c] as f32 * alpha;
                        }
                    }
                }
                for (s, r) in sum.iter_mut().zip(&row) {
                    *s += beta * r;
                }
            }
            for (o, s) in out[dy * width * 3..(dy + 1) * width * 3].iter_mut().zip(&sum) {
                *o = s.round_ties_even().clamp(0.0, 255.0) as u8;
            }
        }
        Image { height, width, data: out }
    }
}

impl Image {
    /// OpenCV's fast path for whole-number factors: integer block sums; 2×2 blocks round half up
    /// (its vectorised `(sum + 2) >> 2`), other sizes round `sum * (1/area)` half to even.
    fn resize_area_integer(&self, height: usize, width: usize) -> Image {
        let (fy, fx) = (self.height / height, self.width / width);
        let area = (fy * fx) as u32;
        let inv = 1.0f32 / area as f32;
        let mut out = Vec::with_capacity(height * width * 3);
        for dy in 0..height {
            for dx in 0..width {
                for c in 0..3 {
                    let mut sum = 0u32;
                    for y in dy * fy..(dy + 1) * fy {
                        for x in dx * fx..(dx + 1) * fx {
                            sum += self.data[(y * self.width + x) * 3 + c] as u32;
                        }
                    }
                    out.push(if area == 4 { ((sum + 2) >> 2) as u8 } else { (sum as f32 * inv).round_ties_even().min(255.0) as u8 });
                }
            }
        }
        Image { height, width, data: out }
    }
}

/// For each output index, the (input index, weight) pairs of its footprint (OpenCV's
/// computeResizeAreaTab).
fn area_taps(input: usize, output: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = input as f64 / output as f64;
    (0..output)
        .map(|d| {
            let f1 = d as f64 * scale;
            let f2 = f1 + scale;
            let s1 = f1.ceil() as usize;
            let s2 = (f2.floor() as usize).min(input);
            let cell = scale.min(input as f64 - f1);
            let mut taps = Vec::new();
            if s1 as f64 - f1 > 1e-3 {
                taps.push((s1 - 1, ((s1 as f64 - f1) / cell) as f32));
            }
            for s in s1..s2 {
                taps.push((s, (1.0 / cell) as f32));
            }
            if f2 - s2 as f64 > 1e-3 && s2 < input {
                taps.push((s2, ((f2 - s2 as f64).min(1.0).min(cell) / cell) as f32));
            }
            taps
        })
        .collect()
}

/// Pillow walks the sample position by repeated addition of the scale (ImagingScaleAffine); the
/// accumulated float error decides which pixel wins where a sample lands on a boundary, so we walk
/// the same way to match it pixel for pixel.
fn nearest_indices(input: usize, output: usize) -> Vec<usize> {
    let scale = input as f64 / output as f64;
    let mut pos = 0.5 * scale;
    (0..output)
        .map(|_| {
            let i = (pos as usize).min(input - 1);
            pos += scale;
            i
        })
        .collect()
}

/// Weights are fixed point with 22 fractional bits and sums start at one half, as in Pillow, so
/// results agree with it bit for bit rather than within float rounding.
const PRECISION_BITS: u32 = 22;
const ROUND_HALF: i32 = 1 << (PRECISION_BITS - 1);

fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

fn filter(method: ResizeMethod, x: f64) -> f64 {
    let x = x.abs();
    match method {
        ResizeMethod::Nearest => f64::from(u8::from(x < 0.5)),
        ResizeMethod::Bilinear | ResizeMethod::Area => (1.0 - x).max(0.0),
        ResizeMethod::Bicubic => {
            let a = -0.5;
            if x < 1.0 {
                ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
            } else if x < 2.0 {
                (((x - 5.0) * x + 8.0) * x - 4.0) * a
            } else {
                0.0
            }
        }
        ResizeMethod::Lanczos => {
            if x < 3.0 {
                sinc(x) * sinc(x / 3.0)
            } else {
                0.0
            }
        }
        ResizeMethod::TfJpegLanczos3 => unreachable!("resize() hands tf_jpeg_lanczos3 to tf_image"),
    }
}

fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let px = std::f64::consts::PI * x;
        px.sin() / px
    }
}

fn support(method: ResizeMethod) -> f64 {
    match method {
        ResizeMethod::Nearest => 0.5,
        // Area only reaches the separable path when enlarging, where OpenCV interpolates linearly.
        ResizeMethod::Bilinear | ResizeMethod::Area => 1.0,
        ResizeMethod::Bicubic => 2.0,
        ResizeMethod::Lanczos => 3.0,
        ResizeMethod::TfJpegLanczos3 => unreachable!("resize() hands tf_jpeg_lanczos3 to tf_image"),
    }
}

/// For each output index: the first input index and the fixed-point weights from there on.
fn weights(input: usize, output: usize, method: ResizeMethod) -> Vec<(usize, Vec<i32>)> {
    let scale = input as f64 / output as f64;
    let filter_scale = scale.max(1.0);
    let radius = support(method) * filter_scale;
    (0..output)
        .map(|i| {
            let center = (i as f64 + 0.5) * scale;
            let lo = ((center - radius + 0.5).max(0.0)) as usize;
            let hi = ((center + radius + 0.5) as usize).min(input);
            let ws: Vec<f64> = (lo..hi).map(|j| filter(method, (j as f64 + 0.5 - center) / filter_scale)).collect();
            let total: f64 = ws.iter().sum();
            let norm = if total == 0.0 { 1.0 } else { total };
            let fixed = ws
                .iter()
                .map(|w| {
                    let v = w / norm * (1u64 << PRECISION_BITS) as f64;
                    (if v < 0.0 { v - 0.5 } else { v + 0.5 }) as i32
                })
                .collect();
            (lo, fixed)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(h: usize, w: usize) -> Image {
        let mut data = Vec::new();
        for y in 0..h {
            for x in 0..w {
                data.extend_from_slice(&[(x * 255 / (w - 1)) as u8, (y * 255 / (h - 1)) as u8, 128]);
            }
        }
        Image::from_bytes(h, w, data)
    }

    /// Checks every case of a reference fixture (input image + expected resizes, hex-encoded) for
    /// byte-for-byte equality; `method` is the case's filter, or the fixed one given.
    fn check_fixture(file: &str, fixed: Option<ResizeMethod>) {
        let path = format!("{}/../../tests/fixtures/{file}", env!("CARGO_MANIFEST_DIR"));
        let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let dim = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap() as usize;
        let input = Image::from_bytes(dim(&doc, "height"), dim(&doc, "width"), hex::decode(doc["hex"].as_str().unwrap()).unwrap());
        for case in doc["cases"].as_array().unwrap() {
            let method = fixed.unwrap_or_else(|| case["filter"].as_str().unwrap().parse().unwrap());
            let want = hex::decode(case["hex"].as_str().unwrap()).unwrap();
            let got = input.resize(dim(case, "height"), dim(case, "width"), method);
            let off = got.data.iter().zip(&want).filter(|(a, b)| a != b).count();
            let max = got.data.iter().zip(&want).map(|(&a, &b)| (a as i32 - b as i32).abs()).max().unwrap();
            assert!(max == 0, "{method:?} {}x{}: max diff {max}, {off} of {} values differ", case["height"], case["width"], want.len());
        }
    }

    #[test]
    fn matches_pillow() {
        check_fixture("pil_resize.json", None);
    }

    #[test]
    fn area_matches_opencv() {
        check_fixture("cv2_area.json", Some(ResizeMethod::Area));
    }

    #[test]
    fn rotate_180_maps_corners() {
        let img = gradient(4, 5);
        let rot = img.rotate_180();
        assert_eq!(&rot.data[0..3], &img.data[img.data.len() - 3..]);
        assert_eq!(rot.rotate_180(), img);
    }

    #[test]
    fn resize_keeps_constant_images_constant() {
        let img = Image::from_bytes(16, 16, vec![77; 16 * 16 * 3]);
        for m in [ResizeMethod::Nearest, ResizeMethod::Bilinear, ResizeMethod::Bicubic, ResizeMethod::Lanczos] {
            let out = img.resize(7, 9, m);
            assert_eq!((out.height, out.width), (7, 9));
            assert!(out.data.iter().all(|&v| v == 77), "{m:?}");
        }
    }

    #[test]
    fn downscale_by_two_bilinear_averages_pairs() {
        // Shrinking by two widens the triangle filter to radius 2, so each output blends three inputs.
        let img = Image::from_bytes(1, 4, vec![0, 0, 0, 80, 80, 80, 160, 160, 160, 240, 240, 240]);
        let out = img.resize(1, 2, ResizeMethod::Bilinear);
        // Output 0: center 1.0, inputs 0..3 at distances .5,.5,1.5 scaled by 2 -> weights .75,.75,.25 (renormalized).
        let expected0 = ((0.75 * 0.0 + 0.75 * 80.0 + 0.25 * 160.0) / 1.75f64).round() as u8;
        assert_eq!(out.data[0], expected0);
        assert!(out.data[3] > out.data[0]);
    }
}
