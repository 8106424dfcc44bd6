"""Writes tests/fixtures/fomovla/training.safetensors and training.json: one training step of the
tiny FoMoVLA checkpoint of tests/fixtures/fomovla/ (written by make_fomovla_fixture.py), computed by
PyTorch with HF transformers' own Qwen3-VL and the DiT reference of make_dit_fixture.py. The native
trainer (`fomo-eval policy train`, harness/fomovla/src/train/) must reproduce its loss terms and
gradients (harness/fomovla/src/lib.rs, `one_training_step_matches_pytorch`).

The step, as StarVLA/GR00T train the action head and as the paper adds foresight:
- L_action: GR00T's flow matching. For normalized actions a, noise e and flow time t,
  x_t = (1 - t) e + t a; the DiT, conditioned on the VLM's last hidden states (each sample on its own
  unpadded tokens, as StarVLA runs it at batch 1) and on the time bucket floor(1000 t), predicts the
  velocity; L_action = mean((v - (a - e))^2) over batch, horizon and action dims.
- L_foresight: the foresight decoder reads the K foresight states and predicts each image token's
  features of the frame one chunk ahead; the target is the EMA teacher's merged vision features of
  that frame (at the first step the teacher is a copy of the student, so: the student's vision tower
  under no_grad); L_foresight = mean over tokens of 1 - cos(prediction, target).
- L = L_action + 0.1 L_foresight (the paper's weight), one backward pass.
Every module is in eval mode (no dropout: the native model has none) and float32. The batch is the
inference fixture's two left-padded samples; the future frames are two more synthetic images.

What it writes: the inputs the Rust side cannot derive (future frames, normalized actions, noise, flow
times), each loss term, the gradient of a set of named parameters (one or more from every module
group) in full, and the gradient norm of every parameter that receives one.

Needs the oracle venv (`bash scripts/setup_oracle.sh`), then
`.venv-oracle/bin/python tests/support/make_training_fixture.py`. CI never runs it.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tokenizers import Tokenizer
from transformers import Qwen3VLForConditionalGeneration
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import make_fomovla_fixture as inference  # noqa: E402  (the checkpoint's modules and inputs)
from make_dit_fixture import Head  # noqa: E402

DIR = inference.OUT
VLM = "qwen_vl_interface.model."
FORESIGHT_WEIGHT = 0.1
FLOW_TIMES = [0.3125, 0.8515625]  # exact in float32; 1000 t is far from a bucket edge
NAMED = [
    "action_model.action_decoder.layer2.weight",
    "action_model.action_encoder.layer1.weight",
    "action_model.future_tokens.weight",
    "action_model.position_embedding.weight",
    "action_model.model.transformer_blocks.0.attn1.to_k.weight",
    "action_model.model.transformer_blocks.1.attn1.to_q.weight",
    "action_model.model.timestep_encoder.timestep_embedder.linear_1.weight",
    "foresight_tokens.weight",
    "foresight_decoder.query_embed",
    "foresight_decoder.attn.in_proj_weight",
    "foresight_decoder.mlp.3.weight",
    VLM + "model.language_model.layers.0.self_attn.q_proj.weight",
    VLM + "model.language_model.layers.2.mlp.down_proj.weight",
    VLM + "model.language_model.layers.1.self_attn.k_norm.weight",
    VLM + "model.language_model.norm.weight",
    VLM + "model.language_model.embed_tokens.weight",
    VLM + "model.visual.patch_embed.proj.weight",
    VLM + "model.visual.blocks.0.attn.qkv.weight",
    VLM + "model.visual.merger.linear_fc2.weight",
    VLM + "model.visual.deepstack_merger_list.1.linear_fc1.weight",
    VLM + "model.visual.pos_embed.weight",
]


def load_modules(config: dict, ids: dict[str, int]) -> tuple[torch.nn.Module, Head, torch.nn.Module, torch.nn.Parameter]:
    """The checkpoint's VLM, action head, foresight decoder and foresight tokens, as PyTorch modules."""
    state = load_file(os.path.join(DIR, "model.safetensors"))
    vlm = Qwen3VLForConditionalGeneration(inference.hf_config_of(config, ids)).eval()
    vlm.load_state_dict({k[len(VLM):]: v for k, v in state.items() if k.startswith(VLM)}, strict=True)
    head = Head(config["action_model"]).eval()
    prefix = "action_model."
    head_state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix) and not k.endswith("pos_embed.pe")}
    head.load_state_dict(head_state, strict=False)
    missing = set(dict(head.named_parameters())) - set(head_state)
    assert not missing, missing
    t, h = config["text"], config["heads"]
    n_image = state["foresight_decoder.query_embed"].shape[0]
    decoder = inference.ForesightDecoder(t["hidden_size"], n_image, h["hidden_size"], h["decoder_num_heads"]).eval()
    decoder.load_state_dict({k[len("foresight_decoder."):]: v for k, v in state.items() if k.startswith("foresight_decoder.")})
    foresight = torch.nn.Parameter(state["foresight_tokens.weight"].clone())
    return vlm, head, decoder, foresight


