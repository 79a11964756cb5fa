"""Vectorised ray casting of the primitives with screen-space culling, Lambertian shading, and the
depth sensor model.

A `View` holds one camera pose's per-pixel unit ray directions (H, W, 3) float32 (world) and the
factor that turns ray length into depth along the optical axis. A `Layer` is a z-buffer:
depth (H, W) float32 metres (inf = nothing), object ids (H, W) int16 (0 = nothing), normals and
albedo (H, W, 3) float32. Static parts of a scene are drawn once into a layer and copied per frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MAX_RANGE = 4.0  # metres; beyond this the sensor reports 0 (unknown)
NEAR = 0.02


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: intrinsics K = (fx, fy, cx, cy) pixels, size (W, H), pose R_wc (3, 3)
    (columns = camera axes in world) and centre C (3,) world metres."""
    K: tuple[float, float, float, float]
    size: tuple[int, int]
    R_wc: np.ndarray
    C: np.ndarray

    def to_cam(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) world -> (N, 3) camera frame."""
        return (p - self.C) @ self.R_wc

    def project(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) world -> (N, 2) pixels (points must be in front of the camera)."""
        fx, fy, cx, cy = self.K
        q = self.to_cam(p)
        return np.stack([fx * q[:, 0] / q[:, 2] + cx, fy * q[:, 1] / q[:, 2] + cy], 1)


class View:
    """Per-pixel rays of a camera: `dirs` (H, W, 3) unit world directions, `zscale` (H, W) depth
    per metre of ray length."""

    def __init__(self, cam: Camera):
        w, h = cam.size
        fx, fy, cx, cy = cam.K
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)
        norm = np.linalg.norm(d, axis=-1)
        self.cam = cam
        self.zscale = (1.0 / norm).astype(np.float32)
        self.dirs = ((d / norm[..., None]) @ cam.R_wc.T.astype(np.float32)).astype(np.float32)

    def rect(self, prim) -> tuple[int, int, int, int] | None:
        """(v0, v1, u0, u1) pixel rectangle covering `prim`, None when off screen."""
        w, h = self.cam.size
        bounds = prim.bounds()
        if bounds is None:
            return 0, h, 0, w
        pts, pad = bounds
        q = self.cam.to_cam(pts)
        if (q[:, 2] - pad).min() < NEAR:
            return 0, h, 0, w
        # Each ball lies in its camera-aligned cube; the cube's corners bound its projection.
        z = np.stack([q[:, 2] - pad, q[:, 2] + pad], 1)
        fx, fy, cx, cy = self.cam.K
        u0 = int(np.floor(fx * ((q[:, :1] - pad) / z).min() + cx))
        u1 = int(np.ceil(fx * ((q[:, :1] + pad) / z).max() + cx)) + 1
        v0 = int(np.floor(fy * ((q[:, 1:2] - pad) / z).min() + cy))
        v1 = int(np.ceil(fy * ((q[:, 1:2] + pad) / z).max() + cy)) + 1
        u0, u1, v0, v1 = max(u0, 0), min(u1, w), max(v0, 0), min(v1, h)
        return None if u0 >= u1 or v0 >= v1 else (v0, v1, u0, u1)


class Layer:
    """A z-buffer of depth and ids, plus normals and albedo when `shaded` (see module doc)."""

    def __init__(self, size: tuple[int, int], shaded: bool = True):
        w, h = size
        self.z = np.full((h, w), np.inf, np.float32)
        self.ids = np.zeros((h, w), np.int16)
        self.n = np.zeros((h, w, 3), np.float32) if shaded else None
        self.alb = np.zeros((h, w, 3), np.float32) if shaded else None

    def copy(self) -> "Layer":
        out = Layer.__new__(Layer)
        out.z, out.ids = self.z.copy(), self.ids.copy()
        out.n = None if self.n is None else self.n.copy()
        out.alb = None if self.alb is None else self.alb.copy()
        return out


