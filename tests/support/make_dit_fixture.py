"""Writes tests/fixtures/dit/: a tiny, randomly initialised GR00T/StarVLA flow-matching action head
built from diffusers' own modules (Timesteps, TimestepEmbedding, Attention, FeedForward,
SinusoidalPositionalEmbedding), with StarVLA's module tree so the state_dict names are the ones a
converted StarVLA checkpoint has, plus fixed inputs, fixed noise and the reference outputs of every
Euler step. The Rust head (harness/fomovla/src/dit.rs) must reproduce them to 1e-4.

Needs torch + diffusers, which CI does not install: `bash scripts/setup_oracle.sh`, then
`.venv-oracle/bin/python tests/support/make_dit_fixture.py`. The fixture is committed.
"""

from __future__ import annotations

import json
import os

import torch
from diffusers.models.attention import Attention, FeedForward
from diffusers.models.embeddings import SinusoidalPositionalEmbedding, TimestepEmbedding, Timesteps
from safetensors.torch import save_file
from torch import nn
import torch.nn.functional as F

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OUT = os.path.join(ROOT, "tests", "fixtures", "dit")

CONFIG = {
    "dit": {
        "num_layers": 4,
        "num_attention_heads": 2,
        "attention_head_dim": 16,
        "cross_attention_dim": 48,
        "output_dim": 40,
        "interleave_self_attention": True,
        "norm_eps": 1e-5,
        "max_num_positional_embeddings": 64,
    },
    "action_dim": 7,
    "action_horizon": 8,
    "hidden_size": 40,
    "num_target_vision_tokens": 4,
    "max_seq_len": 32,
    "add_pos_embed": True,
    "num_inference_timesteps": 4,
    "num_timestep_buckets": 1000,
}


class TimeEncoder(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.time_proj = Timesteps(num_channels=256, flip_sin_to_cos=True, downscale_freq_shift=1)
        self.timestep_embedder = TimestepEmbedding(in_channels=256, time_embed_dim=dim)

    def forward(self, t):
        return self.timestep_embedder(self.time_proj(t).float())


class AdaNorm(nn.Module):
    """LayerNorm without affine, modulated by (scale, shift) = Linear(SiLU(temb))."""

    def __init__(self, dim: int, eps: float):
        super().__init__()
        self.linear = nn.Linear(dim, 2 * dim)
        self.norm = nn.LayerNorm(dim, eps, elementwise_affine=False)

    def forward(self, x, temb):
        scale, shift = self.linear(F.silu(temb)).chunk(2, dim=1)
        return self.norm(x) * (1 + scale[:, None]) + shift[:, None]


class Block(nn.Module):
    def __init__(self, dim, heads, head_dim, context_dim, eps, max_pos):
        super().__init__()
        self.norm1 = AdaNorm(dim, eps)
        self.pos_embed = SinusoidalPositionalEmbedding(dim, max_seq_length=max_pos)
        self.attn1 = Attention(query_dim=dim, heads=heads, dim_head=head_dim, bias=True, cross_attention_dim=context_dim, out_bias=True)
        self.norm3 = nn.LayerNorm(dim, eps, elementwise_affine=False)
        self.ff = FeedForward(dim, activation_fn="gelu-approximate", final_dropout=True, bias=True)

    def forward(self, x, context, temb):
        h = self.pos_embed(self.norm1(x, temb))
        x = self.attn1(h, encoder_hidden_states=context) + x
        return self.ff(self.norm3(x)) + x


class DiT(nn.Module):
    def __init__(self, c):
        super().__init__()
        dim = c["num_attention_heads"] * c["attention_head_dim"]
        self.interleave = c["interleave_self_attention"]
        self.timestep_encoder = TimeEncoder(dim)
        self.transformer_blocks = nn.ModuleList(
            Block(dim, c["num_attention_heads"], c["attention_head_dim"],
                  None if (self.interleave and i % 2 == 1) else c["cross_attention_dim"], c["norm_eps"], c["max_num_positional_embeddings"])
            for i in range(c["num_layers"])
        )
        self.norm_out = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.proj_out_1 = nn.Linear(dim, 2 * dim)
        self.proj_out_2 = nn.Linear(dim, c["output_dim"])

    def forward(self, x, context, t):
        temb = self.timestep_encoder(t)
        for i, block in enumerate(self.transformer_blocks):
            x = block(x, None if (self.interleave and i % 2 == 1) else context, temb)
        shift, scale = self.proj_out_1(F.silu(temb)).chunk(2, dim=1)
        return self.proj_out_2(self.norm_out(x) * (1 + scale[:, None]) + shift[:, None])


class TimeSinusoid(nn.Module):
    """GR00T's encoding of the discretized flow time for each action token: [sin | cos]."""

    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, t):
        half = self.dim // 2
        freqs = torch.exp(-torch.arange(half, dtype=torch.float) * (torch.log(torch.tensor(10000.0)) / half))
        args = t.float().unsqueeze(-1) * freqs
        return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


