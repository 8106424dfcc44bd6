//! A JPEG encode-then-decode of an RGB image, pixel for pixel what libjpeg(-turbo) produces with
//! baseline settings, without the entropy coding (it is lossless, so the pixels do not depend on
//! it). Clients that train on JPEG-stored datasets round-trip their observations the same way
//! (OpenVLA's `tf.image.encode_jpeg` then `tf.io.decode_image`, tests in fomo-policy's tf_image).
//!
//! Encoder (libjpeg's `jpeg_set_defaults` + `jpeg_set_quality(q, TRUE)`): fixed-point RGB->YCbCr
//! (jccolor.c), 4:2:0 chroma by `h2v2_downsample` (2x2 means with alternating bias 1, 2) or none,
//! edges replicated to whole blocks, the accurate integer forward DCT (jfdctint.c) and rounding
//! quantization by the standard tables scaled to the quality (jcparam.c).
//! Decoder: dequantization and the fast (`JDCT_IFAST`, jidctfst.c) or accurate (`JDCT_ISLOW`,
//! jidctint.c) integer inverse DCT with libjpeg's range limiting, `h2v2_fancy_upsample`
//! (triangle filter, jdsample.c) and fixed-point YCbCr->RGB (jdcolor.c).

use crate::image::Image;

/// The decoder's inverse DCT (libjpeg's `dct_method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Idct {
    /// `JDCT_ISLOW`, libjpeg's default.
    Accurate,
    /// `JDCT_IFAST`, TensorFlow's default for `decode_jpeg` / `decode_image`.
    Fast,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settings {
    /// 1..=100, as `jpeg_set_quality`.
    pub quality: u8,
    /// 4:2:0 (libjpeg's default) instead of full-resolution chroma.
    pub chroma_420: bool,
    pub idct: Idct,
}

const LUMA: [u32; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51, 87, 80, 62, 18, 22,
    37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
];
const CHROMA: [u32; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99, 47, 66, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
];

/// `jpeg_quality_scaling` + `jpeg_add_quant_table(..., force_baseline = TRUE)`.
fn quant_table(basic: &[u32; 64], quality: u8) -> [i32; 64] {
    let q = u32::from(quality.clamp(1, 100));
    let scale = if q < 50 { 5000 / q } else { 200 - q * 2 };
    basic.map(|b| ((b * scale + 50) / 100).clamp(1, 255) as i32)
}

/// One plane of samples, padded to whole 8x8 blocks.
struct Plane {
    width: usize,
    height: usize,
    data: Vec<i32>,
}

impl Plane {
    fn at(&self, y: usize, x: usize) -> i32 {
        self.data[y * self.width + x]
    }
}

pub fn round_trip(img: &Image, s: Settings) -> Image {
    let (w, h) = (img.width, img.height);
    let c = Coded::new(img, s.quality, s.chroma_420);
    let y = reconstruct(&c.y, c.mx * c.mcu, c.my * c.mcu, &c.luma_q, s.idct);
    let chroma = |blocks: &[[i32; 64]]| {
        let plane = reconstruct(blocks, c.mx * 8, c.my * 8, &c.chroma_q, s.idct);
        if s.chroma_420 {
            upsample(&plane, w.div_ceil(2), h.div_ceil(2), w, h)
        } else {
            (0..h).flat_map(|r| plane.data[r * plane.width..r * plane.width + w].to_vec()).collect()
        }
    };
    let (cb, cr) = (chroma(&c.cb), chroma(&c.cr));
    let mut out = Vec::with_capacity(w * h * 3);
    for r in 0..h {
        for col in 0..w {
            out.extend(ycc_to_rgb(y.at(r, col), cb[r * w + col], cr[r * w + col]));
        }
    }
    Image::from_bytes(h, w, out)
}

