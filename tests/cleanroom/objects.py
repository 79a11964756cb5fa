"""Object builders for the clean-room scenes.

Each builder returns an ObjectModel: primitives in the object's own frame (origin at the centre of
its footprint on the support, +z up), grasp candidates in that frame, and how it may move.
A grasp candidate is (pA, pB, nA, nB, approach_dirs): pA/pB the two surface points where the
first/second finger of the pair touch, nA/nB the outward surface normals there, and a list of unit
approach directions (the gripper +z, pointing from the palm towards the object, orthogonal to the
closing line pB - pA).
"""
from __future__ import annotations

import numpy as np

from .geometry import Prim, normalize, rot_axis_angle

OBJ = 10          # label of the grasped (moving) object
CAB = 4           # label of the fixed cabinet around a drawer

PALETTE = {
    "red": (0.78, 0.12, 0.10), "green": (0.15, 0.58, 0.20), "blue": (0.12, 0.28, 0.78),
    "yellow": (0.92, 0.80, 0.12), "orange": (0.95, 0.48, 0.08), "purple": (0.48, 0.18, 0.62),
    "white": (0.88, 0.88, 0.85), "black": (0.08, 0.08, 0.09), "grey": (0.48, 0.48, 0.50),
    "pink": (0.95, 0.52, 0.66), "brown": (0.48, 0.30, 0.14), "teal": (0.06, 0.52, 0.52),
}


def srgb_to_lin(c):
    return np.power(np.clip(np.asarray(c, float), 0, 1), 2.2)


def pick_colour(rng, avoid=None):
    names = sorted(PALETTE)
    if avoid:
        names = [n for n in names if n not in avoid]
    name = names[rng.integers(len(names))]
    c = np.clip(np.asarray(PALETTE[name]) * rng.uniform(0.85, 1.1) + rng.normal(0, 0.025, 3), 0, 1)
    return name, srgb_to_lin(c)


class ObjectModel:
    def __init__(self, kind, name, colour_name, prims, candidates, functional, action_kinds,
                 fixed_prims=(), pull_axis=None, max_travel=0.25):
        self.kind = kind                  # object_kind in the ground truth
        self.name = name                  # noun used in the instruction
        self.colour_name = colour_name
        self.prims = prims                # moving object, object frame
        self.candidates = candidates
        self.functional = functional
        self.action_kinds = action_kinds  # subset of ("lift", "slide", "pull")
        self.fixed_prims = list(fixed_prims)  # static parts (cabinet), object frame
        self.pull_axis = pull_axis
        self.max_travel = max_travel


def _band_tex(base, band, lo, hi, axis=2, side_only=True):
    def tex(P, n):
        out = np.broadcast_to(base, P.shape).copy()
        sel = (P[:, axis] > lo) & (P[:, axis] < hi)
        out[sel] = band
        return out
    return tex


def _tilted(down_axis, side_axis, thetas_deg):
    out = []
    for th in thetas_deg:
        t = np.deg2rad(th)
        for sgn in ((1, -1) if th != 0 else (1,)):
            out.append(normalize(np.cos(t) * down_axis + sgn * np.sin(t) * side_axis))
    return out


def _pair(p, a, half):
    return p - a * half, p + a * half, -a, a


