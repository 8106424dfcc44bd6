//! Drawing a model's visual outputs ([`PolicyVisuals`]): colours for point tracks and the change
//! heatmap, the heatmap as an image of the camera's size, and both painted onto a frame (video).
//! MCAP and Rerun get the same colours as native annotations, so every viewer shows one picture.

use crate::image::Image;
use crate::policy::{CameraVisuals, PointTracks};

/// A track is drawn where the model thinks its point is visible.
pub const VISIBLE: f32 = 0.5;
/// The heatmap's colour scale is fixed (cosine distance 0..1, clipped), so frames and episodes
/// compare by eye.
const CHANGE_MAX: f32 = 1.0;
/// Heatmap opacity when painted under the tracks of a video frame.
const CHANGE_ALPHA: f32 = 0.4;

/// Track `i` of `n`: hues around the wheel in token order, so neighbouring tokens differ slightly
/// and the image's rows read as bands (as point-tracking visualizations usually colour queries).
pub fn track_color(i: usize, n: usize) -> [u8; 3] {
    let h = 6.0 * i as f32 / n.max(1) as f32;
    let x = 1.0 - ((h % 2.0) - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// Black -> red -> yellow -> white over 0..CHANGE_MAX.
pub fn change_color(v: f32) -> [u8; 3] {
    let t = (v / CHANGE_MAX).clamp(0.0, 1.0) * 3.0;
    let c = |x: f32| (x.clamp(0.0, 1.0) * 255.0) as u8;
    [c(t), c(t - 1.0), c(t - 2.0)]
}

/// The heatmap as an RGB image of `width` x `height`, each token's cell one flat colour.
pub fn change_image(v: &CameraVisuals, width: usize, height: usize) -> Option<Vec<u8>> {
    let values = v.change.as_ref()?;
    let [rows, cols] = v.grid;
    let mut out = Vec::with_capacity(width * height * 3);
    for y in 0..height {
        for x in 0..width {
            out.extend_from_slice(&change_color(values[(y * rows / height) * cols + x * cols / width]));
        }
    }
    Some(out)
}

/// Pixel coordinates of a point given in image fractions.
pub fn to_pixels(p: [f32; 2], img: &Image) -> (f32, f32) {
    (p[0] * img.width as f32, p[1] * img.height as f32)
}

fn put(img: &mut Image, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as usize) < img.width && (y as usize) < img.height {
        let i = (y as usize * img.width + x as usize) * 3;
        img.data[i..i + 3].copy_from_slice(&c);
    }
}

fn line(img: &mut Image, a: (f32, f32), b: (f32, f32), c: [u8; 3]) {
    let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        put(img, (a.0 + t * (b.0 - a.0)).round() as i64, (a.1 + t * (b.1 - a.1)).round() as i64, c);
    }
}

/// Each track as a polyline from its query point, a dot at the query; segments into frames where
/// the point is predicted hidden are left out.
pub fn draw_tracks(img: &mut Image, tracks: &PointTracks) {
    let n = tracks.queries.len();
    for (i, (q, points)) in tracks.queries.iter().zip(&tracks.points).enumerate() {
        let c = track_color(i, n);
        let mut prev = to_pixels(*q, img);
        for (t, p) in points.iter().enumerate() {
            let next = to_pixels(*p, img);
            if tracks.visibility.as_ref().is_none_or(|v| v[i][t] >= VISIBLE) {
                line(img, prev, next, c);
            }
            prev = next;
        }
        let (x, y) = to_pixels(*q, img);
        for (dx, dy) in [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)] {
            put(img, x.round() as i64 + dx, y.round() as i64 + dy, c);
        }
    }
}

/// The heatmap blended under the tracks: what the video shows for a camera.
pub fn paint(img: &mut Image, v: &CameraVisuals) {
    if let Some(heat) = change_image(v, img.width, img.height) {
        for (p, h) in img.data.iter_mut().zip(heat) {
            *p = ((1.0 - CHANGE_ALPHA) * *p as f32 + CHANGE_ALPHA * h as f32).round() as u8;
        }
    }
    if let Some(t) = &v.tracks {
        draw_tracks(img, t);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn visuals() -> CameraVisuals {
        CameraVisuals {
            camera: "agentview".into(),
            grid: [2, 2],
            tracks: Some(PointTracks {
                queries: vec![[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]],
                points: vec![vec![[0.5, 0.25]], vec![[0.75, 0.5]], vec![[0.25, 0.75]], vec![[0.5, 0.5]]],
                visibility: Some(vec![vec![1.0], vec![1.0], vec![1.0], vec![0.1]]),
            }),
            change: Some(vec![0.0, 0.5, 1.0, 2.0]),
        }
    }

    #[test]
    fn heatmap_cells_follow_the_token_grid_row_by_row() {
        let v = visuals();
        let img = change_image(&v, 4, 4).unwrap();
        let at = |x: usize, y: usize| [img[(y * 4 + x) * 3], img[(y * 4 + x) * 3 + 1], img[(y * 4 + x) * 3 + 2]];
        assert_eq!(at(0, 0), [0, 0, 0]);
        assert_eq!(at(3, 1), change_color(0.5));
        assert_eq!(at(0, 3), [255, 255, 255]);
        assert_eq!(at(3, 3), [255, 255, 255], "values above the scale clip");
    }

    #[test]
    fn tracks_are_drawn_where_visible_only() {
        let v = visuals();
        let mut img = Image::from_bytes(40, 40, vec![0; 40 * 40 * 3]);
        draw_tracks(&mut img, v.tracks.as_ref().unwrap());
        let px = |x: usize, y: usize| img.data[(y * 40 + x) * 3..(y * 40 + x) * 3 + 3].to_vec();
        assert_eq!(px(15, 10), track_color(0, 4).to_vec(), "track 0 runs right from (10, 10) to (20, 10)");
        assert_eq!(px(30, 15), track_color(1, 4).to_vec(), "track 1 runs down from (30, 10) to (30, 20)");
        assert_eq!(px(25, 25), vec![0, 0, 0], "track 3's only segment is predicted hidden");
        assert_eq!(px(30, 30), track_color(3, 4).to_vec(), "its query dot is still drawn");
    }
}