/// A baseline JFIF file of `img` (the standard Huffman tables of the JPEG spec's Annex K), whose
/// pixels, decoded by libjpeg with `idct`, are [`round_trip`]'s.
pub fn encode(img: &Image, quality: u8, chroma_420: bool) -> Vec<u8> {
    let c = Coded::new(img, quality, chroma_420);
    entropy::file(img.width, img.height, chroma_420, [&c.luma_q, &c.chroma_q], [&c.y, &c.cb, &c.cr], c.mx, c.my)
}

/// The encoder's output before entropy coding: each component's quantized blocks, row by row over
/// whole MCUs (16x16 pixels for 4:2:0, 8x8 otherwise). Blocks past the image's own are edge
/// repetitions that every decoder crops.
struct Coded {
    luma_q: [i32; 64],
    chroma_q: [i32; 64],
    y: Vec<[i32; 64]>,
    cb: Vec<[i32; 64]>,
    cr: Vec<[i32; 64]>,
    /// MCUs across and down, and their size in pixels.
    mx: usize,
    my: usize,
    mcu: usize,
}

impl Coded {
    fn new(img: &Image, quality: u8, chroma_420: bool) -> Coded {
        let (w, h) = (img.width, img.height);
        let (ycc_y, ycc_cb, ycc_cr) = rgb_to_ycc(img);
        let luma_q = quant_table(&LUMA, quality);
        let chroma_q = quant_table(&CHROMA, quality);
        let mcu = if chroma_420 { 16 } else { 8 };
        let (mx, my) = (w.div_ceil(mcu), h.div_ceil(mcu));
        let y = quantize(&pad(&ycc_y, w, h, mx * mcu, my * mcu), &luma_q);
        let chroma = |p: &[i32]| {
            if chroma_420 {
                quantize(&pad_rows(&downsample(p, w, h, mx * 8), mx * 8, h.div_ceil(2), my * 8), &chroma_q)
            } else {
                quantize(&pad(p, w, h, mx * 8, my * 8), &chroma_q)
            }
        };
        let (cb, cr) = (chroma(&ycc_cb), chroma(&ycc_cr));
        Coded { luma_q, chroma_q, y, cb, cr, mx, my, mcu }
    }
}

mod entropy;

const SCALEBITS: i32 = 16;
const ONE_HALF: i32 = 1 << (SCALEBITS - 1);

fn fix(x: f64) -> i32 {
    (x * f64::from(1 << SCALEBITS) + 0.5) as i32
}

/// jccolor.c `rgb_ycc_convert`.
fn rgb_to_ycc(img: &Image) -> (Vec<i32>, Vec<i32>, Vec<i32>) {
    let cbcr_offset = 128 << SCALEBITS;
    let n = img.width * img.height;
    let (mut y, mut cb, mut cr) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    for px in img.data.chunks_exact(3) {
        let (r, g, b) = (i32::from(px[0]), i32::from(px[1]), i32::from(px[2]));
        y.push((fix(0.29900) * r + fix(0.58700) * g + fix(0.11400) * b + ONE_HALF) >> SCALEBITS);
        cb.push((-fix(0.16874) * r - fix(0.33126) * g + fix(0.5) * b + cbcr_offset + ONE_HALF - 1) >> SCALEBITS);
        cr.push((fix(0.5) * r - fix(0.41869) * g - fix(0.08131) * b + cbcr_offset + ONE_HALF - 1) >> SCALEBITS);
    }
    (y, cb, cr)
}

/// jdcolor.c `ycc_rgb_convert` (its tables computed inline), clamped by `range_limit`.
fn ycc_to_rgb(y: i32, cb: i32, cr: i32) -> [u8; 3] {
    let (cb, cr) = (cb - 128, cr - 128);
    let r = y + ((fix(1.40200) * cr + ONE_HALF) >> SCALEBITS);
    let g = y + ((-fix(0.34414) * cb + ONE_HALF - fix(0.71414) * cr) >> SCALEBITS);
    let b = y + ((fix(1.77200) * cb + ONE_HALF) >> SCALEBITS);
    [r, g, b].map(|v| v.clamp(0, 255) as u8)
}

