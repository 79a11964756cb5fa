"""A small numpy ray caster: z-buffer of analytic primitives, Lambert + ambient + Blinn specular,
directional shadows cast by the moving things, a camera model and an RGB-D sensor model.

Everything here works in the camera frame (OpenCV: +x right, +y down, +z forward, metres).
"""
from __future__ import annotations

import cv2
import numpy as np

from .geometry import INF, normalize

NEAR = 0.03
SH_STRIDE = 3       # shadows are computed on every 3rd pixel, then interpolated and blurred


class Camera:
    def __init__(self, W, H, fx, fy, cx, cy):
        self.W, self.H = int(W), int(H)
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        u = np.arange(self.W, dtype=np.float64)
        v = np.arange(self.H, dtype=np.float64)
        uu, vv = np.meshgrid(u, v)
        d = np.stack([(uu - self.cx) / self.fx, (vv - self.cy) / self.fy, np.ones_like(uu)], axis=-1)
        self.dz = 1.0 / np.linalg.norm(d, axis=-1)      # z component of the unit ray
        self.rays = d * self.dz[..., None]              # unit directions (H, W, 3)
        self.ray_xy = d                                 # (x/z, y/z, 1)
        self.rays32 = self.rays.astype(np.float32)

    def intrinsics(self):
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}

    def project(self, P):
        P = np.asarray(P, dtype=np.float64)
        z = P[..., 2]
        return np.stack([self.fx * P[..., 0] / z + self.cx, self.fy * P[..., 1] / z + self.cy], axis=-1)

    def frustum_planes(self):
        """Inward unit normals of the four side planes of the view frustum (through the origin)."""
        if not hasattr(self, "_planes"):
            P = np.array([[self.fx, 0, self.cx + 0.5], [-self.fx, 0, self.W - 0.5 - self.cx],
                          [0, self.fy, self.cy + 0.5], [0, -self.fy, self.H - 0.5 - self.cy]], float)
            self._planes = P / np.linalg.norm(P, axis=1, keepdims=True)
        return self._planes

    def capsule_window(self, a, b, r, pad=2):
        """Pixel window of a capsule: its axis is first clipped to the frustum grown by r (and to
        z >= NEAR - r), since only that part can put surface points into the image."""
        s0, s1 = 0.0, 1.0
        d = b - a
        planes = list(self.frustum_planes()) + [np.array([0, 0, 1.0])]
        offs = [r] * 4 + [r - NEAR]
        for n, off in zip(planes, offs):
            fa = n @ a + off            # >= 0 inside
            fd = n @ d
            if abs(fd) < 1e-12:
                if fa < 0:
                    return None
                continue
            s = -fa / fd
            if fd > 0:
                s0 = max(s0, s)
            else:
                s1 = min(s1, s)
            if s0 > s1:
                return None
        a2, b2 = a + d * s0, a + d * s1
        cube = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * r
        return self.bbox_of_points(np.concatenate([a2 + cube, b2 + cube]), pad=pad)

    def bbox_of_points(self, pts, pad=2):
        """Pixel window (u0, u1, v0, v1), half-open, of the convex hull of 3-D points."""
        if pts is None:
            return 0, self.W, 0, self.H
        z = pts[:, 2]
        if z.max() < NEAR:
            return None
        if z.min() <= NEAR * 1.5:
            return 0, self.W, 0, self.H
        uv = self.project(pts)
        u0 = max(int(np.floor(uv[:, 0].min())) - pad, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + pad + 1, self.W)
        v0 = max(int(np.floor(uv[:, 1].min())) - pad, 0)
        v1 = min(int(np.ceil(uv[:, 1].max())) + pad + 1, self.H)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1

    def bbox_of_sphere(self, c, r, pad=2):
        """Conservative pixel window (u0, u1, v0, v1), half-open, of a sphere; None when unseen."""
        if not np.isfinite(r):
            return 0, self.W, 0, self.H
        if c[2] + r < NEAR:
            return None
        if c[2] - r <= NEAR * 1.5:
            return 0, self.W, 0, self.H
        corners = c + r * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        uv = self.project(corners)
        u0 = int(np.floor(uv[:, 0].min())) - pad
        u1 = int(np.ceil(uv[:, 0].max())) + pad + 1
        v0 = int(np.floor(uv[:, 1].min())) - pad
        v1 = int(np.ceil(uv[:, 1].max())) + pad + 1
        u0, v0 = max(u0, 0), max(v0, 0)
        u1, v1 = min(u1, self.W), min(v1, self.H)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1


