//! The MCAP part of a recording: Foxglove's `foxglove.RawImage` (protobuf) per camera, or with
//! `--record mcap:jpeg` `foxglove.CompressedImage` holding a baseline JPEG (fomo_core::jpeg), JSON-schema
//! channels for actions, state and events, and an `episode` metadata record. A policy with visual
//! outputs (FoMoVLA's optional heads) adds, per camera, `foxglove.ImageAnnotations` with its point
//! tracks (`/foresight/CAM/tracks`, in the camera image's pixels), its change heatmap as an image
//! (`/foresight/CAM/change`) and the raw numbers as JSON (`/foresight`).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};

use super::{overlay, protobuf, STEP_NS};
use crate::journal::EpisodeRecord;
use crate::policy::{Observation, PolicyVisuals};

pub struct McapEpisode {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    image_schema: u16,
    action: u16,
    state: u16,
    event: u16,
    sequence: u32,
    /// The JPEG quality of the camera images (`mcap:jpeg`); None: raw RGB.
    jpeg: Option<u8>,
    /// Channels added on first use (cameras, visual outputs): topic -> channel.
    lazy: BTreeMap<String, u16>,
}

/// A channel's schema: registered with the writer when the channel is first used.
enum Schema<'a> {
    /// The file's `foxglove.RawImage` schema.
    RawImage,
    /// `foxglove.CompressedImage` (protobuf).
    CompressedImage,
    /// `foxglove.ImageAnnotations` (protobuf).
    ImageAnnotations,
    /// A JSON schema: name, text.
    Json(&'a str, &'a str),
}

const ACTION_SCHEMA: &str = r#"{"title":"fomo.Action","type":"object","properties":{"step":{"type":"integer"},"action":{"type":"array","items":{"type":"number"}}}}"#;
const STATE_SCHEMA: &str = r#"{"title":"fomo.State","type":"object","properties":{"step":{"type":"integer"},"proprio":{"type":"object","additionalProperties":{"type":"array","items":{"type":"number"}}}}}"#;
/// The exact perturbation parameters of the episode (docs/liberoplus.md, docs/perturbations.md).
const PERTURBATION_SCHEMA: &str = r#"{"title":"fomo.Perturbation","type":"object","properties":{"source":{"type":"string"},"family":{"type":"string"},"severity":{"type":"integer"}},"additionalProperties":true}"#;
const EVENT_SCHEMA: &str = r#"{"title":"fomo.EpisodeEvent","type":"object","properties":{"step":{"type":"integer"},"event":{"type":"string"},"text":{"type":"string"}}}"#;
/// `PolicyVisuals` as serialized (harness/policy/src/lib.rs).
const FORESIGHT_SCHEMA: &str = r#"{"title":"fomo.Foresight","type":"object","properties":{"step":{"type":"integer"},"cameras":{"type":"array","items":{"type":"object","properties":{"camera":{"type":"string"},"grid":{"type":"array","items":{"type":"integer"}},"tracks":{"type":["object","null"]},"change":{"type":["array","null"],"items":{"type":"number"}}}}}}}"#;