def velocity(head: Head, vl_embs: torch.Tensor, x: torch.Tensor, buckets: torch.Tensor) -> torch.Tensor:
    """The head's predicted velocity at x (one step of `Head.denoise`, with gradients)."""
    horizon = head.c["action_horizon"]
    feats = head.action_encoder(x, buckets) + head.position_embedding(torch.arange(x.shape[1]))[None]
    tokens = torch.cat([head.future_tokens.weight[None].expand(x.shape[0], -1, -1), feats], dim=1)
    return head.action_decoder(head.model(tokens, vl_embs, buckets))[:, -horizon:]


def main() -> None:
    config = json.load(open(os.path.join(DIR, "config.json")))
    tok = Tokenizer.from_file(os.path.join(DIR, "tokenizer.json"))
    ids = {s: tok.token_to_id(s) for s in inference.SPECIAL}
    io = load_file(os.path.join(DIR, "io.safetensors"))
    vlm, head, decoder, foresight = load_modules(config, ids)
    v, t = config["vision"], config["text"]
    proc = Qwen2VLImageProcessorPil(size={"shortest_edge": 65536, "longest_edge": 16777216}, patch_size=v["patch_size"],
                                    temporal_patch_size=v["temporal_patch_size"], merge_size=v["spatial_merge_size"],
                                    image_mean=[0.5] * 3, image_std=[0.5] * 3)
    images = io["images"].numpy()
    future_images = np.stack([inference.synthetic_image(4), inference.synthetic_image(5)])
    now, future = proc(images=list(images), return_tensors="pt"), proc(images=list(future_images), return_tensors="pt")
    input_ids, attn = io["input_ids"], io["attention_mask"]
    b, d = input_ids.shape[0], t["hidden_size"]
    am = config["action_model"]
    gen = torch.Generator().manual_seed(7)
    actions = torch.rand(b, am["action_horizon"], am["action_dim"], generator=gen) * 2 - 1
    noise = torch.randn(b, am["action_horizon"], am["action_dim"], generator=gen)
    flow_t = torch.tensor(FLOW_TIMES, dtype=torch.float32)

    vm = vlm.model
    vis = vm.visual(now["pixel_values"], grid_thw=now["image_grid_thw"], return_dict=True)
    image_mask = input_ids == ids["<|image_pad|>"]
    fs_mask = input_ids == ids["<Foresight>"]
    embeds = vm.language_model.embed_tokens(input_ids)
    embeds = embeds.masked_scatter(image_mask[..., None], vis.pooler_output)
    embeds = embeds.masked_scatter(fs_mask[..., None], foresight.repeat(b, 1))
    position_ids, _ = vm.get_rope_index(input_ids, image_mask.int(), now["image_grid_thw"], attention_mask=attn)
    allowed = inference.fomovla_mask(input_ids, attn, ids["<Foresight>"])
    mask4d = torch.zeros(allowed.shape).masked_fill(~allowed, torch.finfo(torch.float32).min)[:, None]
    last = vm.language_model(inputs_embeds=embeds, attention_mask=mask4d, position_ids=position_ids,
                             visual_pos_masks=image_mask, deepstack_visual_embeds=list(vis.deepstack_features)).last_hidden_state

    tt = flow_t.view(-1, 1, 1)
    noisy = noise * (1.0 - tt) + actions * tt
    buckets = (flow_t * am["num_timestep_buckets"]).floor().long()
    pred = torch.cat([velocity(head, last[i, attn[i].bool()][None], noisy[i:i + 1], buckets[i:i + 1]) for i in range(b)])
    loss_action = (pred - (actions - noise)).square().mean()

    with torch.no_grad():
        target = vm.visual(future["pixel_values"], grid_thw=future["image_grid_thw"], return_dict=True).pooler_output.view(b, -1, d)
    predicted = decoder(last[fs_mask].view(b, -1, d))
    loss_foresight = inference.change_map(predicted, target).mean()
    loss = loss_action + FORESIGHT_WEIGHT * loss_foresight
    loss.backward()

    params = {VLM + k: p for k, p in vlm.named_parameters()}
    params.update({"action_model." + k: p for k, p in head.named_parameters()})
    params.update({"foresight_decoder." + k: p for k, p in decoder.named_parameters()})
    params["foresight_tokens.weight"] = foresight
    grads = {k: p.grad for k, p in params.items() if p.grad is not None}
    missing = [n for n in NAMED if n not in grads]
    assert not missing, missing
    out = {
        "future_images": torch.from_numpy(future_images),
        "actions": actions.contiguous(),
        "noise": noise.contiguous(),
        "t": flow_t,
    }
    out.update({f"grad.{n}": grads[n].contiguous() for n in NAMED})
    save_file(out, os.path.join(DIR, "training.safetensors"))
    summary = {
        "foresight_weight": FORESIGHT_WEIGHT,
        "loss": loss.item(),
        "loss_action": loss_action.item(),
        "loss_foresight": loss_foresight.item(),
        "named": NAMED,
        "grad_norms": {k: g.norm().item() for k, g in sorted(grads.items())},
        "no_grad": sorted(k for k, p in params.items() if p.grad is None),
        "transformers": __import__("transformers").__version__,
        "torch": torch.__version__,
    }
    with open(os.path.join(DIR, "training.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print("loss", summary["loss"], "action", summary["loss_action"], "foresight", summary["loss_foresight"],
          "params with a gradient", len(grads), "without", summary["no_grad"])


if __name__ == "__main__":
    main()