def make_box(rng, small=False, hard=False):
    cname, col = pick_colour(rng)
    if small:
        s = rng.uniform(0.025, 0.045)
        size = np.array([s, s, s]) * rng.uniform(0.9, 1.1, 3)
        kind, name = "block", "block"
    else:
        size = np.array([rng.uniform(0.04, 0.075), rng.uniform(0.05, 0.16), rng.uniform(0.05, 0.16)])
        if rng.random() < 0.5:
            size[:2] = size[[1, 0]]
        kind, name = "box", "box"
    _, col2 = pick_colour(rng, avoid=[cname])
    h = size / 2
    tex = None
    if not small and rng.random() < 0.7:
        lo, hi = sorted(rng.uniform(-0.3, 0.3, 2) * size[2])
        hi = max(hi, lo + 0.2 * size[2])
        base, band = col, col2

        def tex(P, n, base=base, band=band, lo=lo, hi=hi, hz=h[2]):
            out = np.broadcast_to(base, P.shape).copy()
            side = np.abs(P[:, 2]) < hz - 1e-4
            out[side & (P[:, 2] > lo) & (P[:, 2] < hi)] = band
            return out
    prims = [Prim("box", OBJ, col, spec=0.05, shin=20, tex=tex, c=(0, 0, h[2]), R=np.eye(3), h=h)]
    cands = []
    for ax in (0, 1):
        if size[ax] > 0.088:
            continue
        a = np.eye(3)[ax]
        b = np.eye(3)[1 - ax]
        for _ in range(3):
            zc = rng.uniform(max(size[2] - 0.03, 0.45 * size[2]), size[2] - 0.008)
            off = rng.uniform(-0.3, 0.3) * h[1 - ax]
            p = np.array([0, 0, zc]) + b * off
            for sgn in (1, -1):
                pA, pB, nA, nB = _pair(p, a * sgn, h[ax])
                dirs = _tilted(np.array([0, 0, -1.0]), b, (0, 25, 50, 75, 90))
                cands.append((pA, pB, nA, nB, dirs))
    return ObjectModel(kind, name, cname, prims, cands, False, ("lift", "slide"))


def make_can(rng):
    cname, col = pick_colour(rng)
    _, col2 = pick_colour(rng, avoid=[cname])
    r = rng.uniform(0.024, 0.04)
    H = rng.uniform(0.07, 0.14)
    lo, hi = H * rng.uniform(0.2, 0.4), H * rng.uniform(0.6, 0.85)
    prims = [Prim("frustum", OBJ, col, spec=0.35, shin=40, tex=_band_tex(col, col2, lo, hi),
                  c=(0, 0, 0), R=np.eye(3), r0=r, r1=r, H=H)]
    cands = []
    for phi in np.linspace(0, np.pi, 6, endpoint=False) + rng.uniform(0, np.pi / 6):
        a = np.array([np.cos(phi), np.sin(phi), 0.0])
        b = np.cross(np.array([0, 0, 1.0]), a)
        zc = rng.uniform(0.55 * H, H - 0.012)
        for sgn in (1, -1):
            pA, pB, nA, nB = _pair(np.array([0, 0, zc]), a * sgn, r)
            dirs = _tilted(np.array([0, 0, -1.0]), b, (15, 40, 65, 90))
            cands.append((pA, pB, nA, nB, dirs))
    return ObjectModel("can", "can", cname, prims, cands, False, ("lift", "slide"))


def make_bottle(rng):
    cname, col = pick_colour(rng)
    _, col2 = pick_colour(rng, avoid=[cname])
    _, capc = pick_colour(rng)
    r = rng.uniform(0.026, 0.038)
    Hb = rng.uniform(0.11, 0.19)
    rn = rng.uniform(0.011, 0.014)
    Hs = rng.uniform(0.025, 0.045)
    Hn = rng.uniform(0.015, 0.03)
    rc = rn + rng.uniform(0.001, 0.003)
    Hc = rng.uniform(0.014, 0.02)
    z = 0.0
    lo, hi = Hb * rng.uniform(0.25, 0.4), Hb * rng.uniform(0.6, 0.85)
    prims = [Prim("frustum", OBJ, col, spec=0.5, shin=60, tex=_band_tex(col, col2, lo, hi),
                  c=(0, 0, 0), R=np.eye(3), r0=r, r1=r, H=Hb)]
    prims.append(Prim("frustum", OBJ, col, spec=0.5, shin=60, c=(0, 0, Hb), R=np.eye(3), r0=r, r1=rn, H=Hs))
    prims.append(Prim("frustum", OBJ, col, spec=0.5, shin=60, c=(0, 0, Hb + Hs), R=np.eye(3), r0=rn, r1=rn, H=Hn))
    ztop = Hb + Hs + Hn
    prims.append(Prim("frustum", OBJ, capc, spec=0.2, shin=20, c=(0, 0, ztop), R=np.eye(3), r0=rc, r1=rc, H=Hc))
    cands = []
    for phi in np.linspace(0, np.pi, 6, endpoint=False) + rng.uniform(0, np.pi / 6):
        a = np.array([np.cos(phi), np.sin(phi), 0.0])
        b = np.cross(np.array([0, 0, 1.0]), a)
        for sgn in (1, -1):
            if rng.random() < 0.5:   # body
                zc = rng.uniform(0.35 * Hb, 0.8 * Hb)
                pA, pB, nA, nB = _pair(np.array([0, 0, zc]), a * sgn, r)
                dirs = _tilted(np.array([0, 0, -1.0]), b, (60, 75, 90))
            else:                    # cap
                zc = ztop + Hc * rng.uniform(0.35, 0.7)
                pA, pB, nA, nB = _pair(np.array([0, 0, zc]), a * sgn, rc)
                dirs = _tilted(np.array([0, 0, -1.0]), b, (0, 20, 40))
            cands.append((pA, pB, nA, nB, dirs))
    return ObjectModel("bottle", "bottle", cname, prims, cands, False, ("lift",))