impl McapEpisode {
    pub fn create(
        partial: &Path,
        instruction: &str,
        perturbation: Option<&fomo_core::perturb::Perturbation>,
        jpeg: Option<u8>,
    ) -> Result<Self> {
        let file = File::create(partial).with_context(|| format!("cannot create {}", partial.display()))?;
        let mut w = mcap::WriteOptions::new()
            // zstd chunks, as Foxglove and the mcap CLI write them: raw RGB frames shrink ~3-6x, and
            // every reader (Foxglove, `mcap`, the Python and Rust libraries) decodes them.
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(format!("fomo-eval {}", crate::VERSION))
            .create(BufWriter::new(file))?;
        let none = BTreeMap::new();
        let image_schema = w.add_schema("foxglove.RawImage", "protobuf", &protobuf::raw_image_descriptor_set())?;
        let mut json_channel = |schema: &str, text: &str, topic: &str| -> Result<u16> {
            let id = w.add_schema(schema, "jsonschema", text.as_bytes())?;
            Ok(w.add_channel(id, topic, "json", &none)?)
        };
        let action = json_channel("fomo.Action", ACTION_SCHEMA, "/action")?;
        let state = json_channel("fomo.State", STATE_SCHEMA, "/state")?;
        let event = json_channel("fomo.EpisodeEvent", EVENT_SCHEMA, "/episode")?;
        let mut r = McapEpisode { writer: Some(w), image_schema, action, state, event, sequence: 0, jpeg, lazy: BTreeMap::new() };
        r.json(r.event, 0, &serde_json::json!({"step": 0, "event": "instruction", "text": instruction}))?;
        if let Some(p) = perturbation {
            let id = r.writer.as_mut().expect("recorder is open").add_schema(
                "fomo.Perturbation",
                "jsonschema",
                PERTURBATION_SCHEMA.as_bytes(),
            )?;
            let channel = r.writer.as_mut().expect("recorder is open").add_channel(id, "/perturbation", "json", &none)?;
            r.write(channel, 0, &serde_json::to_vec(p)?)?;
        }
        Ok(r)
    }

    fn write(&mut self, channel: u16, step: usize, data: &[u8]) -> Result<()> {
        let t = step as u64 * STEP_NS;
        self.sequence += 1;
        let header = mcap::records::MessageHeader { channel_id: channel, sequence: self.sequence, log_time: t, publish_time: t };
        self.writer.as_mut().expect("recorder is open").write_to_known_channel(&header, data)?;
        Ok(())
    }

    fn json(&mut self, channel: u16, step: usize, v: &serde_json::Value) -> Result<()> {
        self.write(channel, step, &serde_json::to_vec(v)?)
    }

    /// What the policy is about to see at `step`: its images and the proprio state.
    pub fn observation(&mut self, step: usize, obs: &Observation) -> Result<()> {
        for (cam, img) in &obs.images {
            let t = step as u64 * STEP_NS;
            let (schema, msg) = match self.jpeg {
                Some(quality) => {
                    (Schema::CompressedImage, protobuf::compressed_image(t, cam, "jpeg", &fomo_core::jpeg::encode(img, quality, true)))
                }
                None => (Schema::RawImage, protobuf::raw_image(t, cam, img.width as u32, img.height as u32, &img.data)),
            };
            let channel = self.channel(&format!("/camera/{cam}"), schema)?;
            self.write(channel, step, &msg)?;
        }
        self.json(self.state, step, &serde_json::json!({"step": step, "proprio": obs.proprio}))
    }

    /// The channel of `topic`, added (with its schema) the first time it is asked for.
    fn channel(&mut self, topic: &str, schema: Schema) -> Result<u16> {
        if let Some(&c) = self.lazy.get(topic) {
            return Ok(c);
        }
        let w = self.writer.as_mut().expect("recorder is open");
        let (id, encoding) = match schema {
            Schema::RawImage => (self.image_schema, "protobuf"),
            Schema::CompressedImage => {
                (w.add_schema("foxglove.CompressedImage", "protobuf", &protobuf::compressed_image_descriptor_set())?, "protobuf")
            }
            Schema::ImageAnnotations => {
                (w.add_schema("foxglove.ImageAnnotations", "protobuf", &protobuf::image_annotations_descriptor_set())?, "protobuf")
            }
            Schema::Json(name, text) => (w.add_schema(name, "jsonschema", text.as_bytes())?, "json"),
        };
        let c = w.add_channel(id, topic, encoding, &BTreeMap::new())?;
        self.lazy.insert(topic.to_string(), c);
        Ok(c)
    }

