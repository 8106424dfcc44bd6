"""Writes tests/fixtures/fomovla/: a complete tiny FoMoVLA checkpoint directory and the reference
outputs of every stage, computed by HF transformers' own Qwen3-VL (a randomly initialised
`Qwen3VLForConditionalGeneration` built from a config alone, nothing downloaded) and the PyTorch DiT
reference of tests/support/make_dit_fixture.py. The Rust model (harness/fomovla/src/) must
reproduce them to 1e-4 in fp32.

What it writes:
- `tokenizer.json`: a tiny byte-level BPE with Qwen2's pre-tokenizer and Qwen-VL's special tokens
  plus `<Foresight>`, trained here on LIBERO-like instructions (also copied to
  harness/fomovla/assets/demo-tokenizer.json, the tokenizer of `fomo-eval policy init-demo`);
- `config.json`, `model.safetensors` (StarVLA's tensor names: `qwen_vl_interface.model.*`,
  `action_model.*`, plus `foresight_tokens.weight`), `dataset_statistics.json`;
- `io.safetensors` + `expected.json`: two 224x224 images with instructions of different lengths
  (so the batch is left-padded), the Qwen3-VL image processor's output (PIL backend) for a small
  non-square case, token ids, M-RoPE position ids from `get_rope_index`, the FoMoVLA attention mask,
  vision features, DeepStack features, per-layer decoder states, fixed noise, the DiT velocity of
  every Euler step and the final normalized action chunk. The action head is run per sample on its
  unpadded tokens (exactly what StarVLA does at batch 1), so the Rust side, which batches with a
  padding mask, is also proven batch-invariant;
- the optional visualization heads (docs/fomovla.md, "Optional heads"), written here as plain
  PyTorch modules (`nn.Sequential`, `nn.MultiheadAttention`) whose state_dict names are the
  checkpoint's: `track_projector.*`, `visibility_head.*`, `foresight_decoder.*`, and their outputs
  (`heads_displacements`, `heads_visibility`, `heads_change`).

Needs torch + transformers + diffusers (`bash scripts/setup_oracle.sh`), then
`.venv-oracle/bin/python tests/support/make_fomovla_fixture.py`. The outputs are committed; CI never
runs this script.
"""

from __future__ import annotations

import json
import os
import shutil
import sys

import numpy as np
import torch
from safetensors.torch import save_file
from tokenizers import Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers, trainers
from transformers import PreTrainedTokenizerFast, Qwen3VLConfig, Qwen3VLForConditionalGeneration
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil, smart_resize

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from make_dit_fixture import CONFIG as DIT_CONFIG, Head  # noqa: E402  (the PyTorch DiT reference)

ROOT = os.path.dirname(os.path.dirname(HERE))
OUT = os.path.join(ROOT, "tests", "fixtures", "fomovla")
DEMO_TOKENIZER = os.path.join(ROOT, "harness", "fomovla", "assets", "demo-tokenizer.json")

# Qwen2's pre-tokenizer split (as in its tokenizer.json).
QWEN_SPLIT = r"""(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+"""
SPECIAL = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
           "<|image_pad|>", "<|video_pad|>", "<Foresight>"]
CORPUS = [
    "pick up the black bowl between the plate and the ramekin and place it on the plate",
    "pick up the black bowl next to the ramekin and place it on the plate",
    "pick up the alphabet soup and place it in the basket",
    "pick up the cream cheese and place it in the basket",
    "open the middle drawer of the cabinet",
    "put the bowl on the stove",
    "put the wine bottle on top of the cabinet",
    "open the top drawer and put the bowl inside",
    "turn on the stove and put the moka pot on it",
    "put both the alphabet soup and the tomato sauce in the basket",
    "put the white mug on the left plate and put the yellow and white mug on the right plate",
    "What action should the robot take to complete the task? user assistant",
]