/// A `w`x`h` plane widened to `pw`x`ph` by repeating its last column and row (libjpeg's
/// `expand_right_edge` / `expand_bottom_edge`).
fn pad(p: &[i32], w: usize, h: usize, pw: usize, ph: usize) -> Plane {
    let mut data = Vec::with_capacity(pw * ph);
    for r in 0..ph {
        let row = &p[r.min(h - 1) * w..r.min(h - 1) * w + w];
        data.extend_from_slice(row);
        data.extend(std::iter::repeat_n(row[w - 1], pw - w));
    }
    Plane { width: pw, height: ph, data }
}

/// A plane of `pw`-wide rows, `h` of them real, given more rows by repeating the last.
fn pad_rows(p: &[i32], pw: usize, h: usize, ph: usize) -> Plane {
    let mut data = p[..pw * h].to_vec();
    for _ in h..ph {
        data.extend_from_within((h - 1) * pw..h * pw);
    }
    Plane { width: pw, height: ph, data }
}

/// jcsample.c `h2v2_downsample`: the full-resolution plane (`w`x`h`, its right edge repeated out to
/// twice the output width, an odd last row paired with itself) averaged over 2x2 with a bias that
/// alternates 1, 2 along each output row. Returns `out_w`-wide rows, ceil(h/2) of them.
fn downsample(p: &[i32], w: usize, h: usize, out_w: usize) -> Vec<i32> {
    let at = |r: usize, c: usize| p[r.min(h - 1) * w + c.min(w - 1)];
    let mut out = Vec::with_capacity(out_w * h.div_ceil(2));
    for r in 0..h.div_ceil(2) {
        let mut bias = 1;
        for c in 0..out_w {
            let (r0, c0) = (2 * r, 2 * c);
            out.push((at(r0, c0) + at(r0, c0 + 1) + at(r0 + 1, c0) + at(r0 + 1, c0 + 1) + bias) >> 2);
            bias ^= 3;
        }
    }
    out
}

/// jdsample.c `h2v2_fancy_upsample` of the decoded `cw`x`ch` chroma (the block-padded plane `p`),
/// the rows above the first and below the last being those rows themselves; cropped to `w`x`h`.
fn upsample(p: &Plane, cw: usize, ch: usize, w: usize, h: usize) -> Vec<i32> {
    let mut out = vec![0i32; w * h];
    for r in 0..ch {
        for v in 0..2 {
            let out_r = 2 * r + v;
            if out_r >= h {
                break;
            }
            let far = if v == 0 { r.saturating_sub(1) } else { (r + 1).min(ch - 1) };
            let colsum = |c: usize| p.at(r, c) * 3 + p.at(far, c);
            let mut row = Vec::with_capacity(2 * cw);
            if cw <= 2 {
                // jinit_upsampler: fancy only when the plane is wider than 2; else each sample is
                // repeated 2x2 (h2v2_upsample).
                row.extend((0..cw).flat_map(|c| [p.at(r, c); 2]));
            } else {
                row.extend([(colsum(0) * 4 + 8) >> 4, (colsum(0) * 3 + colsum(1) + 7) >> 4]);
                for c in 1..cw - 1 {
                    row.extend([(colsum(c) * 3 + colsum(c - 1) + 8) >> 4, (colsum(c) * 3 + colsum(c + 1) + 7) >> 4]);
                }
                row.extend([(colsum(cw - 1) * 3 + colsum(cw - 2) + 8) >> 4, (colsum(cw - 1) * 4 + 7) >> 4]);
            }
            out[out_r * w..out_r * w + w].copy_from_slice(&row[..w]);
        }
    }
    out
}