    /// The policy's visual outputs for the observation of `step`; `sizes`: each camera's image
    /// size at that observation (annotations are in its pixels).
    pub fn visuals(&mut self, step: usize, v: &PolicyVisuals, sizes: &BTreeMap<String, (usize, usize)>) -> Result<()> {
        let t = step as u64 * STEP_NS;
        for cam in &v.cameras {
            let Some(&(w, h)) = sizes.get(&cam.camera) else { continue };
            if let Some(tracks) = &cam.tracks {
                let px = |p: &[f32; 2]| (f64::from(p[0]) * w as f64, f64::from(p[1]) * h as f64);
                let n = tracks.queries.len();
                let rgba = |i: usize, a: f64| {
                    let c = overlay::track_color(i, n);
                    [f64::from(c[0]) / 255.0, f64::from(c[1]) / 255.0, f64::from(c[2]) / 255.0, a]
                };
                let mut annotations: Vec<protobuf::Points> = (0..n)
                    .map(|i| protobuf::Points {
                        kind: protobuf::PointsType::LineStrip,
                        points: std::iter::once(&tracks.queries[i]).chain(&tracks.points[i]).map(px).collect(),
                        colors: (0..tracks.points[i].len())
                            .map(|k| rgba(i, tracks.visibility.as_ref().map_or(1.0, |v| f64::from(v[i][k]))))
                            .collect(),
                        thickness: 1.0,
                    })
                    .collect();
                annotations.push(protobuf::Points {
                    kind: protobuf::PointsType::Points,
                    points: tracks.queries.iter().map(px).collect(),
                    colors: (0..n).map(|i| rgba(i, 1.0)).collect(),
                    thickness: 3.0,
                });
                let c = self.channel(&format!("/foresight/{}/tracks", cam.camera), Schema::ImageAnnotations)?;
                self.write(c, step, &protobuf::image_annotations(t, &annotations))?;
            }
            if let Some(rgb) = overlay::change_image(cam, w, h) {
                let c = self.channel(&format!("/foresight/{}/change", cam.camera), Schema::RawImage)?;
                self.write(c, step, &protobuf::raw_image(t, &cam.camera, w as u32, h as u32, &rgb))?;
            }
        }
        let c = self.channel("/foresight", Schema::Json("fomo.Foresight", FORESIGHT_SCHEMA))?;
        self.json(c, step, &serde_json::json!({"step": step, "cameras": v.cameras}))
    }

    /// The actions executed from `step` on.
    pub fn actions(&mut self, step: usize, actions: &[Vec<f64>]) -> Result<()> {
        for (k, a) in actions.iter().enumerate() {
            self.json(self.action, step + k, &serde_json::json!({"step": step + k, "action": a}))?;
        }
        Ok(())
    }

    /// Writes the outcome and the episode's metadata and closes the file.
    pub fn finish(mut self, rec: &EpisodeRecord, policy: &str) -> Result<()> {
        let outcome = serde_json::to_value(rec.outcome)?.as_str().unwrap_or_default().to_string();
        self.json(self.event, rec.steps, &serde_json::json!({"step": rec.steps, "event": "outcome", "text": outcome}))?;
        let mut meta = BTreeMap::from([
            ("suite".to_string(), rec.suite.clone()),
            ("task_index".to_string(), rec.task_index.to_string()),
            ("task_name".to_string(), rec.task_name.clone()),
            ("instruction".to_string(), rec.instruction.clone()),
            ("trial".to_string(), rec.trial.to_string()),
            ("init_state_index".to_string(), rec.init_state_index.to_string()),
            ("seed".to_string(), rec.seed.to_string()),
            ("outcome".to_string(), outcome),
            ("steps".to_string(), rec.steps.to_string()),
            ("max_steps".to_string(), rec.max_steps.to_string()),
            ("policy".to_string(), policy.to_string()),
        ]);
        if let Some(f) = rec.family {
            meta.insert("family".into(), f.key().into());
        }
        if let Some(d) = rec.difficulty {
            meta.insert("difficulty".into(), d.to_string());
        }
        if let Some(e) = &rec.error {
            meta.insert("error".into(), e.clone());
        }
        let mut w = self.writer.take().expect("recorder is open");
        w.write_metadata(&mcap::records::Metadata { name: "episode".into(), metadata: meta })?;
        w.finish()?;
        Ok(())
    }
}
