"""Converts a StarVLA Qwen-GR00T (or FoMoVLA) training checkpoint into a fomo-eval checkpoint
directory (docs/fomovla.md): config.json, model.safetensors, tokenizer.json, dataset_statistics.json.

Tensor names are kept: fomo-eval's variables mirror StarVLA's state_dict
(`qwen_vl_interface.model.model.visual.*`, `qwen_vl_interface.model.model.language_model.*`,
`action_model.*`, and FoMoVLA's `foresight_tokens.weight`). Checkpoints saved with another prefix
convert with `--prefix-map OLD=NEW` (e.g. `--prefix-map module.=` for a DDP-wrapped model). The LM
head and FoMoVLA's training-only heads may stay in the file; fomo-eval skips them unless
`--heads TRACK_HORIZON,HIDDEN,DECODER_HEADS` writes a `heads` section, in which case the track
projector, visibility head and foresight decoder must follow fomo-eval's definition
(docs/fomovla.md, "Optional heads") and are drawn in recordings.

  python scripts/convert_starvla_checkpoint.py \
      --checkpoint run/checkpoints/steps_30000_pytorch_model.pt \
      --starvla-config run/config.yaml --base-vlm Qwen3-VL-4B-Instruct/ \
      --statistics run/dataset_statistics.json --dataset libero_spatial_no_noops \
      --out checkpoints/starvla-libero-spatial [--fomovla --foresight-tokens 16]

Needs torch for `.pt` files and PyYAML for YAML configs; `.safetensors` input is rewritten byte for
byte by the standard library alone (any dtype, bf16 included). Nothing here is downloaded: the base
VLM directory is the one the model was trained from.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import struct
from typing import Any

# A tensor as safetensors stores it: (dtype name, shape, raw little-endian bytes).
Raw = tuple[str, list[int], bytes]

DIT_PRESETS = {  # StarVLA's DiTConfig
    "DiT-B": {"attention_head_dim": 64, "num_attention_heads": 12},
    "DiT-L": {"attention_head_dim": 48, "num_attention_heads": 32},
}


def read_config(path: str) -> dict[str, Any]:
    with open(path) as f:
        if path.endswith((".yaml", ".yml")):
            import yaml

            return yaml.safe_load(f)
        return json.load(f)


def read_safetensors(path: str) -> dict[str, Raw]:
    """The safetensors layout: u64 header length, a JSON header of {name: {dtype, shape,
    data_offsets}}, then the data."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    header.pop("__metadata__", None)
    return {name: (h["dtype"], list(h["shape"]), data[h["data_offsets"][0]:h["data_offsets"][1]]) for name, h in header.items()}


def write_safetensors(path: str, tensors: dict[str, Raw]) -> None:
    header: dict[str, Any] = {}
    offset = 0
    for name in sorted(tensors):
        dtype, shape, raw = tensors[name]
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + len(raw)]}
        offset += len(raw)
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # the data starts 8-byte aligned
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for name in sorted(tensors):
            f.write(tensors[name][2])


TORCH_DTYPES = {"float32": "F32", "bfloat16": "BF16", "float16": "F16", "float64": "F64", "int64": "I64",
                "int32": "I32", "int16": "I16", "int8": "I8", "uint8": "U8", "bool": "BOOL"}


def load_state_dict(path: str) -> dict[str, Raw]:
    if path.endswith(".safetensors"):
        return read_safetensors(path)
    import torch

    state = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("state_dict", "model", "module"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    out = {}
    for name, t in state.items():
        t = t.detach().contiguous()
        dtype = TORCH_DTYPES[str(t.dtype).removeprefix("torch.")]
        # Through a same-width integer view, so bf16 needs no numpy support; copies never share
        # storage (tied weights become two tensors).
        width = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}[t.element_size()]
        out[name] = (dtype, list(t.shape), t.view(width).numpy().tobytes())
    return out


