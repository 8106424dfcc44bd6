//! The Rerun part of a recording (`--record rerun`): one `.rrd` per episode, written by the Rerun
//! SDK without a viewer. Entities: `camera/NAME` (the images the policy saw), `action/DIM` and
//! `state/KEY/DIM` scalars, and `events` text (instruction, perturbation, outcome, error), all on a
//! `step` sequence timeline (policy steps, warm-up excluded).

use std::path::Path;

use anyhow::{Context, Result};

use crate::journal::EpisodeRecord;
use crate::policy::Observation;

pub struct RerunEpisode {
    rec: Option<rerun::RecordingStream>,
}

impl RerunEpisode {
    pub fn create(partial: &Path, instruction: &str, perturbation: Option<&serde_json::Value>) -> Result<Self> {
        let rec = rerun::RecordingStreamBuilder::new("fomo-eval")
            .save(partial)
            .with_context(|| format!("cannot create {}", partial.display()))?;
        let r = RerunEpisode { rec: Some(rec) };
        r.stream().set_time_sequence("step", 0);
        r.text("instruction", instruction)?;
        if let Some(p) = perturbation {
            r.text("perturbation", &p.to_string())?;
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