K_FORESIGHT = 4
HEADS = {"track_horizon": 3, "hidden_size": 24, "decoder_num_heads": 2}
CONFIG = {
    "format": "fomo-eval/fomovla-v1",
    "architecture": "fomovla",
    "vision": {
        "depth": 3,
        "hidden_size": 32,
        "intermediate_size": 64,
        "num_heads": 2,
        "in_channels": 3,
        "patch_size": 16,
        "temporal_patch_size": 2,
        "spatial_merge_size": 2,
        "out_hidden_size": 48,
        "num_position_embeddings": 64,
        "deepstack_visual_indexes": [0, 1],
        "rope_theta": 10000.0,
    },
    "text": {
        "vocab_size": 0,  # set from the tokenizer
        "hidden_size": 48,
        "intermediate_size": 96,
        "num_hidden_layers": 3,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "head_dim": 16,
        "rms_norm_eps": 1e-6,
        "rope_theta": 5000000.0,
        "mrope_section": [4, 2, 2],
        "tie_word_embeddings": False,
    },
    "layout": {
        "order": ["instruction", "image", "foresight"],
        "num_foresight_tokens": K_FORESIGHT,
        "attention": "foresight_bidirectional",
    },
    "prompt": {
        "prefix": "<|im_start|>user\n",
        "instruction": "{instruction}",
        "suffix": "<|im_end|>\n<|im_start|>assistant\n",
        "image_token": "<|image_pad|>",
        "vision_start_token": "<|vision_start|>",
        "vision_end_token": "<|vision_end|>",
        "foresight_token": "<Foresight>",
        "pad_token": "<|endoftext|>",
    },
    "processor": {
        "input_size": [224, 224],
        "min_pixels": 65536,
        "max_pixels": 16777216,
        "image_mean": [0.5, 0.5, 0.5],
        "image_std": [0.5, 0.5, 0.5],
    },
    # The action head of the DiT fixture, unchanged: its cross-attention width is this LM's hidden size.
    "action_model": DIT_CONFIG,
    "actions": {
        "dataset": "libero_spatial_no_noops",
        "normalization": ["min_max", "min_max", "min_max", "min_max", "min_max", "min_max", "none"],
        "gripper_index": 6,
        "gripper": "open01_to_env",
    },
    "cameras": ["agentview"],
    "heads": HEADS,
}

INSTRUCTIONS = ["put the bowl on the stove", "open the top drawer and put the bowl inside"]


def build_tokenizer() -> Tokenizer:
    tok = Tokenizer(models.BPE())
    tok.normalizer = normalizers.NFC()
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(QWEN_SPLIT), behavior="isolated", invert=False),
        pre_tokenizers.ByteLevel(add_prefix_space=False, trim_offsets=False, use_regex=False),
    ])
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=420, special_tokens=SPECIAL,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(CORPUS * 4, trainer)
    return tok


def randomize(model: torch.nn.Module, gen: torch.Generator) -> None:
    """Fan-in scaled weights, non-trivial norms and biases, so a swapped or skipped op shows."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.ndim >= 2:
                table = name.endswith(("embed_tokens.weight", "pos_embed.weight"))
                fan_in = 1 if table else int(np.prod(p.shape[1:]))
                # Vision blocks write into the residual stream at half scale, so its magnitude stays
                # O(1) and an fp32 comparison at 1e-4 stays meaningful.
                scale = 0.5 if (table or ".blocks." in name) else 1.0
                p.copy_(torch.randn(p.shape, generator=gen) / np.sqrt(fan_in) * scale)
            elif "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=gen))
            else:
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))


def head_mlp(d: int, hidden: int, out: int) -> torch.nn.Sequential:
    """The track projector's published shape: LayerNorm -> Linear -> GELU -> Linear."""
    return torch.nn.Sequential(torch.nn.LayerNorm(d), torch.nn.Linear(d, hidden), torch.nn.GELU(), torch.nn.Linear(hidden, out))