def draw(layer: Layer, view: View, prims) -> Layer:
    """Ray-cast `prims` into `layer` in place (nearest surface wins); returns the layer.
    Normals and albedo are only computed when the layer keeps them."""
    o = view.cam.C
    for prim in prims:
        r = view.rect(prim)
        if r is None:
            continue
        v0, v1, u0, u1 = r
        d = view.dirs[v0:v1, u0:u1].reshape(-1, 3)
        t = prim.hit(o, d)
        z = t * view.zscale[v0:v1, u0:u1].ravel()
        zsub = layer.z[v0:v1, u0:u1]
        win = (z < zsub.ravel()).reshape(zsub.shape)
        if not win.any():
            continue
        flat = win.ravel()
        zsub[win] = z[flat]
        layer.ids[v0:v1, u0:u1][win] = prim.obj
        if layer.n is not None:
            n, uv, face = prim.surface(o, d[flat], t[flat])
            layer.n[v0:v1, u0:u1][win] = n
            layer.alb[v0:v1, u0:u1][win] = _albedo(prim.materials, uv, face)
    return layer


def _albedo(materials, uv: np.ndarray, face: np.ndarray) -> np.ndarray:
    """(N, 3) albedo: face k uses materials[k] when the primitive has one, else materials[0]."""
    if len(materials) == 1:
        return materials[0].albedo(uv)
    out = np.empty((len(uv), 3), np.float32)
    for k in np.unique(face):
        sel = face == k
        out[sel] = materials[k if k < len(materials) else 0].albedo(uv[sel])
    return out


@dataclass(frozen=True)
class Light:
    """One directional light: `direction` (3,) unit world vector towards the light."""
    direction: np.ndarray
    ambient: float
    diffuse: float
    background: np.ndarray  # (3,) float32 colour where no surface is hit


def shade(layer: Layer, light: Light) -> np.ndarray:
    """Lambertian shading -> (H, W, 3) uint8 RGB."""
    lam = np.clip(layer.n @ light.direction.astype(np.float32), 0, 1)
    rgb = layer.alb * (light.ambient + light.diffuse * lam)[..., None]
    rgb[layer.ids == 0] = light.background
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def depth_metres(layer: Layer) -> np.ndarray:
    """(H, W) float32 depth along the optical axis, 0 where nothing is within range."""
    return np.where(layer.z <= MAX_RANGE, layer.z, 0).astype(np.float32)


def sensor_depth(depth: np.ndarray, rng: np.random.Generator, edge_dropout: float,
                 hole_fraction: float) -> np.ndarray:
    """Ideal depth (H, W) float32 metres -> (H, W) uint16 millimetres with sensor holes (0):
    a few elliptic dropout blobs covering ~`hole_fraction` of the pixels and, with probability
    `edge_dropout`, the far-side pixels of strong depth discontinuities (> 2 cm and > 3 %)."""
    h, w = depth.shape
    holes = np.zeros((h, w), np.uint8)
    n_blobs = int(rng.integers(2, 6))
    radius = np.sqrt(hole_fraction * h * w / n_blobs / np.pi)
    for _ in range(n_blobs):
        aspect = np.sqrt(rng.uniform(0.5, 2.0))
        axes = (max(1, round(radius * aspect)), max(1, round(radius / aspect)))
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.ellipse(holes, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    if edge_dropout > 0:
        holes[_far_side_of_jumps(depth) & (rng.random((h, w)) < edge_dropout)] = 1
    mm = np.round(depth * 1000).astype(np.uint16)
    mm[holes > 0] = 0
    return mm


def _far_side_of_jumps(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels on the far side of a 4-neighbour depth jump > max(2 cm, 3 %)."""
    far = np.zeros(depth.shape, bool)
    pairs = (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
             ((slice(1, None), slice(None)), (slice(None, -1), slice(None))))
    for sa, sb in pairs:
        a, b = depth[sa], depth[sb]
        jump = np.abs(a - b) > np.maximum(0.02, 0.03 * np.minimum(a, b))
        far[sa] |= jump & (a > b)
        far[sb] |= jump & (b > a)
    return far
