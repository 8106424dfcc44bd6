//! FoMoVLA / StarVLA-GR00T natively in tch: Qwen3-VL (vision tower with DeepStack, M-RoPE decoder),
//! the foresight tokens and their attention mask, and the GR00T flow-matching DiT action head.
//! Each stage is proven against HF transformers and a PyTorch DiT reference
//! (tests/support/make_fomovla_fixture.py, tests/support/make_dit_fixture.py).

pub mod config;
pub mod demo;
pub mod dit;
pub mod heads;
pub mod info;
pub mod layout;
pub mod model;
pub mod params;
pub mod policy;
pub mod processor;
pub mod prompt;
pub mod text;
pub mod train;
pub mod vision;
pub mod weights;

// Core modules under the names the modules here use.
use fomo_core::image;

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use tch::{nn, Device, Kind, Tensor};

    use super::config::ActionHeadConfig;
    use super::dit::FlowMatchingHead;
    use super::model::FomoVla;
    use super::processor::{smart_resize, ImageProcessor};
    use super::weights::{self, Checkpoint};
    use crate::image::Image;

    fn fixtures() -> PathBuf {
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures")).to_path_buf()
    }

    fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
        assert_eq!(a.size(), b.size(), "shapes differ");
        (a.to_kind(Kind::Double) - b.to_kind(Kind::Double)).abs().max().double_value(&[])
    }

    fn close(what: &str, a: &Tensor, b: &Tensor) {
        let err = max_abs(a, b);
        eprintln!("{what}: max abs error {err:e}");
        assert!(err <= 1e-4, "{what}: max abs error {err}");
    }

    /// The DiT fixture's head, built from its config.
    fn dit_head() -> (nn::VarStore, FlowMatchingHead) {
        let dir = fixtures().join("dit");
        let config: ActionHeadConfig = serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let head = FlowMatchingHead::new(vs.root() / "action_model", &config);
        (vs, head)
    }

    /// The native head reproduces the PyTorch reference step by step: the velocity of every Euler
    /// step and the final action chunk, to 1e-4 in fp32.
    #[test]
    fn dit_head_matches_the_pytorch_reference() {
        let (mut vs, head) = dit_head();
        let dir = fixtures().join("dit");
        Checkpoint::open_dir(&dir).unwrap().load_strict(&mut vs).unwrap();
        let io = weights::read_tensors(&[&dir.join("io.safetensors")]).unwrap();
        let out = head.denoise(&io["vl_embs"], None, &io["noise"], None);
        assert_eq!(out.velocities.len(), head.config.num_inference_timesteps);
        for (k, v) in out.velocities.iter().enumerate() {
            close(&format!("Euler step {k} velocity"), v, &io[&format!("velocity_{k}")]);
        }
        close("final actions", &out.actions, &io["actions"]);
    }

    #[test]
    fn checkpoint_mismatches_are_listed_together() {
        let (mut vs, _head) = dit_head();
        let dir = fixtures().join("dit");
        let mut tensors: Vec<(String, Tensor)> = weights::read_tensors(&[&dir.join("model.safetensors")]).unwrap().into_iter().collect();
        tensors.retain(|(n, _)| n != "action_model.action_decoder.layer2.bias");
        for (n, t) in tensors.iter_mut() {
            if n == "action_model.model.proj_out_2.weight" {
                *t = Tensor::zeros([3, 3], (Kind::Float, Device::Cpu));
            }
            if n == "action_model.action_encoder.layer1.bias" {
                *t = t.to_kind(Kind::Int64);
            }
        }
        tensors.push(("action_model.extra.weight".into(), Tensor::zeros([1], (Kind::Float, Device::Cpu))));
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("model.safetensors");
        Tensor::write_safetensors(&tensors, &file).unwrap();
        let err = Checkpoint::open_dir(tmp.path()).unwrap().load_strict(&mut vs).unwrap_err().to_string();
        assert!(err.contains("missing tensor action_model.action_decoder.layer2.bias"), "{err}");
        assert!(err.contains("wrong shape for action_model.model.proj_out_2.weight: expected [40, 32], found [3, 3]"), "{err}");
        assert!(err.contains("unsupported dtype I64 for action_model.action_encoder.layer1.bias"), "{err}");
        assert!(err.contains("unexpected tensor action_model.extra.weight"), "{err}");
        assert!(err.contains("(4 problems)"), "{err}");
    }

    struct Fixture {
        model: FomoVla,
        io: std::collections::BTreeMap<String, Tensor>,
        expected: serde_json::Value,
    }

    fn fomovla_fixture() -> Fixture {
        let dir = fixtures().join("fomovla");
        let model = FomoVla::load(&dir, Device::Cpu, Kind::Float).unwrap();
        let io = weights::read_tensors(&[&dir.join("io.safetensors")]).unwrap();
        let expected = serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
        Fixture { model, io, expected }
    }

    fn image(t: &Tensor) -> Image {
        let (h, w, _) = t.size3().unwrap();
        Image::from_bytes(h as usize, w as usize, Vec::<u8>::try_from(t.flatten(0, -1)).unwrap())
    }

    fn instructions(f: &Fixture) -> Vec<String> {
        f.expected["instructions"].as_array().unwrap().iter().map(|s| s.as_str().unwrap().to_string()).collect()
    }

    /// Every stage of the native model against HF transformers' Qwen3-VL and the DiT reference:
    /// token ids, M-RoPE position ids, the FoMoVLA mask, vision and DeepStack features, each decoder
    /// layer, the velocity of every Euler step and the final chunk, for a left-padded batch of two.
    #[test]
    fn fomovla_matches_transformers_stage_by_stage() {
        let f = fomovla_fixture();
        let imgs = f.io["images"].shallow_clone();
        let images: Vec<Image> = (0..2).map(|b| image(&imgs.get(b))).collect();
        let sets: Vec<Vec<&Image>> = images.iter().map(|i| vec![i]).collect();
        let ins = instructions(&f);
        let ins: Vec<&str> = ins.iter().map(String::as_str).collect();
        let out = f.model.forward(&sets, &ins, &f.io["noise"], false).unwrap();
        let io = &f.io;
        assert!(out.batch.input_ids.equal(&io["input_ids"]), "token ids differ from the HF tokenizer's");
        assert!(out.batch.attention.to_kind(Kind::Int64).equal(&io["attention_mask"]), "padding differs");
        assert!(out.batch.position_ids.equal(&io["position_ids"]), "M-RoPE position ids differ from get_rope_index");
        assert!(out.batch.mask.to_kind(Kind::Uint8).equal(&io["mask"]), "attention mask differs");
        close("vision merged tokens", &out.vision.merged.reshape([-1, 48]), &io["vision_merged"]);
        close("vision last block", &out.vision.last.reshape([-1, 32]), &io["vision_last"]);
        for (k, d) in out.vision.deepstack.iter().enumerate() {
            close(&format!("DeepStack tap {k}"), &d.reshape([-1, 48]), &io[&format!("deepstack_{k}")]);
        }
        for (k, h) in out.text.layers.iter().enumerate() {
            close(&format!("decoder layer {k}"), h, &io[&format!("layer_{k}")]);
        }
        close("decoder last hidden (normed)", &out.text.last_hidden, &io["last_hidden"]);
        for (k, v) in out.denoised.velocities.iter().enumerate() {
            close(&format!("Euler step {k} velocity"), v, &io[&format!("velocity_{k}")]);
        }
        close("final normalized actions", &out.denoised.actions, &io["actions"]);
    }

    /// The vanilla StarVLA-GR00T layout is the same code with another config: image first, plain
    /// causal mask, no foresight tokens, against transformers with the same weights.
    #[test]
    fn vanilla_starvla_layout_matches_transformers() {
        use super::config::{Architecture, AttentionLayout, FomoVlaConfig, Segment};
        let src = fixtures().join("fomovla");
        let tmp = tempfile::tempdir().unwrap();
        let mut config: FomoVlaConfig = serde_json::from_str(&std::fs::read_to_string(src.join("config.json")).unwrap()).unwrap();
        config.architecture = Architecture::StarvlaGr00t;
        config.layout.order = vec![Segment::Image, Segment::Instruction];
        config.layout.num_foresight_tokens = 0;
        config.layout.attention = AttentionLayout::Causal;
        std::fs::write(tmp.path().join("config.json"), serde_json::to_string(&config).unwrap()).unwrap();
        for f in ["tokenizer.json", "dataset_statistics.json"] {
            std::fs::copy(src.join(f), tmp.path().join(f)).unwrap();
        }
        let tensors: Vec<(String, Tensor)> = weights::read_tensors(&[&src.join("model.safetensors")])
            .unwrap()
            .into_iter()
            .filter(|(n, _)| !n.starts_with("foresight_tokens") && !n.starts_with(super::heads::DECODER))
            .collect();
        Tensor::write_safetensors(&tensors, tmp.path().join("model.safetensors")).unwrap();
        let model = FomoVla::load(tmp.path(), Device::Cpu, Kind::Float).unwrap();

        let f = fomovla_fixture();
        let imgs = f.io["images"].shallow_clone();
        let images: Vec<Image> = (0..2).map(|b| image(&imgs.get(b))).collect();
        let ins = instructions(&f);
        let per_image = model.tokens_per_image().unwrap();
        for (i, want) in ins.iter().zip(f.expected["vanilla_prompts"].as_array().unwrap()) {
            assert_eq!(model.prompt.text(i, 1, per_image), want.as_str().unwrap());
        }
        let out = model.forward(&[vec![&images[0]], vec![&images[1]]], &[&ins[0], &ins[1]], &f.io["noise"], false).unwrap();
        assert!(out.batch.input_ids.equal(&f.io["vanilla_input_ids"]));
        assert!(out.batch.position_ids.equal(&f.io["vanilla_position_ids"]));
        assert!(out.batch.mask.to_kind(Kind::Uint8).equal(&f.io["vanilla_mask"]));
        close("vanilla decoder last hidden", &out.text.last_hidden, &f.io["vanilla_last_hidden"]);
        close("vanilla final actions", &out.denoised.actions, &f.io["vanilla_actions"]);
    }

    /// Each sample gives the same chunk alone as in a padded batch.
    #[test]
    fn batching_does_not_change_a_sample() {
        let f = fomovla_fixture();
        let imgs = f.io["images"].shallow_clone();
        let images: Vec<Image> = (0..2).map(|b| image(&imgs.get(b))).collect();
        let ins = instructions(&f);
        let both = f.model.forward(&[vec![&images[0]], vec![&images[1]]], &[&ins[0], &ins[1]], &f.io["noise"], false).unwrap();
        let alone = f.model.forward(&[vec![&images[0]]], &[&ins[0]], &f.io["noise"].narrow(0, 0, 1), false).unwrap();
        close("padded sample vs alone", &both.denoised.actions.narrow(0, 0, 1), &alone.denoised.actions);
    }

    /// bf16: the VLM's weights and activations in bfloat16, the action head in float32 (as in
    /// StarVLA); the result stays near the fp32 one.
    #[test]
    fn bf16_runs_the_vlm_in_bfloat16_and_the_head_in_float32() {
        let dir = fixtures().join("fomovla");
        let f = fomovla_fixture();
        let model = FomoVla::load(&dir, Device::Cpu, Kind::BFloat16).unwrap();
        for (name, t) in model.vs.variables() {
            let float = name.starts_with(super::model::ACTION_MODEL) || super::heads::RUNNABLE.iter().any(|h| name.starts_with(h));
            let want = if float { Kind::Float } else { Kind::BFloat16 };
            assert_eq!(t.kind(), want, "{name}");
        }
        let imgs = f.io["images"].shallow_clone();
        let images: Vec<Image> = (0..2).map(|b| image(&imgs.get(b))).collect();
        let ins = instructions(&f);
        let out = model.forward(&[vec![&images[0]], vec![&images[1]]], &[&ins[0], &ins[1]], &f.io["noise"], true).unwrap();
        assert_eq!(out.text.last_hidden.kind(), Kind::BFloat16);
        // The heads run in float32 on the bf16 model's states.
        let heads = out.heads.as_ref().unwrap();
        assert_eq!(heads.change.as_ref().unwrap().kind(), Kind::Float);
        assert!(max_abs(heads.change.as_ref().unwrap(), &f.io["heads_change"]) < 0.1);
        let valid = f.io["attention_mask"].to_kind(Kind::Bool).unsqueeze(-1);
        let err = (out.text.last_hidden.to_kind(Kind::Float) - &f.io["last_hidden"]).abs().masked_select(&valid).max().double_value(&[]);
        eprintln!("bf16 decoder states: max abs error {err:e}; actions {:e}", max_abs(&out.denoised.actions, &f.io["actions"]));
        assert!(err < 0.15, "bf16 decoder states drift {err}");
        assert!(max_abs(&out.denoised.actions, &f.io["actions"]) < 0.05);
    }

    /// The optional heads against their PyTorch reference: track displacements, visibility and the
    /// change heatmap; asking for them leaves the actions bit-identical.
    #[test]
    fn optional_heads_match_the_pytorch_reference() {
        let f = fomovla_fixture();
        assert!(f.model.has_heads());
        let imgs = f.io["images"].shallow_clone();
        let images: Vec<Image> = (0..2).map(|b| image(&imgs.get(b))).collect();
        let sets = [vec![&images[0]], vec![&images[1]]];
        let ins = instructions(&f);
        let ins = [ins[0].as_str(), ins[1].as_str()];
        let out = f.model.forward(&sets, &ins, &f.io["noise"], true).unwrap();
        let heads = out.heads.as_ref().expect("the fixture carries all three heads");
        close("track displacements", heads.displacements.as_ref().unwrap(), &f.io["heads_displacements"]);
        close("visibility", heads.visibility.as_ref().unwrap(), &f.io["heads_visibility"]);
        close("change heatmap", heads.change.as_ref().unwrap(), &f.io["heads_change"]);
        let plain = f.model.forward(&sets, &ins, &f.io["noise"], false).unwrap();
        assert!(plain.heads.is_none(), "heads run only when asked");
        assert!(plain.denoised.actions.equal(&out.denoised.actions));

        // As the recorder gets them: absolute positions from each token's centre, row by row.
        let with = f.model.act_with_visuals(&sets, &ins, &f.io["noise"], true).unwrap();
        let without = f.model.act_with_visuals(&sets, &ins, &f.io["noise"], false).unwrap();
        let (chunk, visuals) = with[1].as_ref().unwrap();
        assert_eq!(chunk, &without[1].as_ref().unwrap().0);
        assert!(without[1].as_ref().unwrap().1.is_none());
        let cam = &visuals.as_ref().unwrap().cameras[0];
        assert_eq!((cam.camera.as_str(), cam.grid), ("agentview", [8, 8]));
        let tracks = cam.tracks.as_ref().unwrap();
        assert_eq!((tracks.queries.len(), tracks.points[0].len()), (64, 3));
        assert_eq!(tracks.queries[9], [1.5 / 8.0, 1.5 / 8.0], "token 9 is row 1, column 1");
        let d = &f.io["heads_displacements"];
        let want = tracks.queries[9][0] as f64 + d.double_value(&[1, 9, 2, 0]);
        assert!((tracks.points[9][2][0] as f64 - want).abs() < 1e-4);
        assert!((tracks.visibility.as_ref().unwrap()[5][1] as f64 - f.io["heads_visibility"].double_value(&[1, 5, 1])).abs() < 1e-4);
        assert!((cam.change.as_ref().unwrap()[63] as f64 - f.io["heads_change"].double_value(&[1, 63])).abs() < 1e-4);
    }

    /// Heads are built from what the checkpoint carries: none without their tensors (the action
    /// path is then exactly the vanilla one), ignored without a `heads` section, refused when broken.
    #[test]
    fn heads_are_built_only_from_what_the_checkpoint_carries() {
        let src = fixtures().join("fomovla");
        let copy = |keep: &dyn Fn(&str) -> bool, config: &dyn Fn(&mut serde_json::Value), edit: &dyn Fn(&str, Tensor) -> Tensor| {
            let tmp = tempfile::tempdir().unwrap();
            let mut c: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(src.join("config.json")).unwrap()).unwrap();
            config(&mut c);
            std::fs::write(tmp.path().join("config.json"), c.to_string()).unwrap();
            for f in ["tokenizer.json", "dataset_statistics.json"] {
                std::fs::copy(src.join(f), tmp.path().join(f)).unwrap();
            }
            let tensors: Vec<(String, Tensor)> = weights::read_tensors(&[&src.join("model.safetensors")])
                .unwrap()
                .into_iter()
                .filter(|(n, _)| keep(n))
                .map(|(n, t)| {
                    let t = edit(&n, t);
                    (n, t)
                })
                .collect();
            Tensor::write_safetensors(&tensors, tmp.path().join("model.safetensors")).unwrap();
            tmp
        };
        let no_heads = |n: &str| weights::optional_head(n).is_none();
        let same = |_: &mut serde_json::Value| {};
        let keep = |_: &str, t: Tensor| t;
        let bare = copy(&no_heads, &same, &keep);
        let model = FomoVla::load(bare.path(), Device::Cpu, Kind::Float).unwrap();
        assert!(!model.has_heads());
        let f = fomovla_fixture();
        assert_eq!(model.vs.variables().len() + 27, f.model.vs.variables().len(), "27 head tensors in the fixture");
        let unconfigured = copy(&|_| true, &|c| drop(c.as_object_mut().unwrap().remove("heads")), &keep);
        assert!(
            !FomoVla::load(unconfigured.path(), Device::Cpu, Kind::Float).unwrap().has_heads(),
            "no heads section: the tensors are ignored"
        );
        let only_tracks = copy(&|n| !n.starts_with("visibility_head") && !n.starts_with("foresight_decoder"), &same, &keep);
        let m = FomoVla::load(only_tracks.path(), Device::Cpu, Kind::Float).unwrap();
        let imgs = f.io["images"].shallow_clone();
        let img = image(&imgs.get(0));
        let out = m.forward(&[vec![&img]], &["put the bowl on the stove"], &f.io["noise"].narrow(0, 0, 1), true).unwrap();
        let h = out.heads.unwrap();
        assert!(h.displacements.is_some() && h.visibility.is_none() && h.change.is_none());
        let broken =
            copy(&|n| n != "track_projector.1.bias", &same, &|n, t| if n == "track_projector.3.weight" { t.narrow(0, 0, 4) } else { t });
        let err = format!("{:#}", FomoVla::load(broken.path(), Device::Cpu, Kind::Float).err().unwrap());
        assert!(
            err.contains("missing tensor track_projector.1.bias")
                && err.contains("wrong shape for track_projector.3.weight: expected [6, 24], found [4, 24]"),
            "{err}"
        );
    }

    #[test]
    fn prompt_text_is_the_chat_template() {
        let f = fomovla_fixture();
        let per_image = f.model.tokens_per_image().unwrap();
        for (ins, want) in instructions(&f).iter().zip(f.expected["prompts"].as_array().unwrap()) {
            assert_eq!(f.model.prompt.text(ins, 1, per_image), want.as_str().unwrap());
        }
        let err = f.model.prompt.encode("put the <|image_pad|> down", 1, per_image).unwrap_err().to_string();
        assert!(err.contains("special-token text"), "{err}");
    }

    #[test]
    fn processor_matches_qwen_vl() {
        let f = fomovla_fixture();
        for case in f.expected["smart_resize"].as_array().unwrap() {
            let v: Vec<usize> = case.as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect();
            assert_eq!(smart_resize(v[0], v[1], 32, 65536, 16777216).unwrap(), (v[2], v[3]), "smart_resize({}, {})", v[0], v[1]);
        }
        // A non-square image with small pixel bounds: resize, normalization and patch order.
        let mut pc = f.model.config.processor.clone();
        pc.min_pixels = f.expected["small_min_pixels"].as_u64().unwrap() as usize;
        pc.max_pixels = f.expected["small_max_pixels"].as_u64().unwrap() as usize;
        let proc = ImageProcessor::new(&f.model.config.vision, &pc);
        let out = proc.process(&image(&f.io["small_image"])).unwrap();
        let grid = &f.io["small_grid_thw"];
        assert_eq!((out.grid_h as i64, out.grid_w as i64), (grid.int64_value(&[0, 1]), grid.int64_value(&[0, 2])));
        // HF repeats the frame in both temporal taps of each patch; the native processor keeps one.
        let one_frame = |t: &Tensor| t.view([t.size()[0], 3, 2, 16 * 16]).select(2, 0).reshape([t.size()[0], -1]);
        close("small image pixel values", &out.pixel_values, &one_frame(&f.io["small_pixel_values"]));
        // The main path: 224x224 becomes 256x256, 64 merged tokens.
        let main = f.model.config.processor.clone();
        let p = ImageProcessor::new(&f.model.config.vision, &main).process(&image(&f.io["images"].get(0))).unwrap();
        assert_eq!((p.grid_h, p.grid_w), (16, 16));
        close("first pixel rows", &p.pixel_values.narrow(0, 0, 4), &one_frame(&f.io["pixel_values_row0"]));
    }

    fn refs(sets: &[Vec<Image>]) -> Vec<Vec<&Image>> {
        sets.iter().map(|s| s.iter().collect()).collect()
    }

    /// One training step of the native trainer's objective against PyTorch
    /// (tests/support/make_training_fixture.py: HF Qwen3-VL, the DiT reference, the foresight
    /// decoder): the action and foresight loss terms and their weighted sum to 1e-4, the full
    /// gradient of named parameters from every module group, and the gradient norm of every
    /// parameter. The teacher is the student's copy, as at a run's first step.
    #[test]
    fn one_training_step_matches_pytorch() {
        let f = fomovla_fixture();
        let dir = fixtures().join("fomovla");
        let tr = weights::read_tensors(&[&dir.join("training.safetensors")]).unwrap();
        let expected: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("training.json")).unwrap()).unwrap();
        let sets_of = |t: &Tensor| (0..t.size()[0]).map(|b| vec![image(&t.get(b))]).collect::<Vec<_>>();
        let (now, future) = (sets_of(&f.io["images"]), sets_of(&tr["future_images"]));
        let ins = instructions(&f);
        let ins: Vec<&str> = ins.iter().map(String::as_str).collect();
        let inputs = f.model.inputs(&refs(&now), &ins).unwrap();
        let teacher = super::train::foresight::Teacher::from_student(&f.model, 0.999).unwrap();
        let targets = teacher.targets(&f.model, &f.model.pixels(&refs(&future)).unwrap());
        let losses = f.model.losses(&inputs, &tr["actions"], &tr["noise"], &tr["t"], Some(&targets)).unwrap();
        let foresight = losses.foresight.as_ref().expect("the fixture checkpoint has a foresight decoder");
        let loss = &losses.action + foresight * expected["foresight_weight"].as_f64().unwrap();
        for (what, ours, key) in
            [("L_action", &losses.action, "loss_action"), ("L_foresight", foresight, "loss_foresight"), ("L", &loss, "loss")]
        {
            let (a, b) = (ours.double_value(&[]), expected[key].as_f64().unwrap());
            eprintln!("{what}: {a} (PyTorch {b})");
            assert!((a - b).abs() <= 1e-4, "{what}: {a} against PyTorch's {b}");
        }
        loss.backward();
        let vars: std::collections::HashMap<String, Tensor> = f.model.vs.variables().into_iter().collect();
        let grad = |name: &str| vars.get(name).unwrap_or_else(|| panic!("the model has no {name}")).grad();
        // Gradients span orders of magnitude: each is compared at 1e-4 of its own largest entry.
        for name in expected["named"].as_array().unwrap().iter().map(|n| n.as_str().unwrap()) {
            let reference = &tr[&format!("grad.{name}")];
            let scale = reference.abs().max().double_value(&[]).max(1e-6);
            let err = max_abs(&grad(name), reference);
            eprintln!("grad {name}: max abs error {err:e} (largest entry {scale:e})");
            assert!(err <= 1e-4 * scale, "grad {name}: max abs error {err} at a largest entry of {scale}");
        }
        let norms = expected["grad_norms"].as_object().unwrap();
        for (name, reference) in norms {
            let (ours, reference) = (grad(name).norm().double_value(&[]), reference.as_f64().unwrap());
            // The absolute floor: a gradient that is zero in exact arithmetic (a key bias, which
            // softmax cancels) is float noise of ~1e-8 on either side.
            assert!((ours - reference).abs() <= 1e-4 * reference + 1e-6, "grad norm {name}: {ours} against PyTorch's {reference}");
        }
        // Nothing else receives a gradient (the unused heads, lm_head).
        for (name, v) in &vars {
            let g = v.grad();
            if g.defined() && !norms.contains_key(name) {
                assert_eq!(g.abs().max().double_value(&[]), 0.0, "{name} has a gradient PyTorch's step does not give it");
            }
        }
    }
}
