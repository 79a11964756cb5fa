"""Analytic ray-cast primitives (table plane, box, capped cylinder, capsule) with signed distances.

Every `intersect(o, d)` takes the ray origin `o` (3,) world metres (one camera centre for all rays)
and `d` (N, 3) float32 UNIT world directions, and returns
`t` (N,) ray length in metres (inf = miss), `n` (N, 3) world unit normals, `uv` (N, 2) surface
coordinates in metres (texture lookup) and `face` (N,) int8 (which material of the primitive).
`sdf(p)` takes (N, 3) world points and returns (N,) signed distances in metres (< 0 inside).
`corners()` returns (8, 3) world points whose convex hull contains the primitive (screen culling).
Primitives are immutable; `moved(delta)` returns a translated copy (objects that are lifted).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

EPS = 1e-6


def _miss(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return (np.full(n, np.inf, np.float32), np.zeros((n, 3), np.float32),
            np.zeros((n, 2), np.float32), np.zeros(n, np.int8))


@dataclass(frozen=True)
class Plane:
    """The table: plane z = 0 facing +z. uv = world (x, y)."""
    obj: int
    materials: tuple

    def intersect(self, o, d):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[:, 2] < -EPS, -o[2] / d[:, 2], np.inf).astype(np.float32)
        p = o[:2] + t[:, None] * d[:, :2]
        n = np.broadcast_to(np.array([0, 0, 1], np.float32), d.shape)
        return t, n, np.nan_to_num(p).astype(np.float32), np.zeros(len(d), np.int8)

    def sdf(self, p):
        return p[:, 2]

    def corners(self):
        return None  # unbounded: always the whole image

    def moved(self, delta):
        return self


@dataclass(frozen=True)
class Box:
    """Oriented box: centre c (3,), rotation R (3, 3) local->world, half extents h (3,).

    face = 2 * axis + (normal along +axis); uv = the two other local coordinates."""
    obj: int
    materials: tuple
    c: np.ndarray
    R: np.ndarray
    h: np.ndarray

    def intersect(self, o, d):
        ol = (o - self.c) @ self.R
        dl = d @ self.R.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dl
            t1 = (-self.h - ol) * inv
            t2 = (self.h - ol) * inv
        tn = np.minimum(t1, t2)
        tnear = tn.max(axis=1)
        tfar = np.maximum(t1, t2).min(axis=1)
        hit = (tnear <= tfar) & (tnear > EPS)
        t = np.where(hit, tnear, np.inf).astype(np.float32)
        axis = tn.argmax(axis=1)
        rows = np.arange(len(d))
        sign = -np.sign(dl[rows, axis])
        nl = np.zeros((len(d), 3), np.float32)
        nl[rows, axis] = sign
        p = ol + np.where(hit, t, 0)[:, None] * dl
        others = np.array([[1, 2], [0, 2], [0, 1]])[axis]
        uv = np.take_along_axis(p, others, axis=1)
        face = (2 * axis + (sign > 0)).astype(np.int8)
        uv = uv + 0.071 * face[:, None]  # decorrelate the pattern between faces
        return t, nl @ self.R.T.astype(np.float32), uv.astype(np.float32), face

    def sdf(self, p):
        q = np.abs((p - self.c) @ self.R) - self.h
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)

    def corners(self):
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return self.c + (s * self.h) @ self.R.T

    def moved(self, delta):
        return replace(self, c=self.c + delta)


@dataclass(frozen=True)
class Cylinder:
    """Capped cylinder along local z: centre c, rotation R (local->world), radius r, half height hz.

    face 0 = side (uv = arc length, height), 1 = top cap, 2 = bottom cap (uv = local x, y)."""
    obj: int
    materials: tuple
    c: np.ndarray
    R: np.ndarray
    r: float
    hz: float

    def intersect(self, o, d):
        ol = (o - self.c) @ self.R
        dl = d @ self.R.astype(np.float32)
        a = dl[:, 0] ** 2 + dl[:, 1] ** 2
        b = ol[0] * dl[:, 0] + ol[1] * dl[:, 1]
        cc = ol[0] ** 2 + ol[1] ** 2 - self.r ** 2
        disc = b * b - a * cc
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = (-b - np.sqrt(np.maximum(disc, 0))) / a
            zs = ol[2] + ts * dl[:, 2]
            ts = np.where((disc >= 0) & (np.abs(zs) <= self.hz) & (ts > EPS), ts, np.inf)
            cap_z = self.hz if ol[2] > 0 else -self.hz
            tc = (cap_z - ol[2]) / dl[:, 2]
            pc = ol[:2] + tc[:, None] * dl[:, :2]
            tc = np.where((tc > EPS) & ((pc ** 2).sum(1) <= self.r ** 2), tc, np.inf)
        side = ts <= tc
        t = np.minimum(ts, tc).astype(np.float32)
        p = ol + np.where(np.isfinite(t), t, 0)[:, None] * dl
        nl = np.where(side[:, None], np.stack([p[:, 0], p[:, 1], 0 * p[:, 2]], 1) / self.r,
                      np.array([0, 0, np.sign(cap_z)]))
        uv = np.where(side[:, None],
                      np.stack([self.r * np.arctan2(p[:, 1], p[:, 0]), p[:, 2]], 1), p[:, :2])
        face = np.where(side, 0, 1 if cap_z > 0 else 2).astype(np.int8)
        return t, (nl @ self.R.T).astype(np.float32), uv.astype(np.float32), face

    def sdf(self, p):
        pl = (p - self.c) @ self.R
        dr = np.hypot(pl[:, 0], pl[:, 1]) - self.r
        dz = np.abs(pl[:, 2]) - self.hz
        out = np.hypot(np.maximum(dr, 0), np.maximum(dz, 0))
        return out + np.minimum(np.maximum(dr, dz), 0)

    def corners(self):
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return self.c + (s * [self.r, self.r, self.hz]) @ self.R.T

    def moved(self, delta):
        return replace(self, c=self.c + delta)


@dataclass(frozen=True)
class Capsule:
    """Segment a-b (3,) world with radius r (hand bones, forearm, mug handle). uv = 0."""
    obj: int
    materials: tuple
    a: np.ndarray
    b: np.ndarray
    r: float

    def intersect(self, o, d):
        # Inigo Quilez's capsule intersection; with one ray origin most terms are scalars.
        ba = self.b - self.a
        oa = o - self.a
        baba, baoa, oaoa = ba @ ba, ba @ oa, oa @ oa
        bard = d @ ba.astype(np.float32)
        rdoa = d @ oa.astype(np.float32)
        qa = baba - bard * bard
        qb = baba * rdoa - baoa * bard
        qc = baba * oaoa - baoa * baoa - self.r ** 2 * baba
        h = qb * qb - qa * qc
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-qb - np.sqrt(np.maximum(h, 0))) / qa
        y = baoa + t * bard
        body = (h >= 0) & (y > 0) & (y < baba)
        tcap = np.full(len(d), np.inf)
        for centre_oc, sel in ((oa, y <= 0), (o - self.b, y > 0)):
            bb = d @ centre_oc.astype(np.float32)
            hh = bb * bb - (centre_oc @ centre_oc - self.r ** 2)
            tc = -bb - np.sqrt(np.maximum(hh, 0))
            tcap = np.where(sel & (hh > 0), tc, tcap)
        t = np.where(body, t, np.where(h >= 0, tcap, np.inf))
        t = np.where(t > EPS, t, np.inf).astype(np.float32)
        p = o + np.where(np.isfinite(t), t, 0)[:, None] * d
        s = np.clip(((p - self.a) @ ba) / baba, 0, 1)
        n = (p - self.a - s[:, None] * ba) / self.r
        return t, n.astype(np.float32), np.zeros((len(d), 2), np.float32), np.zeros(len(d), np.int8)

    def sdf(self, p):
        ba = self.b - self.a
        s = np.clip(((p - self.a) @ ba) / (ba @ ba), 0, 1)
        return np.linalg.norm(p - self.a - s[:, None] * ba, axis=1) - self.r

    def corners(self):
        ax = self.b - self.a
        length = np.linalg.norm(ax)
        e0 = ax / length
        e1 = np.cross(e0, [1.0, 0, 0] if abs(e0[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(e0, e1)
        s = np.array([[i, j, k] for i in (0, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return (self.a - self.r * e0 + s[:, :1] * (length + 2 * self.r) * e0
                + self.r * (s[:, 1:2] * e1 + s[:, 2:3] * e2))

    def moved(self, delta):
        return replace(self, a=self.a + delta, b=self.b + delta)


def union_sdf(prims, p: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> (N,) distance to the union of `prims` (inf when empty)."""
    out = np.full(len(p), np.inf)
    for prim in prims:
        out = np.minimum(out, prim.sdf(p))
    return out