/// The quantized DCT coefficients (natural order) of every 8x8 block of a padded plane, row by row.
fn quantize(p: &Plane, q: &[i32; 64]) -> Vec<[i32; 64]> {
    let mut blocks = Vec::with_capacity(p.data.len() / 64);
    for by in (0..p.height).step_by(8) {
        for bx in (0..p.width).step_by(8) {
            let mut block = [0i32; 64];
            for r in 0..8 {
                for c in 0..8 {
                    block[r * 8 + c] = p.at(by + r, bx + c) - 128;
                }
            }
            fdct_islow(&mut block);
            // jcdctmgr.c: the DCT's output is 8x too large, so the divisor is the table entry x 8;
            // the quotient rounds half away from zero.
            blocks.push(std::array::from_fn(|i| {
                let (v, d) = (block[i], q[i] << 3);
                if v < 0 {
                    -((-v + (d >> 1)) / d)
                } else {
                    (v + (d >> 1)) / d
                }
            }));
        }
    }
    blocks
}

/// The decoder's side of [`quantize`]: a `width` x `height` plane from its blocks.
fn reconstruct(blocks: &[[i32; 64]], width: usize, height: usize, q: &[i32; 64], idct: Idct) -> Plane {
    let ifast_mult = ifast_multipliers(q);
    let mut data = vec![0i32; width * height];
    let per_row = width / 8;
    for (i, coef) in blocks.iter().enumerate() {
        let (by, bx) = (i / per_row * 8, i % per_row * 8);
        let pixels = match idct {
            Idct::Fast => idct_ifast(coef, &ifast_mult),
            Idct::Accurate => idct_islow(coef, q),
        };
        for r in 0..8 {
            for c in 0..8 {
                data[(by + r) * width + bx + c] = i32::from(pixels[r * 8 + c]);
            }
        }
    }
    Plane { width, height, data }
}

/// `(x + 2^(n-1)) >> n`, libjpeg's DESCALE.
fn descale(x: i64, n: u32) -> i64 {
    (x + (1 << (n - 1))) >> n
}

/// jfdctint.c `jpeg_fdct_islow` (CONST_BITS 13, PASS1_BITS 2), in place on centered samples.
fn fdct_islow(d: &mut [i32; 64]) {
    const CB: u32 = 13;
    const P1: u32 = 2;
    let m = |v: i64, k: i64| v * k;
    for pass in 0..2 {
        for i in 0..8 {
            let idx = |k: usize| if pass == 0 { i * 8 + k } else { k * 8 + i };
            let x: [i64; 8] = std::array::from_fn(|k| i64::from(d[idx(k)]));
            let (tmp0, tmp7) = (x[0] + x[7], x[0] - x[7]);
            let (tmp1, tmp6) = (x[1] + x[6], x[1] - x[6]);
            let (tmp2, tmp5) = (x[2] + x[5], x[2] - x[5]);
            let (tmp3, tmp4) = (x[3] + x[4], x[3] - x[4]);
            let (tmp10, tmp13, tmp11, tmp12) = (tmp0 + tmp3, tmp0 - tmp3, tmp1 + tmp2, tmp1 - tmp2);
            let (s, out_even) = if pass == 0 {
                (CB - P1, [(tmp10 + tmp11) << P1, (tmp10 - tmp11) << P1])
            } else {
                (CB + P1, [descale(tmp10 + tmp11, P1), descale(tmp10 - tmp11, P1)])
            };
            let z1 = m(tmp12 + tmp13, 4433);
            let o2 = descale(z1 + m(tmp13, 6270), s);
            let o6 = descale(z1 + m(tmp12, -15137), s);
            let (z1, z2, z3, z4) = (tmp4 + tmp7, tmp5 + tmp6, tmp4 + tmp6, tmp5 + tmp7);
            let z5 = m(z3 + z4, 9633);
            let (t4, t5, t6, t7) = (m(tmp4, 2446), m(tmp5, 16819), m(tmp6, 25172), m(tmp7, 12299));
            let (z1, z2) = (m(z1, -7373), m(z2, -20995));
            let (z3, z4) = (m(z3, -16069) + z5, m(z4, -3196) + z5);
            let out = [
                out_even[0],
                descale(t7 + z1 + z4, s),
                o2,
                descale(t6 + z2 + z3, s),
                out_even[1],
                descale(t5 + z2 + z4, s),
                o6,
                descale(t4 + z1 + z3, s),
            ];
            for k in 0..8 {
                d[idx(k)] = out[k] as i32;
            }
        }
    }
}

