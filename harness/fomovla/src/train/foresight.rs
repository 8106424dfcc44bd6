//! The foresight objective's teacher: an exponential moving average of the student's vision tower
//! (momentum 0.999 in the paper), whose merged features of the frame T steps ahead are the
//! targets the foresight decoder learns to predict from the K foresight states. The teacher never
//! receives gradients; it follows the student after every optimizer step, and its weights are
//! saved beside the optimizer's moments so that a resumed run computes the same targets.

use std::collections::HashMap;

use anyhow::{anyhow, bail, Result};
use tch::{nn, Device, Kind, Tensor};

use crate::model::{FomoVla, Pixels, VLM_PREFIX};
use crate::vision::VisionTower;

/// The student's vision tower variables start with this (`qwen_vl_interface.model.model.visual.`).
fn vision_prefix() -> String {
    format!("{VLM_PREFIX}.visual.")
}

pub struct Teacher {
    vs: nn::VarStore,
    tower: VisionTower,
    momentum: f64,
}

impl Teacher {
    /// A copy of the student's vision tower, at the same variable names.
    pub fn from_student(model: &FomoVla, momentum: f64) -> Result<Self> {
        if !(0.0..1.0).contains(&momentum) {
            bail!("the teacher's momentum must be in [0, 1), got {momentum}");
        }
        let vs = nn::VarStore::new(model.device);
        let mut p = vs.root();
        for part in VLM_PREFIX.split('.') {
            p = &p / part;
        }
        let tower = VisionTower::new(&p / "visual", &model.config.vision);
        let mut teacher = Teacher { vs, tower, momentum };
        teacher.follow(model, 0.0)?;
        Ok(teacher)
    }

    /// `teacher = m * teacher + (1 - m) * student` for every vision variable (m = 0 copies).
    fn follow(&mut self, model: &FomoVla, m: f64) -> Result<()> {
        let student: HashMap<String, Tensor> = model.vs.variables().into_iter().filter(|(n, _)| n.starts_with(&vision_prefix())).collect();
        let mut mine = self.vs.variables();
        if mine.len() != student.len() {
            bail!("the teacher has {} vision variables, the student {}", mine.len(), student.len());
        }
        tch::no_grad(|| {
            for (name, t) in mine.iter_mut() {
                let s = student.get(name).ok_or_else(|| anyhow!("the student has no {name}"))?.to_kind(t.kind());
                if m == 0.0 {
                    t.copy_(&s);
                } else {
                    let _ = t.g_mul_scalar_(m).g_add_(&(s * (1.0 - m)));
                }
            }
            Ok(())
        })
    }

    /// After an optimizer step: one step of the moving average.
    pub fn update(&mut self, model: &FomoVla) -> Result<()> {
        self.follow(model, self.momentum)
    }

    /// The targets: the teacher's merged features of `future` (the frames T steps ahead, built
    /// with the student's processor), [B, N, D], without gradients.
    pub fn targets(&self, model: &FomoVla, future: &Pixels) -> Tensor {
        tch::no_grad(|| model.image_features(&self.tower, future).to_kind(Kind::Float))
    }

    /// The teacher's weights in name order (saved as `train/teacher.safetensors`).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut named: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    }

    /// Restores [`Teacher::state`]: every variable, nothing else.
    pub fn load_state(&mut self, saved: &[(String, Tensor)]) -> Result<()> {
        let saved: HashMap<&str, &Tensor> = saved.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let mut mine = self.vs.variables();
        if saved.len() != mine.len() {
            bail!("the saved teacher has {} tensors, the model's vision tower {}", saved.len(), mine.len());
        }
        tch::no_grad(|| {
            for (name, t) in mine.iter_mut() {
                let s = saved.get(name.as_str()).ok_or_else(|| anyhow!("the saved teacher has no {name}"))?;
                if s.size() != t.size() {
                    bail!("the saved teacher's {name} is {:?}, the model's {:?}", s.size(), t.size());
                }
                t.copy_(&s.to_device(Device::Cpu).to_kind(t.kind()).to_device(t.device()));
            }
            Ok(())
        })
    }
}
