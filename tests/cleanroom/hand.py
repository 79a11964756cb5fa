"""A kinematic capsule hand with 21 keypoints in MediaPipe order.

Local hand frame (right-handed, metres):  X = forward (wrist -> middle-finger knuckle),
Y = radial (towards the thumb of a RIGHT hand), Z = dorsal (back of the hand).  The palm faces -Z
and the fingers curl towards -Z.  With the knuckles laid out as below, for a right hand
cross(j5 - j0, j17 - j0) points along -Z (out of the palm).  A left hand is the mirror image
(Y -> -Y in the local frame) posed with a proper rotation, so that the conventions' formula with
the negation, -cross(j5 - j0, j17 - j0), again gives the palm side.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from .geometry import normalize

D2R = np.pi / 180.0

FINGERS = ("index", "middle", "ring", "pinky")
FINGER_JOINTS = {"thumb": (1, 2, 3, 4), "index": (5, 6, 7, 8), "middle": (9, 10, 11, 12),
                 "ring": (13, 14, 15, 16), "pinky": (17, 18, 19, 20)}
TIP = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}

MCP = {"index": (0.094, 0.024, -0.003), "middle": (0.097, 0.003, 0.0),
       "ring": (0.090, -0.016, -0.002), "pinky": (0.080, -0.034, -0.006)}
BONES = {"index": (0.041, 0.024, 0.020), "middle": (0.045, 0.028, 0.021),
         "ring": (0.042, 0.027, 0.021), "pinky": (0.033, 0.019, 0.019)}
SPLAY = {"index": 7.0, "middle": 0.0, "ring": -7.0, "pinky": -15.0}
RSCALE = {"index": 1.0, "middle": 1.03, "ring": 0.96, "pinky": 0.85}
FRAD = (0.0095, 0.0086, 0.0078)
THUMB_CMC = (0.027, 0.021, -0.014)
THUMB_BONES = (0.043, 0.031, 0.027)
THUMB_RAD = (0.0128, 0.0108, 0.0098)
THUMB_CURL = normalize(np.array([0.35, -0.8, -0.45]))

def curl_pose(k, spread=0.0):
    """A non-grasping finger at curl level k in [0, 1] (0 straight, 1 fist)."""
    return np.array([spread, 8 + 75 * k, 10 + 85 * k, 5 + 45 * k])


class HandShape:
    def __init__(self, scale=1.0, side="right"):
        self.s = float(scale)
        self.side = side
        self.mirror = np.array([1.0, -1.0, 1.0]) if side == "left" else np.ones(3)


def _finger_chain(base, bones, spread_deg, flex_deg):
    sp = spread_deg * D2R
    u = np.array([np.cos(sp), np.sin(sp), 0.0])
    zdir = np.array([0.0, 0.0, -1.0])
    pts = [np.asarray(base, float)]
    phi = 0.0
    for L, f in zip(bones, flex_deg):
        phi += f * D2R
        d = np.cos(phi) * u + np.sin(phi) * zdir
        pts.append(pts[-1] + L * d)
    return pts


def _thumb_chain(s, prm):
    a, b, p1, p2 = prm * D2R
    d1 = np.array([np.cos(a) * np.cos(b), np.cos(a) * np.sin(b), -np.sin(a)])
    q = THUMB_CURL - (THUMB_CURL @ d1) * d1
    q = q / np.linalg.norm(q)
    base = np.asarray(THUMB_CMC) * s
    L = np.asarray(THUMB_BONES) * s
    j2 = base + L[0] * d1
    d2 = np.cos(p1) * d1 + np.sin(p1) * q
    j3 = j2 + L[1] * d2
    d3 = np.cos(p1 + p2) * d1 + np.sin(p1 + p2) * q
    j4 = j3 + L[2] * d3
    return [base, j2, j3, j4]


def local_joints(shape: HandShape, pose: dict):
    """21 x 3 joints in the local hand frame (already mirrored for a left hand).

    pose: {"thumb": [alpha, beta, phi1, phi2], "index"/"middle"/"ring"/"pinky": [spread, f1, f2, f3]}
    """
    s = shape.s
    J = np.zeros((21, 3))
    J[1:5] = _thumb_chain(s, np.asarray(pose["thumb"], float))
    for f in FINGERS:
        prm = np.asarray(pose[f], float)
        pts = _finger_chain(np.asarray(MCP[f]) * s, np.asarray(BONES[f]) * s, SPLAY[f] + prm[0], prm[1:])
        J[list(FINGER_JOINTS[f])] = pts
    return J * shape.mirror


def capsules(shape: HandShape, J):
    """Render / collision capsules of the hand from local or posed joints.

    Returns a list of (a, b, r, part) with part in {"palm", "thumb", finger names}.  The palm
    capsules use points interpolated between the wrist and the knuckles so they follow the pose.
    """
    s = shape.s
    out = []
    j0 = J[0]
    for f, (wfrac, rr) in {"index": (0.16, 0.0122), "middle": (0.13, 0.0125),
                           "ring": (0.13, 0.0120), "pinky": (0.2, 0.0108)}.items():
        m = J[FINGER_JOINTS[f][0]]
        out.append((j0 + (m - j0) * wfrac, m, rr * s, "palm"))
    out.append((J[5], J[17], 0.0108 * s, "palm"))
    out.append((j0 + (J[5] - j0) * 0.12, J[2], 0.0135 * s, "palm"))      # thenar
    wr = (J[5] - J[17])
    out.append((j0 + 0.35 * wr, j0 - 0.25 * wr, 0.0165 * s, "palm"))      # carpal block
    t = FINGER_JOINTS["thumb"]
    for i in range(3):
        out.append((J[t[i]], J[t[i + 1]], THUMB_RAD[i] * s, "thumb"))
    for f in FINGERS:
        jj = FINGER_JOINTS[f]
        for i in range(3):
            out.append((J[jj[i]], J[jj[i + 1]], FRAD[i] * RSCALE[f] * s, f))
    return out


# index of each digit's distal capsule in the list returned by capsules()
CAPSULE_DISTAL = {"thumb": 9, "index": 12, "middle": 15, "ring": 18, "pinky": 21}


def palm_normal(J, side):
    n = np.cross(J[5] - J[0], J[17] - J[0])
    n = n / np.linalg.norm(n)
    return -n if side == "left" else n


def gripper_frame(J, side, pair):
    """R_cam_from_gripper (columns x, y, z) and origin per the conventions, from joints."""
    a, b = {"thumb-index": (4, 8), "thumb-middle": (4, 12), "index-middle": (8, 12)}[pair]
    y = J[b] - J[a]
    y = y / np.linalg.norm(y)
    n = palm_normal(J, side)
    z = n - (n @ y) * y
    z = z / np.linalg.norm(z)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1), 0.5 * (J[a] + J[b])


def design_pinch_table(finger, n=41):
    """Solve the pinch family for (thumb, finger): for apertures from 12.5 cm down to 0.6 cm the
    thumb and finger angles such that the two tips are that far apart, both distal segments point
    towards each other (at most ~57 deg off the closing line), joint angles stay natural and the
    pinch point sits about 5 cm in front of the palm.  Rows: [aperture, thumb(4), finger(4)].

    The result is stored in _pinch_table.py (regenerate with `python -m tests.cleanroom.hand`)
    so that clips do not depend on the optimiser's last bits.
    """
    As = np.linspace(0.125, 0.006, n)
    x = np.array([20, 60, 5, 20, 3, 0, 40, 25.0])
    lo = [0, 0, -20, -20, -10, -15, 0, 0]
    hi = [80, 90, 60, 80, 15, 80, 100, 80]
    rows = []

    def chains(x):
        th = _thumb_chain(1.0, x[:4])
        fp = _finger_chain(np.asarray(MCP[finger]), np.asarray(BONES[finger]), SPLAY[finger] + x[4], x[5:8])
        return th, fp

    for A in As:
        prev = x.copy()

        def res(x, A=A, prev=prev):
            th, fp = chains(x)
            a, b = th[-1], fp[-1]
            y = (b - a) / np.linalg.norm(b - a)
            dt = normalize(th[3] - th[2])
            di = normalize(fp[3] - fp[2])
            mid = (a + b) / 2
            r = [(np.linalg.norm(b - a) - A) * 1000,
                 20 * max(0, 0.55 - dt @ y), 20 * max(0, 0.55 + di @ y),
                 0.1 * (x[7] - 0.7 * x[6]), 0.03 * (x[6] - 1.0 * x[5] - 15), 0.02 * x[4],
                 0.02 * (x[3] - 1.2 * x[2] - 10), 0.3 * (mid[2] * 100 + 5.0),
                 0.04 * (x[1] - 45), 0.04 * (x[0] - 35)]
            r += list(0.15 * (x - prev))
            return np.array(r)
        x = least_squares(res, x, bounds=(lo, hi)).x
        rows.append([A] + list(x))
    return np.round(np.array(rows), 3)


def _table(finger):
    from ._pinch_table import PINCH
    return np.asarray(PINCH[finger], dtype=np.float64)


def pinch_params(finger, c):
    """(thumb params, finger params) at closure c in [0, 1] (0: widest, 1: shut)."""
    tb = _table(finger)
    x = np.clip(c, 0, 1) * (len(tb) - 1)
    i = min(int(np.floor(x)), len(tb) - 2)
    w = x - i
    row = tb[i] * (1 - w) + tb[i + 1] * w
    return row[1:5], row[5:9]


def pinch_pose(finger, c, others):
    """Pose along the pinch family for pair (thumb, finger) at closure c.

    others: poses ([spread, f1, f2, f3]) of the non-pair fingers.
    """
    th, fp = pinch_params(finger, c)
    pose = {"thumb": th}
    for f in FINGERS:
        pose[f] = fp.copy() if f == finger else np.asarray(others[f], float)
    return pose


_APC = {}


def _tip_gap(finger, c):
    """Thumb-tip to finger-tip distance of the unit-size hand at closure c (others irrelevant)."""
    th, fp = pinch_params(finger, c)
    a = _thumb_chain(1.0, th)[-1]
    b = _finger_chain(np.asarray(MCP[finger]), np.asarray(BONES[finger]), SPLAY[finger] + fp[0], fp[1:])[-1]
    return float(np.linalg.norm(a - b))


def aperture_curve(finger, n=401):
    """closure grid and the tip-to-tip distance along the pinch family (unit hand size)."""
    if finger not in _APC:
        cs = np.linspace(0, 1, n)
        ap = np.array([_tip_gap(finger, c) for c in cs])
        _APC[finger] = (cs, ap)
    return _APC[finger]


def closure_for_aperture(shape, finger, others, width):
    """Closure at which the pair's tips are `width` apart (the hand scales linearly with s)."""
    cs, ap = aperture_curve(finger)
    w = width / shape.s
    apm = np.minimum.accumulate(ap)
    if w >= apm[0]:
        return 0.0
    if w <= apm[-1]:
        return 1.0
    c = float(np.interp(-w, -apm, cs))
    # two secant refinements on the true curve
    c0, c1 = max(c - 1e-3, 0.0), min(c + 1e-3, 1.0)
    f0, f1 = _tip_gap(finger, c0) - w, _tip_gap(finger, c1) - w
    for _ in range(3):
        if abs(f1 - f0) < 1e-12:
            break
        c2 = float(np.clip(c1 - f1 * (c1 - c0) / (f1 - f0), 0, 1))
        c0, f0, c1, f1 = c1, f1, c2, _tip_gap(finger, c2) - w
        if abs(f1) < 1e-7:
            break
    return c1


if __name__ == "__main__":
    tabs = {f: design_pinch_table(f).tolist() for f in ("index", "middle")}
    import os
    with open(os.path.join(os.path.dirname(__file__), "_pinch_table.py"), "w") as fh:
        fh.write('"""Generated by `python -m tests.cleanroom.hand` (design_pinch_table); do not edit."""\n')
        fh.write("PINCH = {\n")
        for f, rows in tabs.items():
            fh.write(f"    {f!r}: [\n")
            for r in rows:
                fh.write("        [" + ", ".join(f"{v:.3f}" for v in r) + "],\n")
            fh.write("    ],\n")
        fh.write("}\n")