/// The post-IDCT range limit (jdmaster.c `prepare_range_limit_table`): a value v (centered on 0,
/// taken modulo 1024 as `& RANGE_MASK` does) becomes clamp(v + 128, 0, 255).
fn range_limit(v: i64) -> u8 {
    let t = (v & 1023) as i32;
    match t {
        0..=127 => (t + 128) as u8,
        128..=383 => 255,
        384..=895 => 0,
        _ => (t - 896) as u8,
    }
}

/// jddctmgr.c: the fast IDCT's dequantization multipliers, the table scaled by the AAN factors
/// (14 bits) down to IFAST_SCALE_BITS (2).
fn ifast_multipliers(q: &[i32; 64]) -> [i32; 64] {
    const AANSCALES: [i32; 64] = [
        16384, 22725, 21407, 19266, 16384, 12873, 8867, 4520, 22725, 31521, 29692, 26722, 22725, 17855, 12299, 6270, 21407, 29692, 27969,
        25172, 21407, 16819, 11585, 5906, 19266, 26722, 25172, 22654, 19266, 15137, 10426, 5315, 16384, 22725, 21407, 19266, 16384, 12873,
        8867, 4520, 12873, 17855, 16819, 15137, 12873, 10114, 6967, 3552, 8867, 12299, 11585, 10426, 8867, 6967, 4799, 2446, 4520, 6270,
        5906, 5315, 4520, 3552, 2446, 1247,
    ];
    std::array::from_fn(|i| descale(i64::from(q[i]) * i64::from(AANSCALES[i]), 12) as i32)
}

/// jidctfst.c `jpeg_idct_ifast` (CONST_BITS 8, PASS1_BITS 2, truncating shifts).
fn idct_ifast(coef: &[i32; 64], mult: &[i32; 64]) -> [u8; 64] {
    let m = |v: i64, k: i64| (v * k) >> 8;
    // One 1-D pass of the AAN butterfly on x[0..8].
    let butterfly = |x: [i64; 8]| -> [i64; 8] {
        let (tmp10, tmp11) = (x[0] + x[4], x[0] - x[4]);
        let tmp13 = x[2] + x[6];
        let tmp12 = m(x[2] - x[6], 362) - tmp13;
        let (tmp0, tmp3, tmp1, tmp2) = (tmp10 + tmp13, tmp10 - tmp13, tmp11 + tmp12, tmp11 - tmp12);
        let (z13, z10, z11, z12) = (x[5] + x[3], x[5] - x[3], x[1] + x[7], x[1] - x[7]);
        let tmp7 = z11 + z13;
        let tmp11 = m(z11 - z13, 362);
        let z5 = m(z10 + z12, 473);
        let tmp10 = m(z12, 277) - z5;
        let tmp12 = m(z10, -669) + z5;
        let tmp6 = tmp12 - tmp7;
        let tmp5 = tmp11 - tmp6;
        let tmp4 = tmp10 + tmp5;
        [tmp0 + tmp7, tmp1 + tmp6, tmp2 + tmp5, tmp3 - tmp4, tmp3 + tmp4, tmp2 - tmp5, tmp1 - tmp6, tmp0 - tmp7]
    };
    let mut ws = [0i64; 64];
    for c in 0..8 {
        let x: [i64; 8] = std::array::from_fn(|r| i64::from(coef[r * 8 + c]) * i64::from(mult[r * 8 + c]));
        let col = if x[1..].iter().all(|&v| v == 0) { [x[0]; 8] } else { butterfly(x) };
        for r in 0..8 {
            ws[r * 8 + c] = col[r];
        }
    }
    let mut out = [0u8; 64];
    for r in 0..8 {
        let x: [i64; 8] = std::array::from_fn(|c| ws[r * 8 + c]);
        let row = if x[1..].iter().all(|&v| v == 0) { [x[0]; 8] } else { butterfly(x) };
        for c in 0..8 {
            out[r * 8 + c] = range_limit(row[c] >> 5);
        }
    }
    out
}