class Buffers:
    """z (camera depth, inf = nothing), normal, albedo, label, specular strength and exponent."""

    def __init__(self, H, W):
        self.z = np.full((H, W), INF)
        self.n = np.zeros((H, W, 3), np.float32)
        self.alb = np.zeros((H, W, 3), np.float32)
        self.lab = np.zeros((H, W), dtype=np.int16)
        self.spec = np.zeros((H, W), np.float32)
        self.shin = np.ones((H, W), np.float32)

    def copy(self):
        b = Buffers.__new__(Buffers)
        b.z, b.n, b.alb, b.lab, b.spec, b.shin = (self.z.copy(), self.n.copy(), self.alb.copy(),
                                                    self.lab.copy(), self.spec.copy(), self.shin.copy())
        return b


def _window_mask(pr, cam: Camera, bb, step=4):
    """Coarse pre-pass for a capsule or sphere: test every step-th ray against the primitive grown
    by step pixels (at its far depth), keep the cells that hit plus their neighbours.  Returns a bool
    mask over the window or None (no saving)."""
    u0, u1, v0, v1 = bb
    g = pr.g
    if pr.kind == "capsule":
        a, b, r = g["a"], g["b"], g["r"]
    else:
        a = b = g["c"]
        r = g["r"]
    zmax = max(a[2], b[2]) + r
    infl = step * zmax / min(cam.fx, cam.fy)
    D = cam.rays[v0:v1:step, u0:u1:step]
    hs, ws = D.shape[:2]
    from .geometry import Prim
    big = Prim("capsule", 0, a=a, b=b, r=r + infl)
    hit = np.isfinite(big.hit(np.zeros(3), D.reshape(-1, 3))).reshape(hs, ws).astype(np.uint8)
    if not hit.any():
        return False
    hit = cv2.dilate(hit, np.ones((3, 3), np.uint8))
    m = np.repeat(np.repeat(hit, step, axis=0), step, axis=1)[: v1 - v0, : u1 - u0]
    return m.astype(bool)