def make_mug(rng, toward_cam_azim):
    cname, col = pick_colour(rng)
    r = rng.uniform(0.034, 0.045)
    H = rng.uniform(0.08, 0.105)
    wall = rng.uniform(0.004, 0.006)
    inner = col * 0.8

    def mug_tex(P, n, col=col, inner=inner):
        out = np.broadcast_to(col, (len(P), 3)).copy()
        out[(P[:, 3] == 4) | (P[:, 3] == 5)] = inner
        return out
    prims = [Prim("hollow", OBJ, col, spec=0.45, shin=50, tex=mug_tex, c=(0, 0, 0), R=np.eye(3),
                  r=r, ri=r - wall, H=H, b=0.008)]
    # handle: a C in the vertical plane through the axis, at azimuth psi
    psi = toward_cam_azim + rng.choice([-1, 1]) * rng.uniform(np.deg2rad(45), np.deg2rad(135))
    ah = np.array([np.cos(psi), np.sin(psi), 0.0])
    m = np.cross(np.array([0, 0, 1.0]), ah)
    rb = rng.uniform(0.005, 0.007)
    wh = rng.uniform(0.024, 0.034)
    zc, hh = 0.52 * H, rng.uniform(0.25, 0.3) * H
    ths = np.linspace(-np.pi / 2, np.pi / 2, 9)

    def arc(th):
        return ah * (r - 0.004 + wh * np.cos(th)) + np.array([0, 0, zc + hh * np.sin(th)])
    pts = [arc(t) for t in ths]
    for p0, p1 in zip(pts[:-1], pts[1:]):
        prims.append(Prim("capsule", OBJ, col, spec=0.45, shin=50, a=p0, b=p1, r=rb))
    cands = []
    for th in rng.uniform(-0.45, 0.45, 4):
        Q = arc(th)
        N = normalize(ah * (np.cos(th) / wh) + np.array([0, 0, np.sin(th) / hh]))   # outward
        for sgn in (1, -1):
            pA, pB, nA, nB = _pair(Q, m * sgn, rb)
            dirs = [normalize(rot_axis_angle(m, np.deg2rad(a)) @ -N) for a in (-60, -30, 0, 30, 60)]
            cands.append((pA, pB, nA, nB, dirs))
    return ObjectModel("mug", "mug", cname, prims, cands, True, ("lift",))


