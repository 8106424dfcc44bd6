//! FoMoVLA / StarVLA-GR00T natively in tch. So far: the flow-matching DiT action head
//! (`dit`), its configuration and strict safetensors loading, proven against a PyTorch reference
//! built from diffusers' own modules (tests/support/make_dit_fixture.py).

// Not yet reachable from the CLI: `--policy fomovla:DIR` arrives with the VLM backbone.
#![allow(dead_code)]

pub mod config;
pub mod dit;
pub mod weights;

#[cfg(test)]
mod tests {
    use std::path::Path;

    use tch::{nn, Device, Tensor};

    use super::config::ActionHeadConfig;
    use super::dit::FlowMatchingHead;
    use super::weights;

    fn fixture_dir() -> &'static Path {
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/dit"))
    }

    /// The fixture's head, built from its config, and the checkpoint's tensors (not yet loaded).
    fn fixture_head() -> (nn::VarStore, FlowMatchingHead, std::collections::BTreeMap<String, Tensor>) {
        let dir = fixture_dir();
        let config: ActionHeadConfig = serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let head = FlowMatchingHead::new(vs.root() / "action_model", &config);
        let tensors = weights::read_tensors(&[&dir.join("model.safetensors")]).unwrap();
        (vs, head, tensors)
    }

    fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// The native head reproduces the PyTorch reference step by step: the velocity of every Euler
    /// step and the final action chunk, to 1e-4 in fp32.
    #[test]
    fn dit_head_matches_the_pytorch_reference() {
        let (mut vs, head, tensors) = fixture_head();
        weights::load_strict(&mut vs, &tensors).unwrap();
        let io = weights::read_tensors(&[&fixture_dir().join("io.safetensors")]).unwrap();
        let out = head.denoise(&io["vl_embs"], &io["noise"], None);
        assert_eq!(out.velocities.len(), head.config.num_inference_timesteps);
        for (k, v) in out.velocities.iter().enumerate() {
            let err = max_abs(v, &io[&format!("velocity_{k}")]);
            eprintln!("Euler step {k}: velocity max abs error {err:e}");
            assert!(err <= 1e-4, "velocity of step {k}: max abs error {err}");
        }
        let err = max_abs(&out.actions, &io["actions"]);
        assert!(err <= 1e-4, "final actions: max abs error {err}");
    }

    #[test]
    fn checkpoint_mismatches_are_listed_together() {
        let (mut vs, _head, mut tensors) = fixture_head();
        tensors.remove("action_model.action_decoder.layer2.bias");
        tensors.insert("action_model.model.proj_out_2.weight".into(), Tensor::zeros([3, 3], (tch::Kind::Float, Device::Cpu)));
        tensors.insert("action_model.extra.weight".into(), Tensor::zeros([1], (tch::Kind::Float, Device::Cpu)));
        let err = weights::load_strict(&mut vs, &tensors).unwrap_err().to_string();
        assert!(err.contains("missing tensor action_model.action_decoder.layer2.bias"), "{err}");
        assert!(err.contains("wrong shape for action_model.model.proj_out_2.weight"), "{err}");
        assert!(err.contains("unexpected tensor action_model.extra.weight"), "{err}");
    }
}
