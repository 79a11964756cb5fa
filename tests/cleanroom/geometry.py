"""Analytic primitives for the clean-room renderer: ray intersection, signed distance, transforms.

Every primitive is stored in one coordinate frame (world when a scene is built, camera when it is
rendered).  Rays are given as origins O (3,) or (N, 3) and unit directions D (N, 3); intersection
returns the ray parameter t (inf where missed), the unit outward normal and a point in the
primitive's own frame (for texturing).
"""
from __future__ import annotations

import numpy as np

EPS = 1e-6
INF = np.inf


def normalize(v, axis=-1):
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, 1e-12)


def rot_axis_angle(axis, angle):
    """Rodrigues rotation matrix (proper rotation) about a unit axis."""
    a = normalize(axis)
    x, y, z = a
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    return np.array([
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ])


def rot_from_rotvec(rv):
    rv = np.asarray(rv, dtype=np.float64)
    ang = np.linalg.norm(rv)
    if ang < 1e-12:
        return np.eye(3)
    return rot_axis_angle(rv / ang, ang)


def rotvec_from_rot(R):
    """Inverse of rot_from_rotvec (angle in [0, pi])."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    ang = np.arccos(cos)
    if ang < 1e-9:
        return np.zeros(3)
    if np.pi - ang < 1e-6:
        # axis from the symmetric part
        M = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(M)))
        axis = M[:, i] / np.sqrt(max(M[i, i], 1e-12))
        return normalize(axis) * ang
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2.0 * np.sin(ang)) * ang


def quat_wxyz_from_rot(R):
    """Unit quaternion (w, x, y, z) of a rotation matrix, canonical sign w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return q


def rot_from_quat_wxyz(q):
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def slerp_rot(R0, R1, s):
    """Interpolate rotations: R0 * exp(s * log(R0^T R1))."""
    rv = rotvec_from_rot(R0.T @ R1)
    return R0 @ rot_from_rotvec(rv * s)


def _dot(a, b):
    if a.ndim == 2 and b.ndim == 2:
        return np.einsum("ij,ij->i", a, b)
    return np.sum(a * b, axis=-1)


def _sqrt_pos(h):
    return np.sqrt(np.maximum(h, 0.0))


