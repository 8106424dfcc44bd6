//! The Rerun part of a recording (`--record rerun`): one `.rrd` per episode, written by the Rerun
//! SDK without a viewer. Entities: `camera/NAME` (the images the policy saw), `action/DIM` and
//! `state/KEY/DIM` scalars, and `events` text (instruction, perturbation, outcome, error), all on a
//! `step` sequence timeline (policy steps, warm-up excluded). A policy's visual outputs go under
//! the camera they belong to, so the camera's 2D view draws them over its image:
//! `camera/NAME/tracks` (line strips), `camera/NAME/track_queries` (points) and
//! `camera/NAME/change` (the heatmap, a half-transparent image).

use std::path::Path;

use anyhow::{Context, Result};

use super::overlay;
use crate::journal::EpisodeRecord;
use crate::policy::{Observation, PolicyVisuals};

pub struct RerunEpisode {
    rec: Option<rerun::RecordingStream>,
}

impl RerunEpisode {
    pub fn create(partial: &Path, instruction: &str, perturbation: Option<&fomo_core::perturb::Perturbation>) -> Result<Self> {
        let rec = rerun::RecordingStreamBuilder::new("fomo-eval")
            .save(partial)
            .with_context(|| format!("cannot create {}", partial.display()))?;
        let r = RerunEpisode { rec: Some(rec) };
        r.stream().set_time_sequence("step", 0);
        r.text("instruction", instruction)?;
        if let Some(p) = perturbation {
            r.text("perturbation", &serde_json::to_string(p)?)?;
        }
        Ok(r)
    }

    fn stream(&self) -> &rerun::RecordingStream {
        self.rec.as_ref().expect("recorder is open")
    }

    fn text(&self, what: &str, text: &str) -> Result<()> {
        self.stream().log("events", &rerun::TextLog::new(format!("{what}: {text}")))?;
        Ok(())
    }

    pub fn observation(&mut self, step: usize, obs: &Observation) -> Result<()> {
        let rec = self.stream();
        rec.set_time_sequence("step", step as i64);
        for (cam, img) in &obs.images {
            rec.log(format!("camera/{cam}"), &rerun::Image::from_rgb24(img.data.clone(), [img.width as u32, img.height as u32]))?;
        }
        for (key, values) in &obs.proprio {
            for (i, v) in values.iter().enumerate() {
                rec.log(format!("state/{key}/{i}"), &rerun::Scalars::single(*v))?;
            }
        }
        Ok(())
    }

    /// The policy's visual outputs for the observation of `step` (the step timeline is already
    /// there); `sizes`: each camera's image size at that observation.
    pub fn visuals(&mut self, v: &PolicyVisuals, sizes: &std::collections::BTreeMap<String, (usize, usize)>) -> Result<()> {
        let rec = self.stream();
        for cam in &v.cameras {
            let Some(&(w, h)) = sizes.get(&cam.camera) else { continue };
            let px = |p: &[f32; 2]| [p[0] * w as f32, p[1] * h as f32];
            if let Some(t) = &cam.tracks {
                let n = t.queries.len();
                let colors: Vec<rerun::Color> =
                    (0..n).map(|i| overlay::track_color(i, n)).map(|[r, g, b]| rerun::Color::from_rgb(r, g, b)).collect();
                let strips: Vec<Vec<[f32; 2]>> =
                    t.queries.iter().zip(&t.points).map(|(q, pts)| std::iter::once(q).chain(pts).map(px).collect()).collect();
                rec.log(
                    format!("camera/{}/tracks", cam.camera),
                    &rerun::LineStrips2D::new(strips).with_colors(colors.clone()).with_draw_order(10.0),
                )?;
                rec.log(
                    format!("camera/{}/track_queries", cam.camera),
                    &rerun::Points2D::new(t.queries.iter().map(px)).with_colors(colors).with_radii([1.5]).with_draw_order(11.0),
                )?;
            }
            if let Some(rgb) = overlay::change_image(cam, w, h) {
                let rgba: Vec<u8> = rgb.chunks(3).flat_map(|c| [c[0], c[1], c[2], 128]).collect();
                rec.log(
                    format!("camera/{}/change", cam.camera),
                    &rerun::Image::from_rgba32(rgba, [w as u32, h as u32]).with_draw_order(5.0),
                )?;
            }
        }
        Ok(())
    }

    pub fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()> {
        let rec = self.stream();
        for (k, a) in actions.iter().enumerate() {
            rec.set_time_sequence("step", (step + k) as i64);
            for (i, v) in a.iter().enumerate() {
                rec.log(format!("action/{i}"), &rerun::Scalars::single(*v))?;
            }
        }
        Ok(())
    }

    pub fn finish(mut self, rec: &EpisodeRecord) -> Result<()> {
        self.stream().set_time_sequence("step", rec.steps as i64);
        let outcome = serde_json::to_value(rec.outcome)?.as_str().unwrap_or_default().to_string();
        self.text("outcome", &format!("{outcome} after {} steps", rec.steps))?;
        if let Some(e) = &rec.error {
            self.text("error", e)?;
        }
        let stream = self.rec.take().expect("recorder is open");
        stream.flush_blocking().context("flushing the .rrd file")?;
        drop(stream);
        Ok(())
    }
}