def raster(prims, cam: Camera, buf: Buffers):
    """Ray-cast the primitives into the buffers (z-test against what is there).

    Two passes: depth and the winning primitive per pixel first, then normals and materials only
    for the pixels each primitive finally owns."""
    zero = np.zeros(3)
    W = cam.W
    zf = buf.z.reshape(-1)
    rays = cam.rays.reshape(-1, 3)
    dzf = cam.dz.reshape(-1)
    owner = {}
    tbest = {}
    touched = []
    for k, pr in enumerate(prims):
        if pr.kind == "capsule":
            bb = cam.capsule_window(pr.g["a"], pr.g["b"], pr.g["r"])
        elif pr.kind == "sphere":
            bb = cam.capsule_window(pr.g["c"], pr.g["c"], pr.g["r"])
        else:
            bb = cam.bbox_of_points(pr.hull_points())
        if bb is None:
            continue
        u0, u1, v0, v1 = bb
        ww = u1 - u0
        if pr.kind in ("capsule", "sphere") and ww * (v1 - v0) > 3000:
            m = _window_mask(pr, cam, bb)
            if m is False:
                continue
            sel = np.flatnonzero(m)
            flat = (sel // ww + v0) * W + (sel % ww + u0)
        else:
            flat = (np.arange(v0, v1)[:, None] * W + np.arange(u0, u1)[None, :]).reshape(-1)
        D = rays[flat]
        t = pr.hit(zero, D)
        z = t * dzf[flat]
        win = (z < zf[flat]) & (z > NEAR)
        if not win.any():
            continue
        fw = flat[win]
        zf[fw] = z[win]
        owner[k] = fw
        tbest[k] = t[win]
        touched.append(fw)
    if not touched:
        return
    # which primitive owns each touched pixel in the end
    allf = np.concatenate(touched)
    allk = np.concatenate([np.full(len(owner[k]), k, np.int32) for k in owner])
    allt = np.concatenate([tbest[k] for k in owner])
    last = np.full(zf.shape[0], -1, np.int64)
    # later writes win (they passed the z-test against earlier ones)
    last[allf] = np.arange(len(allf))
    keep = np.flatnonzero(last[allf] == np.arange(len(allf)))
    fk, kk, tk = allf[keep], allk[keep], allt[keep]
    order = np.argsort(kk, kind="stable")
    fk, kk, tk = fk[order], kk[order], tk[order]
    bounds = np.flatnonzero(np.diff(kk)) + 1
    nflat = buf.n.reshape(-1, 3)
    aflat = buf.alb.reshape(-1, 3)
    lflat = buf.lab.reshape(-1)
    sflat = buf.spec.reshape(-1)
    hflat = buf.shin.reshape(-1)
    for ids, ts, ks in zip(np.split(fk, bounds), np.split(tk, bounds), np.split(kk, bounds)):
        pr = prims[int(ks[0])]
        Dh = rays[ids]
        nn, loc = pr.surface(Dh * ts[:, None])
        flip = np.einsum("ij,ij->i", nn, Dh) > 0
        nn[flip] *= -1
        nflat[ids] = nn
        aflat[ids] = pr.tex(loc, nn) if pr.tex is not None else pr.color
        lflat[ids] = pr.label
        sflat[ids] = pr.spec
        hflat[ids] = pr.shin


def shadow_map_mask(casters, cam: Camera, buf: Buffers, L, stride=SH_STRIDE, texel=0.003, bias=0.005):
    """Directional-light visibility by a shadow map: the casters are ray-cast along -L on a grid
    orthogonal to L (texel metres); a strided pixel is shadowed when a caster lies above it towards
    the light by more than `bias`.  Returns (H/stride, W/stride) float32, 1 lit, 0 shadowed."""
    zs = buf.z[::stride, ::stride]
    lit = np.ones(zs.shape, dtype=np.float32)
    valid = np.isfinite(zs)
    if not casters or not valid.any():
        return lit
    L = normalize(np.asarray(L, float))
    e1 = normalize(np.cross(L, [0.0, 1.0, 0.0]) if abs(L[1]) < 0.9 else np.cross(L, [1.0, 0, 0]))
    e2 = np.cross(L, e1)
    E = np.stack([e1, e2, L], axis=1)
    hulls = [pr.hull_points() for pr in casters]
    allp = np.concatenate([h for h in hulls if h is not None]) @ E
    lo = allp.min(axis=0)
    hi = allp.max(axis=0)
    span = max(hi[0] - lo[0], hi[1] - lo[1])
    texel = max(texel, span / 1024)
    nx = int(np.ceil((hi[0] - lo[0]) / texel)) + 1
    ny = int(np.ceil((hi[1] - lo[1]) / texel)) + 1
    smap = np.full((ny, nx), -np.inf)
    dtop = hi[2] + 0.01
    Dl = -L
    for pr, hp in zip(casters, hulls):
        q = hp @ E
        i0 = max(int(np.floor((q[:, 0].min() - lo[0]) / texel)), 0)
        i1 = min(int(np.ceil((q[:, 0].max() - lo[0]) / texel)) + 1, nx)
        j0 = max(int(np.floor((q[:, 1].min() - lo[1]) / texel)), 0)
        j1 = min(int(np.ceil((q[:, 1].max() - lo[1]) / texel)) + 1, ny)
        if i1 <= i0 or j1 <= j0:
            continue
        ii, jj = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1))
        s1 = lo[0] + ii.reshape(-1) * texel
        s2 = lo[1] + jj.reshape(-1) * texel
        O = s1[:, None] * e1 + s2[:, None] * e2 + dtop * L
        t = pr.hit(O, np.broadcast_to(Dl, O.shape))
        d = np.where(np.isfinite(t), dtop - t, -np.inf).reshape(j1 - j0, i1 - i0)
        np.maximum(smap[j0:j1, i0:i1], d, out=smap[j0:j1, i0:i1])
    sub = np.flatnonzero(valid)
    Ws = zs.shape[1]
    rs, cs = sub // Ws, sub % Ws
    P = cam.ray_xy[rs * stride, cs * stride] * zs[rs, cs][:, None]
    q = P @ E
    i = np.rint((q[:, 0] - lo[0]) / texel).astype(np.int64)
    j = np.rint((q[:, 1] - lo[1]) / texel).astype(np.int64)
    inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    occ = np.zeros(len(sub), bool)
    occ[inside] = smap[j[inside], i[inside]] > q[inside, 2] + bias
    lit[rs[occ], cs[occ]] = 0.0
    return lit