/// jidctint.c `jpeg_idct_islow` (CONST_BITS 13, PASS1_BITS 2, rounding shifts).
fn idct_islow(coef: &[i32; 64], q: &[i32; 64]) -> [u8; 64] {
    const CB: u32 = 13;
    const P1: u32 = 2;
    let pass = |x: [i64; 8], first: bool| -> [i64; 8] {
        let s = if first { CB - P1 } else { CB + P1 + 3 };
        let z2 = x[2];
        let z3 = x[6];
        let z1 = (z2 + z3) * 4433;
        let tmp2 = z1 + z3 * -15137;
        let tmp3 = z1 + z2 * 6270;
        let (z2, z3) = (x[0], x[4]);
        // The first pass rounds here ("+ ONE << (CONST_BITS-PASS1_BITS-1)"), the second adds the
        // rounding and the sample offset in descale.
        let tmp0 = (z2 + z3) << CB;
        let tmp1 = (z2 - z3) << CB;
        let (tmp10, tmp13, tmp11, tmp12) = (tmp0 + tmp3, tmp0 - tmp3, tmp1 + tmp2, tmp1 - tmp2);
        let (t0, t1, t2, t3) = (x[7], x[5], x[3], x[1]);
        let (z1, z2, z3, z4) = (t0 + t3, t1 + t2, t0 + t2, t1 + t3);
        let z5 = (z3 + z4) * 9633;
        let (t0, t1, t2, t3) = (t0 * 2446, t1 * 16819, t2 * 25172, t3 * 12299);
        let (z1, z2) = (z1 * -7373, z2 * -20995);
        let (z3, z4) = (z3 * -16069 + z5, z4 * -3196 + z5);
        let (t0, t1, t2, t3) = (t0 + z1 + z3, t1 + z2 + z4, t2 + z2 + z3, t3 + z1 + z4);
        [tmp10 + t3, tmp11 + t2, tmp12 + t1, tmp13 + t0, tmp13 - t0, tmp12 - t1, tmp11 - t2, tmp10 - t3].map(|v| descale(v, s))
    };
    let mut ws = [0i64; 64];
    for c in 0..8 {
        let x: [i64; 8] = std::array::from_fn(|r| i64::from(coef[r * 8 + c]) * i64::from(q[r * 8 + c]));
        let col = if x[1..].iter().all(|&v| v == 0) { [x[0] << P1; 8] } else { pass(x, true) };
        for r in 0..8 {
            ws[r * 8 + c] = col[r];
        }
    }
    let mut out = [0u8; 64];
    for r in 0..8 {
        let x: [i64; 8] = std::array::from_fn(|c| ws[r * 8 + c]);
        let row = pass(x, false);
        for c in 0..8 {
            out[r * 8 + c] = range_limit(row[c]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flat_image_survives_and_the_tables_scale_like_libjpeg() {
        assert_eq!(quant_table(&LUMA, 95)[..4], [2, 1, 1, 2]);
        assert_eq!(quant_table(&LUMA, 50), LUMA.map(|v| v as i32));
        let flat = Image::from_bytes(16, 24, [90u8, 140, 200].repeat(16 * 24));
        for idct in [Idct::Fast, Idct::Accurate] {
            let out = round_trip(&flat, Settings { quality: 95, chroma_420: true, idct });
            assert!(out.data.iter().zip(&flat.data).all(|(a, b)| (i32::from(*a) - i32::from(*b)).abs() <= 1), "{idct:?}");
        }
    }

    #[test]
    fn range_limit_clamps_like_the_table() {
        assert_eq!([range_limit(-200), range_limit(-128), range_limit(0), range_limit(127), range_limit(300)], [0, 0, 128, 255, 255]);
    }
}
