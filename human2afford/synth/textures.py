"""Procedural materials: albedo textures addressed by surface coordinates in metres.

Textures are (S, S, 3) float32 linear albedo in [0, 1], tiled; `Material.albedo(uv)` samples them
bilinearly. Objects get saturated base colours with stripes, block noise and printed "logos"
(corners for Lucas-Kanade); the table gets low-saturation wood grain or a checker cloth.
"""
from __future__ import annotations

from dataclasses import dataclass

import colorsys

import cv2
import numpy as np

OBJECT_HUES = (0.0, 0.08, 0.15, 0.33, 0.5, 0.58, 0.66, 0.78, 0.9)
SKIN = np.array([0.80, 0.58, 0.46], np.float32)


@dataclass(frozen=True)
class Material:
    """A tiled texture `tex` (S, S, 3) float32 of texel size `texel` metres (None: flat colour)."""
    colour: np.ndarray
    tex: np.ndarray | None = None
    texel: float = 0.001

    def albedo(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) surface metres -> (N, 3) float32 albedo (bilinear, wrapping)."""
        if self.tex is None:
            return np.broadcast_to(self.colour, (len(uv), 3))
        size = self.tex.shape[0]
        s = uv / self.texel
        i0 = np.floor(s)
        f = (s - i0).astype(np.float32)
        i0 = i0.astype(np.int64) % size
        i1 = (i0 + 1) % size
        t = self.tex
        top = t[i0[:, 1], i0[:, 0]] * (1 - f[:, :1]) + t[i0[:, 1], i1[:, 0]] * f[:, :1]
        bot = t[i1[:, 1], i0[:, 0]] * (1 - f[:, :1]) + t[i1[:, 1], i1[:, 0]] * f[:, :1]
        return top * (1 - f[:, 1:]) + bot * f[:, 1:]


def hsv(h: float, s: float, v: float) -> np.ndarray:
    """HSV in [0, 1] -> (3,) float32 RGB."""
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v), np.float32)


def smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) float32 value noise in ~[-1, 1] with `cells` features per side (tileable)."""
    g = rng.uniform(-1, 1, (cells, cells)).astype(np.float32)
    g = np.tile(g, (3, 3))
    big = cv2.resize(g, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
    return big[size:2 * size, size:2 * size]


def object_material(rng: np.random.Generator, hue: float, size: int = 256,
                    texel: float = 0.0008) -> Material:
    """Saturated base colour + stripes + block noise + a few logo shapes and letters."""
    base = hsv(hue + rng.uniform(-0.02, 0.02), rng.uniform(0.65, 0.9), rng.uniform(0.55, 0.85))
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    period = rng.integers(2, 6)  # stripes per tile side: 5-13 mm wide at 0.8 mm texels
    ang = rng.integers(0, 4) * np.pi / 4
    phase = (np.cos(ang) * x + np.sin(ang) * y) * 2 * np.pi * period / size
    stripes = (np.sin(phase) > 0).astype(np.float32)
    blocks = cv2.resize(rng.uniform(0.8, 1.15, (32, 32)).astype(np.float32), (size, size),
                        interpolation=cv2.INTER_NEAREST)
    shade = (0.78 + 0.22 * stripes) * blocks
    tex = base[None, None, :] * shade[..., None]
    logo = hsv(hue + 0.5, 0.2, 0.95) if rng.random() < 0.5 else np.array([0.08, 0.08, 0.1])
    img = np.ascontiguousarray(tex)
    for _ in range(int(rng.integers(3, 7))):
        col = tuple(float(c) for c in (logo if rng.random() < 0.7 else 1 - logo))
        cxy = tuple(int(v) for v in rng.integers(20, size - 20, 2))
        if rng.random() < 0.5:
            cv2.circle(img, cxy, int(rng.integers(6, 22)), col, -1, cv2.LINE_AA)
        else:
            text = "".join(chr(int(c)) for c in rng.integers(65, 91, 3))
            cv2.putText(img, text, cxy, cv2.FONT_HERSHEY_SIMPLEX, float(rng.uniform(0.6, 1.1)),
                        col, 2, cv2.LINE_AA)
    return Material(base, np.clip(img, 0, 1).astype(np.float32), texel)


def table_material(rng: np.random.Generator, size: int = 512) -> Material:
    """Wood planks (grain along x) or a two-tone checker cloth; low saturation, 2 mm texels."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    if rng.random() < 0.6:
        base = hsv(rng.uniform(0.06, 0.11), rng.uniform(0.35, 0.55), rng.uniform(0.45, 0.7))
        warp = 6 * smooth_noise(rng, size, 8)
        grain = 0.5 + 0.5 * np.sin((y + warp) * 2 * np.pi / rng.uniform(6, 12))
        planks = ((y // (size / 8)) % 2) * 0.06
        seams = (np.abs((y % (size / 8)) - 0.5) < 1.0) * 0.35
        shade = 0.82 + 0.14 * grain + planks - seams + 0.08 * smooth_noise(rng, size, 64)
    else:
        base = hsv(rng.uniform(0, 1), rng.uniform(0.05, 0.2), rng.uniform(0.5, 0.75))
        cell = size // int(rng.integers(16, 32))  # 3-6 cm squares
        checker = ((x // cell + y // cell) % 2).astype(np.float32)
        shade = 0.7 + 0.3 * checker + 0.1 * smooth_noise(rng, size, 96)
    return Material(base, np.clip(base[None, None] * shade[..., None], 0, 1).astype(np.float32),
                    0.002)


def skin_material(rng: np.random.Generator) -> Material:
    """Flat skin albedo with a per-clip tint."""
    return Material(np.clip(SKIN * rng.uniform(0.75, 1.1) + rng.uniform(-0.04, 0.04, 3), 0, 1)
                    .astype(np.float32))