class Prim:
    """One analytic primitive.

    kinds and geometry (all in the primitive's frame of storage):
      sphere  c, r
      capsule a, b, r
      box     c, R (columns = local axes), h (half extents)
      frustum c (centre of the base disc), R (local z = axis), r0 (base), r1 (top), H
      hollow  c, R, r (outer), ri (inner), H, b (bottom thickness): an open cup
      plane   p, R (columns e1, e2, n), lim (half sizes along e1, e2; inf = unbounded)
    label: small int written into the id buffer; tex: callable(local_pts, normals_local) -> albedo
    """

    def __init__(self, kind, label, color=(0.5, 0.5, 0.5), spec=0.0, shin=30.0, tex=None, **g):
        self.kind = kind
        self.label = int(label)
        self.color = np.asarray(color, dtype=np.float64)
        self.spec = float(spec)
        self.shin = float(shin)
        self.tex = tex
        self.g = {k: (np.asarray(v, dtype=np.float64) if not np.isscalar(v) else float(v)) for k, v in g.items()}

    # ------------------------------------------------------------------ transforms
    def transformed(self, R, t):
        """A copy moved by the rigid motion x -> R x + t."""
        g = dict(self.g)
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        for key in ("c", "a", "b", "p"):
            if key in g and not np.isscalar(g[key]):
                g[key] = R @ g[key] + t
        if "R" in g:
            g["R"] = R @ g["R"]
        out = Prim.__new__(Prim)
        out.__dict__.update(self.__dict__)
        out.g = g
        return out

    def bsphere(self):
        g = self.g
        k = self.kind
        if k == "sphere":
            return g["c"], g["r"]
        if k == "capsule":
            return 0.5 * (g["a"] + g["b"]), 0.5 * np.linalg.norm(g["b"] - g["a"]) + g["r"]
        if k == "box":
            return g["c"], float(np.linalg.norm(g["h"]))
        if k in ("frustum", "hollow"):
            H = g["H"]
            rr = max(g.get("r0", 0.0), g.get("r1", 0.0), g.get("r", 0.0))
            return g["c"] + g["R"][:, 2] * (H / 2), float(np.hypot(rr, H / 2))
        if k == "plane":
            return g["p"], INF
        raise ValueError(k)

    def hull_points(self):
        """Points whose convex hull contains the primitive (for screen-space culling)."""
        g = self.g
        k = self.kind
        cube = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        if k == "sphere":
            return g["c"] + g["r"] * cube
        if k == "capsule":
            return np.concatenate([g["a"] + g["r"] * cube, g["b"] + g["r"] * cube])
        if k == "box":
            return g["c"] + (cube * g["h"]) @ g["R"].T
        if k in ("frustum", "hollow"):
            rr = max(g.get("r0", 0.0), g.get("r1", 0.0), g.get("r", 0.0))
            loc = (cube + np.array([0, 0, 1.0])) * np.array([rr, rr, g["H"] / 2])
            return g["c"] + loc @ g["R"].T
        return None

    # ------------------------------------------------------------------ ray casting
    def hit(self, O, D):
        """Ray parameter t of the first hit (inf where missed); D unit (N, 3); O (3,) or (N, 3)."""
        return getattr(self, "_hit_" + self.kind)(O, D)

    def surface(self, P):
        """Outward unit normals and local (texture) coordinates at surface points P (N, 3)."""
        return getattr(self, "_surf_" + self.kind)(P)

    def intersect(self, O, D):
        t = self.hit(O, D)
        ok = np.isfinite(t)
        Oa = np.broadcast_to(O, D.shape)
        P = Oa + D * np.where(ok, t, 0.0)[:, None]
        n, loc = self.surface(P)
        return t, n, loc

    # sphere
    def _hit_sphere(self, O, D):
        c, r = self.g["c"], self.g["r"]
        if np.ndim(O) == 1:
            oc = O - c
            b = D @ oc
            cc = float(oc @ oc) - r * r
        else:
            oc = O - c
            b = _dot(D, oc)
            cc = _dot(oc, oc) - r * r
        h = b * b - cc
        t = -b - _sqrt_pos(h)
        return np.where((h >= 0) & (t > EPS), t, INF)

    def _surf_sphere(self, P):
        d = P - self.g["c"]
        return d / self.g["r"], d

    # capsule (after Inigo Quilez's analytic capsule intersection)
    def _hit_capsule(self, O, D):
        A, B, r = self.g["a"], self.g["b"], self.g["r"]
        ba = B - A
        baba = float(ba @ ba)
        bard = D @ ba
        if np.ndim(O) == 1:
            oa = O - A
            ob = O - B
            baoa = float(ba @ oa)
            rdoa = D @ oa
            rdob = D @ ob
            c = baba * float(oa @ oa) - baoa * baoa - r * r * baba
            c2a = float(oa @ oa) - r * r
            c2b = float(ob @ ob) - r * r
        else:
            oa = O - A
            ob = O - B
            baoa = oa @ ba
            rdoa = _dot(D, oa)
            rdob = _dot(D, ob)
            c = baba * _dot(oa, oa) - baoa * baoa - r * r * baba
            c2a = _dot(oa, oa) - r * r
            c2b = _dot(ob, ob) - r * r
        a = baba - bard * bard
        b = baba * rdoa - baoa * bard
        h = b * b - a * c
        okh = (h >= 0) & (a > 1e-14)
        a_safe = np.where(a > 1e-14, a, 1.0)
        t = (-b - _sqrt_pos(h)) / a_safe
        y = baoa + t * bard
        body = okh & (y > 0) & (y < baba)
        # end caps: the sphere on the side the body hit fell off
        capA = y <= 0
        b2 = np.where(capA, rdoa, rdob)
        c2 = np.where(capA, c2a, c2b)
        h2 = b2 * b2 - c2
        tc = -b2 - _sqrt_pos(h2)
        okc = (~body) & (h2 > 0) & ((h >= 0) | (a <= 1e-14))
        # rays parallel to the axis (a ~ 0): test both caps
        t = np.where(body, t, np.where(okc, tc, INF))
        return np.where(t > EPS, t, INF)

    def _surf_capsule(self, P):
        A, B, r = self.g["a"], self.g["b"], self.g["r"]
        ba = B - A
        pa = P - A
        hh = np.clip(pa @ ba / max(float(ba @ ba), 1e-14), 0.0, 1.0)
        n = (pa - hh[:, None] * ba) / r
        loc = np.zeros_like(P)
        loc[:, 0] = hh
        return n, loc

    # box
    def _local(self, O, D):
        R, c = self.g["R"], self.g["c"]
        Ol = (O - c) @ R  # == R^T (O - c)
        Dl = D @ R
        if Ol.ndim == 1:
            Ol = np.broadcast_to(Ol, Dl.shape)
        return Ol, Dl

    def _hit_box(self, O, D):
        h = self.g["h"]
        Ol, Dl = self._local(O, D)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(np.abs(Dl) < 1e-12, 1e-12, Dl)
        t1 = (-h - Ol) * inv
        t2 = (h - Ol) * inv
        tmin = np.minimum(t1, t2).max(axis=1)
        tmax = np.maximum(t1, t2).min(axis=1)
        return np.where((tmax >= tmin) & (tmin > EPS), tmin, INF)

    def _surf_box(self, P):
        R, c, h = self.g["R"], self.g["c"], self.g["h"]
        Pl = (P - c) @ R
        q = np.abs(Pl) / h
        ax = np.argmax(q, axis=1)
        nl = np.zeros_like(Pl)
        idx = np.arange(len(Pl))
        nl[idx, ax] = np.sign(Pl[idx, ax])
        return nl @ R.T, Pl

    # frustum (capped cone / cylinder along local z from 0 to H)
    def _hit_frustum(self, O, D):
        g = self.g
        r0, r1, H = g["r0"], g["r1"], g["H"]
        k = (r1 - r0) / H
        Ol, Dl = self._local(O, D)
        ox, oy, oz = Ol[:, 0], Ol[:, 1], Ol[:, 2]
        dx, dy, dz = Dl[:, 0], Dl[:, 1], Dl[:, 2]
        rho0 = r0 + k * oz
        a = dx * dx + dy * dy - k * k * dz * dz
        b = 2 * (ox * dx + oy * dy - k * dz * rho0)
        c = ox * ox + oy * oy - rho0 * rho0
        disc = b * b - 4 * a * c
        a_safe = np.where(np.abs(a) > 1e-12, a, 1e-12)
        sq = _sqrt_pos(disc)
        best = np.full(len(Dl), INF)
        for root in ((-b - sq) / (2 * a_safe), (-b + sq) / (2 * a_safe)):
            z = oz + root * dz
            ok = (disc >= 0) & (root > EPS) & (z >= 0) & (z <= H) & (r0 + k * z >= 0) & (root < best)
            best = np.where(ok, root, best)
        dzs = np.where(np.abs(dz) < 1e-12, 1e-12, dz)
        for zc, rc in ((H, r1), (0.0, r0)):
            tc = (zc - oz) / dzs
            px, py = ox + tc * dx, oy + tc * dy
            ok = (tc > EPS) & (px * px + py * py <= rc * rc) & (tc < best)
            best = np.where(ok, tc, best)
        return best

    def _surf_frustum(self, P):
        g = self.g
        r0, r1, H = g["r0"], g["r1"], g["H"]
        k = (r1 - r0) / H
        Pl = (P - g["c"]) @ g["R"]
        rho_want = r0 + k * Pl[:, 2]
        rho = np.hypot(Pl[:, 0], Pl[:, 1])
        d_side = np.abs(rho - rho_want)
        d_top = np.abs(Pl[:, 2] - H)
        d_bot = np.abs(Pl[:, 2])
        nl = normalize(np.stack([Pl[:, 0], Pl[:, 1], -k * rho_want], axis=-1))
        top = (d_top < d_side) & (d_top <= d_bot)
        bot = (d_bot < d_side) & (d_bot < d_top)
        nl[top] = (0, 0, 1.0)
        nl[bot] = (0, 0, -1.0)
        return nl @ g["R"].T, Pl

    # hollow cup: outer wall, rim, inner wall, inner bottom, outer bottom
    def _hit_hollow(self, O, D):
        g = self.g
        r, ri, H, bt = g["r"], g["ri"], g["H"], g["b"]
        Ol, Dl = self._local(O, D)
        ox, oy, oz = Ol[:, 0], Ol[:, 1], Ol[:, 2]
        dx, dy, dz = Dl[:, 0], Dl[:, 1], Dl[:, 2]
        a = dx * dx + dy * dy
        a_safe = np.where(a > 1e-12, a, 1e-12)
        b = 2 * (ox * dx + oy * dy)
        best = np.full(len(Dl), INF)
        c = ox * ox + oy * oy - r * r
        disc = b * b - 4 * a * c
        t = (-b - _sqrt_pos(disc)) / (2 * a_safe)
        z = oz + t * dz
        ok = (disc >= 0) & (t > EPS) & (z >= 0) & (z <= H)
        best = np.where(ok, t, best)
        c = ox * ox + oy * oy - ri * ri
        disc = b * b - 4 * a * c
        t = (-b + _sqrt_pos(disc)) / (2 * a_safe)
        z = oz + t * dz
        ok = (disc >= 0) & (t > EPS) & (z >= bt) & (z <= H) & (t < best)
        best = np.where(ok, t, best)
        dzs = np.where(np.abs(dz) < 1e-12, 1e-12, dz)
        for zc, rlo, rhi in ((H, ri, r), (0.0, 0.0, r), (bt, 0.0, ri)):
            tc = (zc - oz) / dzs
            px, py = ox + tc * dx, oy + tc * dy
            rr = px * px + py * py
            ok = (tc > EPS) & (rr <= rhi * rhi) & (rr >= rlo * rlo) & (tc < best)
            best = np.where(ok, tc, best)
        return best

    def _surf_hollow(self, P):
        g = self.g
        r, ri, H, bt = g["r"], g["ri"], g["H"], g["b"]
        Pl = (P - g["c"]) @ g["R"]
        rho = np.hypot(Pl[:, 0], Pl[:, 1])
        z = Pl[:, 2]
        big = 1e9
        d = np.stack([
            np.where((z >= -1e-7) & (z <= H + 1e-7), np.abs(rho - r), big),          # 1 outer wall
            np.where(rho >= ri - 1e-7, np.abs(z - H), big),                          # 2 rim
            np.where(rho <= r + 1e-7, np.abs(z), big),                               # 3 outer bottom
            np.where((z >= bt - 1e-7), np.abs(rho - ri), big),                       # 4 inner wall
            np.where(rho <= ri + 1e-7, np.abs(z - bt), big),                         # 5 inner bottom
        ], axis=1)
        kind = np.argmin(d, axis=1) + 1
        radial = normalize(np.stack([Pl[:, 0], Pl[:, 1], np.zeros(len(Pl))], axis=-1))
        nl = np.where((kind == 4)[:, None], -radial, radial)
        nl[(kind == 2) | (kind == 5)] = (0, 0, 1.0)
        nl[kind == 3] = (0, 0, -1.0)
        return nl @ g["R"].T, np.concatenate([Pl, kind[:, None].astype(np.float64)], axis=1)

    # plane
    def _hit_plane(self, O, D):
        g = self.g
        R, p = g["R"], g["p"]
        n = R[:, 2]
        denom = D @ n
        dn = np.where(np.abs(denom) < 1e-12, 1e-12, denom)
        t = ((p - O) @ n if np.ndim(O) == 1 else _dot(p - O, n)) / dn
        ok = (t > EPS) & (denom < 0)
        lim = g["lim"]
        if np.isfinite(lim).any():
            Oa = np.broadcast_to(O, D.shape)
            Pl = (Oa + D * np.where(ok, t, 0.0)[:, None] - p) @ R
            ok &= (np.abs(Pl[:, 0]) <= lim[0]) & (np.abs(Pl[:, 1]) <= lim[1])
        return np.where(ok, t, INF)

    def _surf_plane(self, P):
        g = self.g
        return np.broadcast_to(g["R"][:, 2], P.shape).copy(), (P - g["p"]) @ g["R"]

    # ------------------------------------------------------------------ signed distance
    def sdf(self, P):
        P = np.atleast_2d(np.asarray(P, dtype=np.float64))
        g = self.g
        k = self.kind
        if k == "sphere":
            return np.linalg.norm(P - g["c"], axis=1) - g["r"]
        if k == "capsule":
            ba = g["b"] - g["a"]
            pa = P - g["a"]
            hh = np.clip(pa @ ba / max(ba @ ba, 1e-14), 0, 1)
            return np.linalg.norm(pa - hh[:, None] * ba, axis=1) - g["r"]
        if k == "box":
            q = np.abs((P - g["c"]) @ g["R"]) - g["h"]
            outside = np.linalg.norm(np.maximum(q, 0), axis=1)
            inside = np.minimum(q.max(axis=1), 0)
            return outside + inside
        if k in ("frustum", "hollow"):
            Pl = (P - g["c"]) @ g["R"]
            rho = np.hypot(Pl[:, 0], Pl[:, 1])
            H = g["H"]
            if k == "frustum":
                r0, r1 = g["r0"], g["r1"]
                rad = r0 + (r1 - r0) * np.clip(Pl[:, 2] / H, 0, 1)
                # slightly conservative for cones; exact for cylinders
                dr = (rho - rad) / np.sqrt(1 + ((r1 - r0) / H) ** 2)
            else:
                dr = rho - g["r"]
            dz = np.maximum(-Pl[:, 2], Pl[:, 2] - H)
            q = np.stack([dr, dz], axis=1)
            d = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
            if k == "hollow":
                # subtract the inner cavity (cylinder ri from b to beyond H)
                dri = g["ri"] - rho
                dzi = g["b"] - Pl[:, 2]
                qi = np.stack([-dri, -(Pl[:, 2] - g["b"])], axis=1)  # inside cavity: both negative
                cav = np.linalg.norm(np.maximum(qi, 0), axis=1) + np.minimum(qi.max(axis=1), 0)
                d = np.maximum(d, -cav)
                del dri, dzi
            return d
        if k == "plane":
            return (P - g["p"]) @ g["R"][:, 2]
        raise ValueError(k)


def union_sdf(prims, P):
    d = np.full(len(np.atleast_2d(P)), INF)
    for pr in prims:
        d = np.minimum(d, pr.sdf(P))
    return d


def make_frame(z_axis, x_hint=None):
    """A rotation whose third column is z_axis."""
    z = normalize(z_axis)
    if x_hint is None:
        x_hint = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = normalize(x_hint - (x_hint @ z) * z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)