def make_drawer(rng):
    """A small chest on the table, front at y = 0 facing -y; the top drawer is the object."""
    wood_names = ["brown", "white", "grey", "black"]
    cab_name = wood_names[rng.integers(len(wood_names))]
    cab = srgb_to_lin(np.asarray(PALETTE[cab_name]) * rng.uniform(0.85, 1.1))
    front_name, front = pick_colour(rng) if rng.random() < 0.5 else (cab_name, cab * rng.uniform(0.8, 1.2))
    Wc = rng.uniform(0.3, 0.45)
    Hc = rng.uniform(0.18, 0.3)
    Dc = rng.uniform(0.28, 0.35)
    t = 0.018
    ho = rng.uniform(0.08, 0.12)
    zo = Hc - t - ho / 2 - 0.004
    wo = Wc - 2 * t
    fixed = [
        Prim("box", CAB, cab, spec=0.1, c=(0, Dc / 2, Hc - t / 2), R=np.eye(3), h=(Wc / 2, Dc / 2, t / 2)),
        Prim("box", CAB, cab, spec=0.1, c=(0, Dc / 2, (zo - ho / 2) / 2), R=np.eye(3),
             h=(Wc / 2, Dc / 2, (zo - ho / 2) / 2)),
        Prim("box", CAB, cab, spec=0.1, c=(-Wc / 2 + t / 2, Dc / 2, Hc / 2), R=np.eye(3), h=(t / 2, Dc / 2, Hc / 2)),
        Prim("box", CAB, cab, spec=0.1, c=(Wc / 2 - t / 2, Dc / 2, Hc / 2), R=np.eye(3), h=(t / 2, Dc / 2, Hc / 2)),
        Prim("box", CAB, cab * 0.6, c=(0, Dc - t / 2, Hc / 2), R=np.eye(3), h=(Wc / 2, t / 2, Hc / 2)),
    ]
    # the lower part of the front gets a fake (fixed) second drawer seam: a slightly darker board
    zb = (zo - ho / 2) / 2
    fixed.append(Prim("box", CAB, cab * 0.85, c=(0, -0.002, zb), R=np.eye(3),
                      h=(wo / 2 - 0.002, 0.002, max(zb - 0.006, 0.01))))
    ff = 0.016                     # front board thickness
    dd = Dc - 0.05                 # drawer depth
    prims = [
        Prim("box", OBJ, front, spec=0.15, c=(0, ff / 2 - 0.003, zo), R=np.eye(3),
             h=(wo / 2 - 0.002, ff / 2, ho / 2 - 0.002)),
        Prim("box", OBJ, front * 0.8, c=(0, ff + dd / 2 - 0.003, zo - 0.008), R=np.eye(3),
             h=(wo / 2 - 0.008, dd / 2, ho / 2 - 0.012)),
    ]
    metal = srgb_to_lin(np.array([0.72, 0.72, 0.74]) * rng.uniform(0.7, 1.1))
    standoff = rng.uniform(0.022, 0.032)
    yb = -0.003 - standoff
    cands = []
    if rng.random() < 0.75:        # bar handle
        Lb = rng.uniform(0.08, 0.14)
        rb = rng.uniform(0.005, 0.0075)
        A = np.array([-Lb / 2, yb, zo])
        B = np.array([Lb / 2, yb, zo])
        prims.append(Prim("capsule", OBJ, metal, spec=0.9, shin=80, a=A, b=B, r=rb))
        for e in (A, B):
            q = e * np.array([0.85, 1, 1])
            prims.append(Prim("capsule", OBJ, metal, spec=0.9, shin=80, a=q, b=q * np.array([1, 0, 1]) +
                              np.array([0, -0.003, 0]), r=rb * 0.75))
        for off in rng.uniform(-0.25, 0.25, 3) * Lb:
            Q = np.array([off, yb, zo])
            for sgn in (1, -1):
                pA, pB, nA, nB = _pair(Q, np.array([0, 0, 1.0]) * sgn, rb)
                dirs = [normalize(rot_axis_angle(np.array([0, 0, 1.0]), np.deg2rad(a)) @ np.array([0, 1.0, 0]))
                        for a in (-90, -65, -40, -20, 0, 20, 40, 65, 90)]
                cands.append((pA, pB, nA, nB, dirs))
        name = "drawer"
    else:                          # knob
        rk = rng.uniform(0.012, 0.018)
        K = np.array([0, -0.003 - rk - 0.014, zo])
        prims.append(Prim("sphere", OBJ, metal, spec=0.9, shin=80, c=K, r=rk))
        prims.append(Prim("capsule", OBJ, metal, spec=0.9, shin=80, a=K, b=np.array([0, -0.002, zo]), r=0.005))
        for ax in (np.array([0, 0, 1.0]), np.array([1.0, 0, 0])):
            for sgn in (1, -1):
                pA, pB, nA, nB = _pair(K, ax * sgn, rk)
                side = np.cross(ax, np.array([0, 1.0, 0]))
                dirs = [normalize(np.cos(np.deg2rad(a)) * np.array([0, 1.0, 0]) + np.sin(np.deg2rad(a)) * side)
                        for a in (-80, -50, -25, 0, 25, 50, 80)]
                cands.append((pA, pB, nA, nB, dirs))
        name = "drawer"
    return ObjectModel("drawer", name, front_name, prims, cands, True, ("pull",), fixed_prims=fixed,
                       pull_axis=np.array([0, -1.0, 0]), max_travel=0.75 * dd)