class ActionEncoder(nn.Module):
    def __init__(self, action_dim, width):
        super().__init__()
        self.layer1 = nn.Linear(action_dim, width)
        self.layer2 = nn.Linear(2 * width, width)
        self.layer3 = nn.Linear(width, width)
        self.pos_encoding = TimeSinusoid(width)

    def forward(self, actions, t):
        t = t.unsqueeze(1).expand(-1, actions.shape[1])
        x = torch.cat([self.layer1(actions), self.pos_encoding(t)], dim=-1)
        x = self.layer2(x)
        return self.layer3(x * torch.sigmoid(x))


class Mlp(nn.Module):
    def __init__(self, i, h, o):
        super().__init__()
        self.layer1 = nn.Linear(i, h)
        self.layer2 = nn.Linear(h, o)

    def forward(self, x):
        return self.layer2(F.relu(self.layer1(x)))


class Head(nn.Module):
    def __init__(self, c):
        super().__init__()
        width = c["dit"]["num_attention_heads"] * c["dit"]["attention_head_dim"]
        self.c = c
        self.model = DiT(c["dit"])
        self.action_encoder = ActionEncoder(c["action_dim"], width)
        self.action_decoder = Mlp(c["hidden_size"], c["hidden_size"], c["action_dim"])
        self.future_tokens = nn.Embedding(c["num_target_vision_tokens"], width)
        self.position_embedding = nn.Embedding(c["max_seq_len"], width)

    @torch.no_grad()
    def denoise(self, vl_embs, noise):
        c = self.c
        b, steps = vl_embs.shape[0], c["num_inference_timesteps"]
        actions, velocities = noise.clone(), []
        for k in range(steps):
            t = torch.full((b,), int(k / steps * c["num_timestep_buckets"]))
            feats = self.action_encoder(actions, t) + self.position_embedding(torch.arange(actions.shape[1]))[None]
            tokens = torch.cat([self.future_tokens.weight[None].expand(b, -1, -1), feats], dim=1)
            v = self.action_decoder(self.model(tokens, vl_embs, t))[:, -c["action_horizon"]:]
            velocities.append(v)
            actions = actions + v / steps
        return actions, velocities


def main() -> None:
    torch.manual_seed(0)
    head = Head(CONFIG).eval()
    # PyTorch's default (fan-in scaled) init for the matrices; biases and the learned token tables
    # drawn like StarVLA initialises its embeddings (normal, std 0.02), so no output is trivially 0.
    with torch.no_grad():
        for name, p in head.named_parameters():
            if p.ndim == 1 or "future_tokens" in name or "position_embedding" in name:
                p.copy_(torch.randn_like(p) * 0.02)
    vl_embs = torch.randn(2, 5, CONFIG["dit"]["cross_attention_dim"])
    noise = torch.randn(2, CONFIG["action_horizon"], CONFIG["action_dim"])
    actions, velocities = head.denoise(vl_embs, noise)
    os.makedirs(OUT, exist_ok=True)
    state = {f"action_model.{k}": v.contiguous() for k, v in head.state_dict().items()}
    save_file(state, os.path.join(OUT, "model.safetensors"))
    io = {"vl_embs": vl_embs, "noise": noise, "actions": actions}
    io.update({f"velocity_{k}": v.contiguous() for k, v in enumerate(velocities)})
    save_file(io, os.path.join(OUT, "io.safetensors"))
    with open(os.path.join(OUT, "config.json"), "w") as f:
        json.dump(CONFIG, f, indent=2)
    print("params:", sum(p.numel() for p in head.parameters()), "tensors:", sorted(state)[:3], "...")


if __name__ == "__main__":
    main()