def shadow_mask(casters, cam: Camera, buf: Buffers, L, ground_planes, stride=SH_STRIDE, only=None):
    """Directional-light visibility on a strided grid: (H/stride, W/stride) float32, 1 lit, 0 shadow.

    A pixel is shadowed when the ray from its surface point towards the light L (unit, camera
    frame) hits one of the casters.  ground_planes: (point, normal) pairs in the camera frame that
    bound how far a shadow can fall (table, wall).  only: optional bool image restricting which
    pixels are tested.
    """
    zs = buf.z[::stride, ::stride]
    Hs, Ws = zs.shape
    lit = np.ones((Hs, Ws), dtype=np.float32)
    valid = np.isfinite(zs)
    if only is not None:
        valid &= only[::stride, ::stride]
    if not valid.any():
        return lit
    for pr in casters:
        c, r = pr.bsphere()
        smax = 1.5
        for p0, nrm in ground_planes:
            den = -L @ nrm
            if den < -1e-6:
                s = (p0 - c) @ nrm / den
                if s > 0:
                    smax = min(smax, s + r / max(-den, 0.2))
        c2 = c - L * smax
        hp = pr.hull_points()
        bb = cam.bbox_of_points(None if hp is None else np.concatenate([hp, hp - L * smax]), pad=3)
        if bb is None:
            continue
        bbs = [bb]
        u0 = min(b[0] for b in bbs) // stride
        u1 = -(-max(b[1] for b in bbs) // stride)
        v0 = min(b[2] for b in bbs) // stride
        v1 = -(-max(b[3] for b in bbs) // stride)
        vs = valid[v0:v1, u0:u1]
        sub = np.flatnonzero(vs)
        if not len(sub):
            continue
        ww = u1 - u0
        rs, cs = sub // ww + v0, sub % ww + u0
        rows, cols = rs * stride, cs * stride
        P = cam.ray_xy[rows, cols] * buf.z[rows, cols][:, None]
        rel = P - c
        along = rel @ L
        perp2 = np.einsum("ij,ij->i", rel, rel) - along ** 2
        cand = (along < r) & (perp2 < r * r * 1.05)
        if not cand.any():
            continue
        rs, cs, P = rs[cand], cs[cand], P[cand]
        O = P + buf.n[rows[cand], cols[cand]] * 1.5e-3
        t = pr.hit(O, np.broadcast_to(L, O.shape))
        hit = np.isfinite(t) & (t > 2e-3)
        lit[rs[hit], cs[hit]] = 0.0
    return lit


def upsample_lit(lit, W, H, soft=1):
    up = cv2.resize(lit, (lit.shape[1] * SH_STRIDE, lit.shape[0] * SH_STRIDE), interpolation=cv2.INTER_LINEAR)
    up = up[:H, :W]
    if up.shape != (H, W):
        up = cv2.resize(lit, (W, H), interpolation=cv2.INTER_LINEAR)
    if soft > 0:
        k = 2 * int(soft) + 1
        up = cv2.GaussianBlur(up, (k, k), 0)
    return up


class Shader:
    """Per-clip constants of the shading (view and half vectors) and the per-frame shading."""

    def __init__(self, cam: Camera, light):
        self.cam = cam
        self.light = light
        L = np.asarray(light["dir"], np.float64)
        V = -cam.rays
        self.Hv = normalize(V + L).astype(np.float32)
        self.L = L.astype(np.float32)
        self.up = np.asarray(light["up"], np.float32)
        self.col = np.asarray(light["color"], np.float32)

    @staticmethod
    def any_spec(buf):
        return bool(buf.spec.max() > 0)

    def shade(self, buf: Buffers, lit, win=None):
        """Linear radiance of the whole image, or of the window (u0, u1, v0, v1) only."""
        lt = self.light
        if win is None:
            win = (0, buf.z.shape[1], 0, buf.z.shape[0])
        u0, u1, v0, v1 = win
        sl = (slice(v0, v1), slice(u0, u1))
        n = buf.n[sl]
        lit = lit[sl]
        ndl = np.clip(n @ self.L, 0.0, None) * lit
        hemi = 0.75 + 0.25 * (n @ self.up)
        amb = np.float32(lt["ambient"])
        k = amb * hemi + (1 - amb) * np.float32(lt["intensity"]) * ndl
        rad = buf.alb[sl] * (k[..., None] * self.col)
        spec = buf.spec[sl]
        if spec.max() > 0:
            ndh = np.clip(np.einsum("ijk,ijk->ij", n, self.Hv[sl]), 1e-6, 1)
            sp = spec * np.exp(buf.shin[sl] * np.log(ndh)) * lit * np.float32(lt["intensity"])
            rad += sp[..., None] * self.col
        sky = ~np.isfinite(buf.z[sl])
        rad[sky] = lt["bg"]
        return rad


_GAMMA8 = np.clip(np.rint(np.linspace(0, 1, 4096) ** (1 / 2.2) * 255.0), 0, 255).astype(np.uint8)


def to_srgb8(rad, noise=None, gain=1.0, blur=0.6):
    """Linear radiance -> 8-bit sRGB-ish: gain (scalar or per-pixel map: exposure x vignette),
    gamma 1/2.2 through a table, a slight optical blur, then integer sensor noise (int16 image)."""
    if np.ndim(gain) == 2:
        gain = gain[..., None]
    q = np.clip(rad * (np.asarray(gain, np.float32) * 4095.0), 0, 4095).astype(np.uint16)
    img = _GAMMA8[q]
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if noise is not None:
        img = np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    return img


def vignette_map(W, H, strength):
    yy, xx = np.mgrid[0:H, 0:W]
    rr = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
    return (1 - strength * rr).astype(np.float32)


class DepthSensor:
    """RGB-D depth model: noise growing with z^2, a low-frequency wobble, flying pixels at depth
    edges, dropout at grazing angles, a projector-shadow band beside foreground edges, random
    pixel and blob holes, min / max range, and millimetre quantisation (uint16, 0 = hole).

    prm: k_noise (sigma = k z^2, metres), p_drop, n_blobs, fly_frac, min_range, max_range,
    shadow_px.  Per-frame randomness is drawn from small banks of noise images, rolled by random
    offsets (cheap, deterministic).
    """

    def __init__(self, cam: Camera, rng, prm):
        self.cam, self.rng, self.prm = cam, rng, prm
        H, W = cam.H, cam.W
        self.gauss = [rng.standard_normal((H, W), dtype=np.float32) for _ in range(2)]
        self.unif = [rng.random((H, W), dtype=np.float32) for _ in range(3)]
        self.k3 = np.ones((3, 3), np.uint8)

    def _roll(self, bank):
        rng = self.rng
        a = bank[int(rng.integers(len(bank)))]
        return np.roll(a, (int(rng.integers(a.shape[0])), int(rng.integers(a.shape[1]))), axis=(0, 1))

    def __call__(self, z, n):
        prm, rng, cam = self.prm, self.rng, self.cam
        H, W = z.shape
        zc = np.where(np.isfinite(z), z, 0.0).astype(np.float32)
        valid = (zc > prm["min_range"]) & (zc < prm["max_range"])
        z2 = zc * zc
        lf = cv2.resize(rng.standard_normal((6, 8)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
        noisy = zc + (self._roll(self.gauss) + 0.25 * lf) * (np.float32(prm["k_noise"]) * z2)
        zmax = cv2.dilate(zc, self.k3)
        zmin = cv2.erode(np.where(valid, zc, np.float32(10.0)), self.k3)
        edge = valid & ((zmax - zmin) > 0.03)
        u1 = self._roll(self.unif)
        u2 = self._roll(self.unif)
        fly = edge & (u1 > 1 - prm["fly_frac"])
        noisy = np.where(fly, zmin + u2 * (zmax - zmin), noisy)
        cosv = np.abs(np.einsum("ijk,ijk->ij", n, cam.rays32))
        hole = (~valid) | (u1 < prm["p_drop"]) | ((cosv < 0.12) & (u2 < 0.8))
        s = int(prm["shadow_px"])
        if s > 0:
            zl = np.full_like(zc, 10.0)
            zl[:, s:] = np.where(valid[:, :-s], zc[:, :-s], np.float32(10.0))
            hole |= valid & (zl < zc - 0.04)
        for _ in range(rng.poisson(prm["n_blobs"])):
            cxb, cyb = rng.uniform(0, W), rng.uniform(0, H)
            ax = rng.uniform(3, 18) * W / 640
            ay = rng.uniform(2, 12) * W / 640
            x0, x1 = int(max(cxb - ax - 1, 0)), int(min(cxb + ax + 2, W))
            y0, y1 = int(max(cyb - ay - 1, 0)), int(min(cyb + ay + 2, H))
            if x1 <= x0 or y1 <= y0:
                continue
            yy, xx = np.mgrid[y0:y1, x0:x1]
            hole[y0:y1, x0:x1] |= ((xx - cxb) / ax) ** 2 + ((yy - cyb) / ay) ** 2 <= 1
        mm = np.clip(np.rint(noisy * 1000.0), 0, 65535).astype(np.uint16)
        mm[hole] = 0
        return mm