class ForesightDecoder(torch.nn.Module):
    """Learned per-token queries read the K foresight states and predict each image token's future
    features: x = q + MHA(norm_q(q), norm_kv(f), norm_kv(f)); out = mlp(x)."""

    def __init__(self, d: int, tokens: int, hidden: int, heads: int) -> None:
        super().__init__()
        self.query_embed = torch.nn.Parameter(torch.zeros(tokens, d))
        self.norm_q = torch.nn.LayerNorm(d)
        self.norm_kv = torch.nn.LayerNorm(d)
        self.attn = torch.nn.MultiheadAttention(d, heads, batch_first=True)
        self.mlp = head_mlp(d, hidden, d)

    def forward(self, foresight: torch.Tensor) -> torch.Tensor:
        q = self.norm_q(self.query_embed)[None].expand(foresight.shape[0], -1, -1)
        kv = self.norm_kv(foresight)
        return self.mlp(self.query_embed[None] + self.attn(q, kv, kv, need_weights=False)[0])


def change_map(predicted: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
    """Per-token cosine distance between predicted future and current features."""
    dot = (predicted * current).sum(-1)
    return 1.0 - dot / (predicted.norm(dim=-1) * current.norm(dim=-1)).clamp_min(1e-8)


def synthetic_image(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:224, 0:224]
    base = np.stack([x, y, (x + y) // 2], axis=-1).astype(np.float64)
    img = base + 40 * np.sin(x / (7 + seed))[..., None] + rng.normal(0, 20, size=(224, 224, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def fomovla_mask(input_ids: torch.Tensor, attn: torch.Tensor, foresight_id: int) -> torch.Tensor:
    """[B, L, L] bool: causal, foresight block bidirectional, padding keys hidden; a padding query
    sees only itself (its output is never used)."""
    b, n = input_ids.shape
    causal = torch.tril(torch.ones(n, n, dtype=torch.bool))
    fs = input_ids == foresight_id
    allowed = causal[None] | (fs[:, :, None] & fs[:, None, :])
    allowed = allowed & attn.bool()[:, None, :]
    eye = torch.eye(n, dtype=torch.bool)[None]
    pad_rows = ~attn.bool()[:, :, None]
    return torch.where(pad_rows, eye, allowed)


def hf_config_of(config: dict, ids: dict[str, int]) -> Qwen3VLConfig:
    """The HF Qwen3-VL config of a fixture config, eager attention everywhere."""
    v, t = config["vision"], config["text"]
    hf_config = Qwen3VLConfig(
        vision_config=dict(
            depth=v["depth"], hidden_size=v["hidden_size"], intermediate_size=v["intermediate_size"],
            num_heads=v["num_heads"], in_channels=3, patch_size=v["patch_size"],
            temporal_patch_size=v["temporal_patch_size"], spatial_merge_size=v["spatial_merge_size"],
            out_hidden_size=v["out_hidden_size"], num_position_embeddings=v["num_position_embeddings"],
            deepstack_visual_indexes=v["deepstack_visual_indexes"], hidden_act="gelu_pytorch_tanh",
        ),
        text_config=dict(
            vocab_size=t["vocab_size"], hidden_size=t["hidden_size"], intermediate_size=t["intermediate_size"],
            num_hidden_layers=t["num_hidden_layers"], num_attention_heads=t["num_attention_heads"],
            num_key_value_heads=t["num_key_value_heads"], head_dim=t["head_dim"], rms_norm_eps=t["rms_norm_eps"],
            rope_parameters={"rope_type": "default", "rope_theta": t["rope_theta"],
                             "mrope_section": t["mrope_section"], "mrope_interleaved": True},
            attention_bias=False, pad_token_id=ids["<|endoftext|>"],
        ),
        image_token_id=ids["<|image_pad|>"], video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"], vision_end_token_id=ids["<|vision_end|>"],
        tie_word_embeddings=False,
    )
    hf_config._attn_implementation = "eager"
    hf_config.vision_config._attn_implementation = "eager"
    hf_config.text_config._attn_implementation = "eager"
    return hf_config


def main() -> None:
    os.makedirs(OUT, exist_ok=True)
    tok = build_tokenizer()
    tok.save(os.path.join(OUT, "tokenizer.json"))
    os.makedirs(os.path.dirname(DEMO_TOKENIZER), exist_ok=True)
    shutil.copyfile(os.path.join(OUT, "tokenizer.json"), DEMO_TOKENIZER)
    ids = {t: tok.token_to_id(t) for t in SPECIAL}
    config = json.loads(json.dumps(CONFIG))
    config["text"]["vocab_size"] = tok.get_vocab_size()

    v, t = config["vision"], config["text"]
    hf_config = hf_config_of(config, ids)
    gen = torch.Generator().manual_seed(0)
    vlm = Qwen3VLForConditionalGeneration(hf_config).eval()
    randomize(vlm, gen)
    head = Head(config["action_model"]).eval()
    with torch.no_grad():
        for name, p in head.named_parameters():
            if p.ndim == 1 or "future_tokens" in name or "position_embedding" in name:
                p.copy_(torch.randn(p.shape, generator=gen) * 0.02)
            else:
                p.copy_(torch.randn(p.shape, generator=gen) / np.sqrt(p.shape[1]))
    foresight = torch.randn(K_FORESIGHT, t["hidden_size"], generator=gen) * 0.5

    # --- processor -------------------------------------------------------------------------------
    proc_kwargs = dict(patch_size=v["patch_size"], temporal_patch_size=v["temporal_patch_size"],
                       merge_size=v["spatial_merge_size"], image_mean=[0.5] * 3, image_std=[0.5] * 3)
    processor = Qwen2VLImageProcessorPil(size={"shortest_edge": 65536, "longest_edge": 16777216}, **proc_kwargs)
    images = np.stack([synthetic_image(1), synthetic_image(2)])
    proc = processor(images=list(images), return_tensors="pt")
    pixel_values, grid = proc["pixel_values"], proc["image_grid_thw"]
    # A small non-square case with its own pixel bounds checks smart_resize and the patch order.
    small_proc = Qwen2VLImageProcessorPil(size={"shortest_edge": 2048, "longest_edge": 4096}, **proc_kwargs)
    small_image = synthetic_image(3)[:50, :90]
    small = small_proc(images=[small_image], return_tensors="pt")
    resize_cases = [[h, w, *smart_resize(h, w, 32, 65536, 16777216)] for h, w in
                    [(224, 224), (256, 256), (128, 128), (200, 300), (480, 640), (100, 2000), (3000, 4000)]]

    # --- prompt and tokens -----------------------------------------------------------------------
    n_image = int(grid[0].prod()) // v["spatial_merge_size"] ** 2
    p = config["prompt"]
    prompts = [
        p["prefix"] + p["instruction"].format(instruction=ins)
        + p["vision_start_token"] + p["image_token"] * n_image + p["vision_end_token"]
        + p["foresight_token"] * K_FORESIGHT + p["suffix"]
        for ins in INSTRUCTIONS
    ]
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<|endoftext|>")
    fast.padding_side = "left"
    enc = fast(prompts, padding=True, return_tensors="pt")
    input_ids, attn = enc["input_ids"], enc["attention_mask"]

    # --- forward -------------------------------------------------------------------------------
    vm = vlm.model
    with torch.no_grad():
        vis = vm.visual(pixel_values, grid_thw=grid, return_dict=True)
        image_mask = input_ids == ids["<|image_pad|>"]
        fs_mask = input_ids == ids["<Foresight>"]
        embeds = vm.language_model.embed_tokens(input_ids)
        embeds[image_mask] = vis.pooler_output
        embeds[fs_mask] = foresight.repeat(input_ids.shape[0], 1)
        mm_types = image_mask.int()
        position_ids, _ = vm.get_rope_index(input_ids, mm_types, grid, attention_mask=attn)
        allowed = fomovla_mask(input_ids, attn, ids["<Foresight>"])
        mask4d = torch.zeros(allowed.shape, dtype=torch.float32).masked_fill(~allowed, torch.finfo(torch.float32).min)[:, None]
        layer_outputs = []
        hooks = [layer.register_forward_hook(lambda m, i, o: layer_outputs.append(o[0] if isinstance(o, tuple) else o))
                 for layer in vm.language_model.layers]
        lm = vm.language_model(inputs_embeds=embeds, attention_mask=mask4d, position_ids=position_ids,
                               visual_pos_masks=image_mask, deepstack_visual_embeds=list(vis.deepstack_features))
        for h in hooks:
            h.remove()
        last_hidden = lm.last_hidden_state
        noise = torch.randn(2, config["action_model"]["action_horizon"], config["action_model"]["action_dim"], generator=gen)
        velocities, actions = [[] for _ in range(config["action_model"]["num_inference_timesteps"])], []
        for b in range(2):
            valid = attn[b].bool()
            a, vs = head.denoise(last_hidden[b, valid][None], noise[b:b + 1])
            actions.append(a[0])
            for k, vel in enumerate(vs):
                velocities[k].append(vel[0])

    # --- the optional visualization heads, on the FoMoVLA states above ---------------------------
    # Their own generator, so adding them left every tensor drawn before unchanged.
    hgen = torch.Generator().manual_seed(1)
    d, h, horizon = t["hidden_size"], HEADS["hidden_size"], HEADS["track_horizon"]
    heads = torch.nn.ModuleDict({
        "track_projector": head_mlp(d, h, 2 * horizon),
        "visibility_head": head_mlp(d, h, horizon),
        "foresight_decoder": ForesightDecoder(d, n_image, h, HEADS["decoder_num_heads"]),
    }).eval()
    randomize(heads, hgen)
    with torch.no_grad():
        heads["foresight_decoder"].query_embed.copy_(torch.randn(n_image, d, generator=hgen) * 0.5)
        b = input_ids.shape[0]
        image_states = last_hidden[image_mask].view(b, n_image, d)
        displacements = heads["track_projector"](image_states).view(b, n_image, horizon, 2)
        visibility = heads["visibility_head"](image_states).sigmoid()
        predicted = heads["foresight_decoder"](last_hidden[fs_mask].view(b, K_FORESIGHT, d))
        change = change_map(predicted, vis.pooler_output.view(b, n_image, d))

    # --- the vanilla StarVLA-GR00T layout with the same weights: image first, causal, no foresight ---
    vanilla_prompts = [
        p["prefix"] + p["vision_start_token"] + p["image_token"] * n_image + p["vision_end_token"]
        + p["instruction"].format(instruction=ins) + p["suffix"]
        for ins in INSTRUCTIONS
    ]
    venc = fast(vanilla_prompts, padding=True, return_tensors="pt")
    v_ids, v_attn = venc["input_ids"], venc["attention_mask"]
    with torch.no_grad():
        v_image_mask = v_ids == ids["<|image_pad|>"]
        v_embeds = vm.language_model.embed_tokens(v_ids)
        v_embeds[v_image_mask] = vis.pooler_output
        v_pos, _ = vm.get_rope_index(v_ids, v_image_mask.int(), grid, attention_mask=v_attn)
        v_allowed = fomovla_mask(v_ids, v_attn, -1)  # no foresight token: plain causal + padding
        v_mask4d = torch.zeros(v_allowed.shape).masked_fill(~v_allowed, torch.finfo(torch.float32).min)[:, None]
        v_last = vm.language_model(inputs_embeds=v_embeds, attention_mask=v_mask4d, position_ids=v_pos,
                                   visual_pos_masks=v_image_mask,
                                   deepstack_visual_embeds=list(vis.deepstack_features)).last_hidden_state
        v_actions = torch.stack([head.denoise(v_last[b, v_attn[b].bool()][None], noise[b:b + 1])[0][0] for b in range(2)])

    # --- checkpoint ------------------------------------------------------------------------------
    state = {f"qwen_vl_interface.model.{k}": x.contiguous() for k, x in vlm.state_dict().items()}
    state.update({f"action_model.{k}": x.contiguous() for k, x in head.state_dict().items()})
    state["foresight_tokens.weight"] = foresight.contiguous()
    state.update({k: x.contiguous() for k, x in heads.state_dict().items()})
    save_file(state, os.path.join(OUT, "model.safetensors"))
    with open(os.path.join(OUT, "config.json"), "w") as f:
        json.dump(config, f, indent=2)
    stats = {config["actions"]["dataset"]: {"action": {
        "min": [-0.9, -0.8, -0.95, -0.2, -0.3, -0.35, 0.0], "max": [0.9, 0.85, 0.95, 0.25, 0.3, 0.4, 1.0],
        "q01": [-0.7, -0.6, -0.8, -0.1, -0.2, -0.3, 0.0], "q99": [0.7, 0.6, 0.8, 0.1, 0.2, 0.3, 1.0],
        "mean": [0.0] * 7, "std": [1.0] * 7, "mask": [True] * 6 + [False]}}}
    with open(os.path.join(OUT, "dataset_statistics.json"), "w") as f:
        json.dump(stats, f, indent=2)

    io = {
        "images": torch.from_numpy(images),
        "small_image": torch.from_numpy(np.ascontiguousarray(small_image)),
        "small_pixel_values": small["pixel_values"].contiguous(),
        "small_grid_thw": small["image_grid_thw"].contiguous(),
        "grid_thw": grid.contiguous(),
        "pixel_values_row0": pixel_values[:4].contiguous(),
        "input_ids": input_ids.contiguous(),
        "attention_mask": attn.contiguous(),
        "position_ids": position_ids.contiguous(),
        "mask": allowed.to(torch.uint8).contiguous(),
        "vision_merged": vis.pooler_output.contiguous(),
        "vision_last": vis.last_hidden_state.contiguous(),
        "last_hidden": last_hidden.contiguous(),
        "noise": noise.contiguous(),
        "actions": torch.stack(actions).contiguous(),
        "vanilla_input_ids": v_ids.contiguous(),
        "vanilla_position_ids": v_pos.contiguous(),
        "vanilla_mask": v_allowed.to(torch.uint8).contiguous(),
        "vanilla_last_hidden": v_last.contiguous(),
        "vanilla_actions": v_actions.contiguous(),
        "heads_displacements": displacements.contiguous(),
        "heads_visibility": visibility.contiguous(),
        "heads_change": change.contiguous(),
    }
    for k, feat in enumerate(vis.deepstack_features):
        io[f"deepstack_{k}"] = feat.contiguous()
    for k, h in enumerate(layer_outputs):
        io[f"layer_{k}"] = h.contiguous()
    for k, vel in enumerate(velocities):
        io[f"velocity_{k}"] = torch.stack(vel).contiguous()
    save_file(io, os.path.join(OUT, "io.safetensors"))
    expected = {
        "instructions": INSTRUCTIONS,
        "prompts": prompts,
        "vanilla_prompts": vanilla_prompts,
        "special_token_ids": ids,
        "smart_resize": resize_cases,
        "small_min_pixels": 2048,
        "small_max_pixels": 4096,
        "transformers": __import__("transformers").__version__,
        "torch": torch.__version__,
    }
    with open(os.path.join(OUT, "expected.json"), "w") as f:
        json.dump(expected, f, indent=2)
    print("vocab", tok.get_vocab_size(), "seq", tuple(input_ids.shape), "vlm params",
          sum(x.numel() for x in vlm.parameters()), "head params", sum(x.numel() for x in head.parameters()))


if __name__ == "__main__":
    main()
