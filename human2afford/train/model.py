"""The denoising transformer of RoboPCA (paper Sec. III-C), small enough to train on a CPU.

    eps_loc (B, 2), eps_rot (B, 6) = model(a_i (B, 8), i (B,), rgb, depth, mask, language tokens)

- **Scene tokens**: an RGB-D encoder (registered by name: ``small-conv`` here; ``dformerv2`` is
  the paper's, a slot that needs its weights) runs on the full frame and on the masked frame
  (colour and depth times the mask); the two feature maps are concatenated channel-wise
  (mask-enhanced features) and each cell becomes a token positioned at its centre pixel.
- **Affordance token**: the noisy ``a_i = (c_i, r6d_i)`` plus a sinusoidal embedding of ``i``
  through an MLP; positioned at its own (noisy) contact point.
- **Fusion**: blocks of self-attention among scene + affordance tokens with 2-D rotary position
  embeddings (relative positions in pixels), cross-attention to the language tokens, an MLP.
- **Heads**: MLPs on the affordance token -> ``eps_loc`` (2) and ``eps_rot`` (6).

The scene and language encodings do not depend on ``a_i`` or ``i``: :meth:`condition` computes
them once per image and :meth:`denoise` runs per diffusion step.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from human2afford.registry import Registry

RGBD_ENCODERS = Registry("rgbd_encoder")
DEPTH_SCALE_M = 2.0  # depth / 2 m: the synthetic and tabletop scenes lie within about 2 m


class SmallConvRGBD(nn.Module):
    """(B, 4, H, W) colour in [0, 1] + depth/2 m -> (B, C, H/8, W/8): three stride-2 conv blocks."""

    stride = 8

    def __init__(self, channels: int = 64, weights: str | None = None):
        super().__init__()
        if weights:
            raise RuntimeError("rgbd encoder 'small-conv' is trained from scratch; it takes no weights")
        c = channels

        def block(i, o):
            return nn.Sequential(nn.Conv2d(i, o, 3, 2, 1), nn.GroupNorm(8, o), nn.GELU(),
                                 nn.Conv2d(o, o, 3, 1, 1), nn.GroupNorm(8, o), nn.GELU())

        self.net = nn.Sequential(block(4, c // 2), block(c // 2, c), block(c, c))
        self.out_channels = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class DFormerV2Slot(nn.Module):
    """The paper's RGB-D encoder (DFormerv2, Yin et al. 2025). Not bundled: there are no weights
    to download here, and its architecture is not reimplemented in this thin trainer."""

    stride = 16

    def __init__(self, channels: int = 64, weights: str | None = None):
        super().__init__()
        raise RuntimeError("rgbd encoder 'dformerv2' is a slot: its implementation and weights are not "
                           "bundled (pass --rgbd-encoder small-conv)" + (f"; got weights {weights}" if weights else ""))


RGBD_ENCODERS.register("small-conv")(SmallConvRGBD)
RGBD_ENCODERS.register("dformerv2")(DFormerV2Slot)


def timestep_embedding(i: torch.Tensor, dim: int) -> torch.Tensor:
    """(B,) integer steps -> (B, dim) sinusoidal embedding."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    ang = i.float()[:, None] * freqs[None]
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


def rope_2d(x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Rotary embedding over 2-D positions: x (B, heads, N, d) with d % 4 == 0, pos (B, N, 2)
    pixels. The first half of each head rotates with u, the second half with v."""
    d = x.shape[-1]
    q = d // 4
    freqs = 1.0 / (100.0 ** (torch.arange(q, dtype=x.dtype, device=x.device) / q))  # pixel wavelengths 2pi..~200
    out = []
    for axis, part in enumerate(x.split(d // 2, dim=-1)):
        ang = pos[:, None, :, axis, None] * freqs  # (B, 1, N, q)
        cos, sin = torch.cos(ang), torch.sin(ang)
        a, b = part[..., :q], part[..., q:]
        out += [a * cos - b * sin, a * sin + b * cos]
    return torch.cat(out, dim=-1)


class RotarySelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        q, k = rope_2d(q, pos), rope_2d(k, pos)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class FusionBlock(nn.Module):
    """Self-attention (RoPE) among scene + affordance tokens, cross-attention to language, MLP."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.self_attn = RotarySelfAttention(dim, heads)
        self.cross = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))

    def forward(self, x, pos, lang, lang_pad):
        x = x + self.self_attn(self.n1(x), pos)
        h = self.n2(x)
        x = x + self.cross(h, lang, lang, key_padding_mask=lang_pad, need_weights=False)[0]
        return x + self.mlp(self.n3(x))


class RoboPCA(nn.Module):
    """See the module docstring. ``image_size`` (W, H) of the loader's items."""

    def __init__(self, text_dim: int, image_size: tuple[int, int] = (96, 72), dim: int = 128,
                 heads: int = 4, layers: int = 2, rgbd_encoder: str = "small-conv",
                 rgbd_weights: str | None = None, enc_channels: int = 32):
        super().__init__()
        self.image_size = image_size
        self.encoder = RGBD_ENCODERS.get(rgbd_encoder)(enc_channels, rgbd_weights)
        self.scene_proj = nn.Linear(2 * self.encoder.out_channels, dim)
        self.lang_proj = nn.Linear(text_dim, dim)
        self.t_embed = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.aff_mlp = nn.Sequential(nn.Linear(8, dim), nn.GELU(), nn.Linear(dim, dim))
        self.blocks = nn.ModuleList(FusionBlock(dim, heads) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)
        self.head_loc = nn.Sequential(nn.Linear(2 * dim, dim), nn.GELU(), nn.Linear(dim, 2))
        self.head_rot = nn.Sequential(nn.Linear(2 * dim, dim), nn.GELU(), nn.Linear(dim, 6))
        self.dim = dim

    def condition(self, rgb, depth, mask, lang, lang_pad) -> dict:
        """Scene tokens (B, N, dim) with pixel positions (B, N, 2), language tokens (B, L, dim)."""
        x = torch.cat([rgb, depth / DEPTH_SCALE_M], dim=1)
        feats = torch.cat([self.encoder(x), self.encoder(x * mask)], dim=1)  # mask-enhanced
        b, c, h, w = feats.shape
        tokens = self.scene_proj(feats.flatten(2).transpose(1, 2))
        W, H = self.image_size
        ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        pos = torch.stack([(xs + 0.5) * W / w - 0.5, (ys + 0.5) * H / h - 0.5], -1).float().view(1, -1, 2)
        return {"tokens": tokens, "pos": pos.expand(b, -1, -1), "lang": self.lang_proj(lang), "lang_pad": lang_pad}

    def denoise(self, cond: dict, a_i: torch.Tensor, i: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """a_i (B, 8) = noisy (uv in [-1, 1], rot6d); i (B,) steps -> eps_loc (B, 2), eps_rot (B, 6)."""
        temb = self.t_embed(timestep_embedding(i, self.dim))
        aff = (self.aff_mlp(a_i) + temb)[:, None]
        W, H = self.image_size
        aff_pos = ((a_i[:, None, :2].clamp(-1.5, 1.5) + 1) * a_i.new_tensor([W, H]) / 2 - 0.5)
        x = torch.cat([aff, cond["tokens"]], dim=1)
        pos = torch.cat([aff_pos, cond["pos"]], dim=1)
        for blk in self.blocks:
            x = blk(x, pos, cond["lang"], cond["lang_pad"])
        out = torch.cat([self.norm(x[:, 0]), temb], dim=-1)
        return self.head_loc(out), self.head_rot(out)