def convert_config(args: argparse.Namespace, starvla: dict[str, Any], base: dict[str, Any], pre: dict[str, Any]) -> dict[str, Any]:
    vc, tc = base["vision_config"], base["text_config"]
    rope = tc.get("rope_parameters") or tc.get("rope_scaling") or {}
    am = starvla["framework"]["action_model"]
    dit_cfg = dict(am.get("diffusion_model_cfg") or {})
    preset = DIT_PRESETS[am.get("action_model_type", "DiT-B")]
    vla_data = (starvla.get("datasets") or {}).get("vla_data") or {}
    size = vla_data.get("image_size") or [224, 224]
    size = [size, size] if isinstance(size, int) else list(size)
    k = args.foresight_tokens if args.fomovla else 0
    action_dim = am["action_dim"]
    modes = args.normalization.split(",") if args.normalization else ["min_max"] * (action_dim - 1) + ["none"]
    return {
        "format": "fomo-eval/fomovla-v1",
        "architecture": "fomovla" if args.fomovla else "starvla-gr00t",
        "vision": {
            "depth": vc["depth"], "hidden_size": vc["hidden_size"], "intermediate_size": vc["intermediate_size"],
            "num_heads": vc["num_heads"], "in_channels": vc.get("in_channels", 3), "patch_size": vc["patch_size"],
            "temporal_patch_size": vc["temporal_patch_size"], "spatial_merge_size": vc["spatial_merge_size"],
            "out_hidden_size": vc["out_hidden_size"], "num_position_embeddings": vc["num_position_embeddings"],
            "deepstack_visual_indexes": list(vc["deepstack_visual_indexes"]), "rope_theta": 10000.0,
        },
        "text": {
            "vocab_size": tc["vocab_size"], "hidden_size": tc["hidden_size"], "intermediate_size": tc["intermediate_size"],
            "num_hidden_layers": tc["num_hidden_layers"], "num_attention_heads": tc["num_attention_heads"],
            "num_key_value_heads": tc["num_key_value_heads"], "head_dim": tc["head_dim"], "rms_norm_eps": tc["rms_norm_eps"],
            "rope_theta": float(rope.get("rope_theta", tc.get("rope_theta", 5000000.0))),
            "mrope_section": list(rope.get("mrope_section", [24, 20, 20])),
            "tie_word_embeddings": bool(base.get("tie_word_embeddings", tc.get("tie_word_embeddings", False))),
        },
        "layout": {
            "order": ["instruction", "image", "foresight"] if k else ["image", "instruction"],
            "num_foresight_tokens": k,
            "attention": "foresight_bidirectional" if k else "causal",
        },
        "prompt": {
            "prefix": "<|im_start|>user\n",
            "instruction": (vla_data.get("CoT_prompt") or "{instruction}"),
            "suffix": "<|im_end|>\n<|im_start|>assistant\n",
            "image_token": "<|image_pad|>", "vision_start_token": "<|vision_start|>", "vision_end_token": "<|vision_end|>",
            "foresight_token": args.foresight_token, "pad_token": "<|endoftext|>",
        },
        "processor": {
            "input_size": size, "client_resize": args.client_resize,
            "min_pixels": pre.get("min_pixels") or pre.get("size", {}).get("shortest_edge", 65536),
            "max_pixels": pre.get("max_pixels") or pre.get("size", {}).get("longest_edge", 16777216),
            "image_mean": pre.get("image_mean", [0.5, 0.5, 0.5]), "image_std": pre.get("image_std", [0.5, 0.5, 0.5]),
        },
        "action_model": {
            "dit": {
                "num_layers": dit_cfg.get("num_layers", 16),
                "num_attention_heads": dit_cfg.get("num_attention_heads", preset["num_attention_heads"]),
                "attention_head_dim": dit_cfg.get("attention_head_dim", preset["attention_head_dim"]),
                "cross_attention_dim": tc["hidden_size"],
                "output_dim": dit_cfg.get("output_dim", am.get("hidden_size", 1024)),
                "interleave_self_attention": bool(dit_cfg.get("interleave_self_attention", True)),
                "norm_eps": dit_cfg.get("norm_eps", 1e-5),
                "max_num_positional_embeddings": dit_cfg.get("max_num_positional_embeddings", 512),
            },
            "action_dim": action_dim,
            "action_horizon": am["future_action_window_size"] + 1,
            "hidden_size": am.get("hidden_size", 1024),
            "num_target_vision_tokens": am.get("num_target_vision_tokens", 32),
            "max_seq_len": am.get("max_seq_len", 1024),
            "add_pos_embed": bool(am.get("add_pos_embed", True)),
            "num_inference_timesteps": am.get("num_inference_timesteps", 4),
            "num_timestep_buckets": am.get("num_timestep_buckets", 1000),
            **({"state_dim": am["state_dim"]} if am.get("state_dim") else {}),
        },
        "actions": {"dataset": args.dataset, "normalization": modes, "gripper_index": action_dim - 1, "gripper": "open01_to_env"},
        "cameras": args.cameras.split(","),
        **({"heads": parse_heads(args.heads)} if args.heads else {}),
    }


