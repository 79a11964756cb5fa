"""Procedural materials: albedo textures addressed by surface coordinates in metres.

Textures are (S, S, 3) float32 linear albedo in [0, 1], tiled. They are built lazily, on the
first `albedo` call, from a seed drawn when the material is created: a draw that fails
validation never pays for its textures, and the result is still deterministic.
Objects get saturated base colours with stripes, block noise and printed "logos" (corners for
Lucas-Kanade); the table gets low-saturation wood planks or a checker cloth.
"""
from __future__ import annotations

import colorsys
from dataclasses import dataclass
from functools import cached_property, partial
from typing import Callable

import cv2
import numpy as np

OBJECT_HUES = (0.0, 0.08, 0.15, 0.33, 0.5, 0.58, 0.66, 0.78, 0.9)
SKIN = np.array([0.80, 0.58, 0.46], np.float32)


@dataclass(frozen=True)
class Material:
    """Flat `colour` (3,) float32, or a tiled texture from `make()` with `texel` metres."""
    colour: np.ndarray
    make: Callable[[], np.ndarray] | None = None
    texel: float = 0.001

    @cached_property
    def tex(self) -> np.ndarray | None:
        return None if self.make is None else self.make()

    def albedo(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) surface metres -> (N, 3) float32 albedo (nearest texel, wrapping). Texels are
        about one pixel at working distances, so bilinear filtering would buy little."""
        if self.tex is None:
            return np.broadcast_to(self.colour, (len(uv), 3))
        size = self.tex.shape[0]
        ij = np.floor(uv * (1.0 / self.texel)).astype(np.int64) % size
        return self.tex.reshape(-1, 3).take(ij[:, 1] * size + ij[:, 0], axis=0)


def hsv(h: float, s: float, v: float) -> np.ndarray:
    """HSV in [0, 1] -> (3,) float32 RGB."""
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v), np.float32)


def smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) float32 value noise in ~[-1, 1] with `cells` features per side, tileable
    (the random grid is padded periodically before the cubic upsampling). size % cells == 0."""
    g = rng.uniform(-1, 1, (cells, cells)).astype(np.float32)
    pad, k = 2, size // cells
    big = cv2.resize(np.pad(g, pad, mode="wrap"), ((cells + 2 * pad) * k,) * 2,
                     interpolation=cv2.INTER_CUBIC)
    return big[pad * k:pad * k + size, pad * k:pad * k + size]


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(2 ** 63))


def object_material(rng: np.random.Generator, hue: float, texel: float = 0.0008) -> Material:
    """Saturated base colour + stripes + block noise + a few logo shapes and letters."""
    base = hsv(hue + rng.uniform(-0.02, 0.02), rng.uniform(0.65, 0.9), rng.uniform(0.55, 0.85))
    return Material(base, partial(_object_texture, _seed(rng), hue, base), texel)


def _object_texture(seed: int, hue: float, base: np.ndarray, size: int = 256) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    period = rng.integers(2, 6)  # stripes per tile side: 5-13 mm wide at 0.8 mm texels
    ang = rng.integers(0, 4) * np.pi / 4
    stripes = np.sin((np.cos(ang) * x + np.sin(ang) * y) * 2 * np.pi * period / size) > 0
    blocks = cv2.resize(rng.uniform(0.8, 1.15, (32, 32)).astype(np.float32), (size, size),
                        interpolation=cv2.INTER_NEAREST)
    img = base[None, None, :] * ((0.78 + 0.22 * stripes) * blocks)[..., None]
    logo = hsv(hue + 0.5, 0.2, 0.95) if rng.random() < 0.5 else np.array([0.08, 0.08, 0.1],
                                                                           np.float32)
    for _ in range(int(rng.integers(3, 7))):
        col = logo if rng.random() < 0.7 else 1 - logo
        alpha = np.zeros((size, size), np.uint8)  # drawn in 8 bit: OpenCV 5 text needs CV_8U
        cxy = tuple(int(v) for v in rng.integers(20, size - 20, 2))
        if rng.random() < 0.5:
            cv2.circle(alpha, cxy, int(rng.integers(6, 22)), 255, -1, cv2.LINE_AA)
        else:
            text = "".join(chr(int(c)) for c in rng.integers(65, 91, 3))
            cv2.putText(alpha, text, cxy, cv2.FONT_HERSHEY_SIMPLEX, float(rng.uniform(0.6, 1.1)),
                        255, 2, cv2.LINE_AA)
        a = (alpha.astype(np.float32) / 255)[..., None]
        img = img * (1 - a) + col[None, None] * a
    return np.clip(img, 0, 1).astype(np.float32)


def table_material(rng: np.random.Generator) -> Material:
    """Wood planks (60 %) or a two-tone checker cloth; low saturation, 1 mm texels."""
    if rng.random() < 0.6:
        base = hsv(rng.uniform(0.06, 0.11), rng.uniform(0.35, 0.55), rng.uniform(0.45, 0.7))
        return Material(base, partial(_wood_texture, _seed(rng), base), 0.001)
    base = hsv(rng.uniform(0, 1), rng.uniform(0.05, 0.2), rng.uniform(0.5, 0.75))
    return Material(base, partial(_checker_texture, _seed(rng), base), 0.001)


def _wood_texture(seed: int, base: np.ndarray, size: int = 1024) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y = np.arange(size, dtype=np.float32)[:, None]
    warp = 12 * smooth_noise(rng, size, 8)
    grain = 0.5 + 0.5 * np.sin((y + warp) * (2 * np.pi / rng.uniform(12, 24)))
    plank = size / 8  # 12.8 cm planks with dark seams
    shade = (0.82 + 0.14 * grain + 0.06 * ((y // plank) % 2)
             - 0.35 * (np.abs(y % plank - 1.0) < 2.0) + 0.08 * smooth_noise(rng, size, 64))
    return np.clip(base[None, None] * shade[..., None], 0, 1).astype(np.float32)


def _checker_texture(seed: int, base: np.ndarray, size: int = 1024) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cell = size // int(rng.integers(16, 32))  # 3-6 cm squares
    idx = np.arange(size) // cell
    checker = ((idx[:, None] + idx[None, :]) % 2).astype(np.float32)
    shade = 0.7 + 0.3 * checker + 0.1 * smooth_noise(rng, size, 128)
    return np.clip(base[None, None] * shade[..., None], 0, 1).astype(np.float32)


def skin_material(rng: np.random.Generator) -> Material:
    """Flat skin albedo with a per-clip tint."""
    tint = SKIN * rng.uniform(0.75, 1.1) + rng.uniform(-0.04, 0.04, 3)
    return Material(np.clip(tint, 0, 1).astype(np.float32))