def parse_heads(spec: str) -> dict[str, int]:
    try:
        horizon, hidden, heads = (int(x) for x in spec.split(","))
    except ValueError as e:
        raise SystemExit(f"--heads takes TRACK_HORIZON,HIDDEN,DECODER_HEADS (three integers), not {spec!r}") from e
    return {"track_horizon": horizon, "hidden_size": hidden, "decoder_num_heads": heads}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--starvla-config", required=True, help="StarVLA's training config (YAML or JSON)")
    p.add_argument("--base-vlm", required=True, help="directory with the Qwen3-VL config.json, tokenizer.json, preprocessor_config.json")
    p.add_argument("--statistics", required=True, help="StarVLA's dataset_statistics.json")
    p.add_argument("--dataset", required=True, help="key in the statistics to un-normalize with")
    p.add_argument("--out", required=True)
    p.add_argument("--fomovla", action="store_true", help="FoMoVLA layout: instruction, image, foresight tokens")
    p.add_argument("--foresight-tokens", type=int, default=16)
    p.add_argument("--foresight-token", default="<Foresight>")
    p.add_argument("--normalization", help="per-dimension modes, e.g. min_max,...,none (default: LIBERO's)")
    p.add_argument("--cameras", default="agentview")
    p.add_argument("--client-resize", default="bilinear")
    p.add_argument("--prefix-map", action="append", default=[], metavar="OLD=NEW",
                   help="rename tensors starting with OLD (first match wins; an empty OLD prefixes every name)")
    p.add_argument("--heads", metavar="T,HIDDEN,DECODER_HEADS",
                   help="load the optional visualization heads (docs/fomovla.md): track horizon, MLP width, decoder attention heads")
    args = p.parse_args()

    starvla = read_config(args.starvla_config)
    base = read_config(os.path.join(args.base_vlm, "config.json"))
    pre_path = os.path.join(args.base_vlm, "preprocessor_config.json")
    pre = read_config(pre_path) if os.path.exists(pre_path) else {}
    config = convert_config(args, starvla, base, pre)

    state = load_state_dict(args.checkpoint)
    renames = [tuple(m.split("=", 1)) for m in args.prefix_map]
    tensors = {}
    for name, t in state.items():
        for old, new in renames:
            if name.startswith(old):
                name = new + name[len(old):]
                break
        if name in tensors:
            raise SystemExit(f"--prefix-map maps two tensors to {name}")
        tensors[name] = t

    os.makedirs(args.out, exist_ok=False)
    write_safetensors(os.path.join(args.out, "model.safetensors"), tensors)
    with open(os.path.join(args.out, "config.json"), "w") as f:
        json.dump(config, f, indent=2)
    shutil.copyfile(os.path.join(args.base_vlm, "tokenizer.json"), os.path.join(args.out, "tokenizer.json"))
    shutil.copyfile(args.statistics, os.path.join(args.out, "dataset_statistics.json"))
    print(f"wrote {args.out}: {len(tensors)} tensors; check it with `fomo-eval policy info {args.out}`")


if __name__ == "__main__":
    main()
