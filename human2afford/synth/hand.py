"""A capsule hand on the 21-joint MediaPipe skeleton, posed by per-finger planar IK.

Hand-local frame (metres), written for a RIGHT hand: origin at the wrist (joint 0), +X towards the
thumb (radial), +Y along the fingers (distal), +Z out of the palm (palmar: the side the fingers
curl towards). The palm joints 0, 5, 9, 13, 17 lie (nearly) in the plane Z = 0, so the
conventions' palm normal `cross(j5 - j0, j17 - j0)` is +Z. A LEFT hand is the mirror image
(X -> -X); its conventions' normal (the negated cross product) is again +Z.

Each finger is a planar 3-bone chain (DIP/IP flexion coupled to PIP/MCP flexion). The two fingers
of the grasp pair reach given tip targets by inverse kinematics; the others hold fixed postures.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rigid import unit

CHAIN = {"thumb": (1, 2, 3, 4), "index": (5, 6, 7, 8), "middle": (9, 10, 11, 12),
         "ring": (13, 14, 15, 16), "pinky": (17, 18, 19, 20)}
PAIRS = {"thumb-index": ("thumb", "index"), "thumb-middle": ("thumb", "middle"),
         "index-middle": ("index", "middle")}
TIP = {f: c[3] for f, c in CHAIN.items()}

# Unit-scale anatomy (adult hand, metres): base joints, rest splay (deg towards +X), bone lengths.
BASE = {"thumb": (0.022, 0.025, 0.008), "index": (0.026, 0.090, 0.0),
        "middle": (0.006, 0.094, -0.003), "ring": (-0.013, 0.088, -0.002),
        "pinky": (-0.030, 0.077, 0.0)}
SPLAY = {"index": 6.0, "middle": 0.0, "ring": -6.0, "pinky": -14.0}
LENGTHS = {"thumb": (0.040, 0.031, 0.027), "index": (0.040, 0.024, 0.021),
           "middle": (0.045, 0.028, 0.022), "ring": (0.042, 0.027, 0.021),
           "pinky": (0.033, 0.020, 0.019)}
COUPLING = {"thumb": 0.8, "index": 0.7, "middle": 0.7, "ring": 0.7, "pinky": 0.7}
RADIUS_FACTOR = {"thumb": 1.0, "index": 1.0, "middle": 1.0, "ring": 0.95, "pinky": 0.88}
# The thumb bends towards the palm centre / index base (its chain bulges radially outwards).
THUMB_BEND = unit(np.array([-1.0, 0.3, 0.5]))
# Fixed postures (abduction offset deg, MCP flexion deg, PIP flexion deg).
POSTURES = {"curled": (0.0, 72.0, 100.0), "half": (0.0, 40.0, 55.0), "raised": (0.0, -22.0, 8.0)}
THUMB_AWAY = (unit(np.array([0.85, 0.45, -0.25])), -10.0, 15.0)  # plane dir, theta1, theta2
PALM_BONES = ((0, 5), (0, 9), (0, 13), (0, 17), (5, 9), (9, 13), (13, 17), (1, 5), (0, 1), (2, 5))
# Where each pair's grasp centre sits (unit scale, right hand) and its closing direction a->b.
PAIR_TARGETS = {"thumb-index": ((0.032, 0.098, 0.055), (-0.15, 1.0, 0.0)),
                "thumb-middle": ((0.020, 0.102, 0.058), (-0.30, 1.0, 0.0)),
                "index-middle": ((0.016, 0.150, 0.040), (-1.0, 0.0, 0.0))}


def _chain_vec(lengths, k: float, theta2: float) -> complex:
    """End of a planar chain with theta1 = 0, as a complex number (real: along e, imag: along b)."""
    l1, l2, l3 = lengths
    return l1 + l2 * np.exp(1j * theta2) + l3 * np.exp(1j * (1 + k) * theta2)


def _solve_chain(lengths, k: float, rho: float, max_t2: float) -> float | None:
    """theta2 in [0, max_t2] radians with |chain end| = rho (bisection), None if unreachable."""
    if not abs(_chain_vec(lengths, k, max_t2)) <= rho <= sum(lengths):
        return None
    lo, hi = 0.0, max_t2
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if abs(_chain_vec(lengths, k, mid)) > rho else (lo, mid)
    return 0.5 * (lo + hi)


def _chain_joints(base, e, b, lengths, k, theta1, theta2) -> np.ndarray:
    """(3, 3) joint positions (after the base) of a planar chain in plane (e, b)."""
    angles = np.cumsum([theta1, theta2, k * theta2])
    steps = np.asarray(lengths)[:, None] * (np.cos(angles)[:, None] * e + np.sin(angles)[:, None] * b)
    return np.asarray(base) + np.cumsum(steps, axis=0)


@dataclass(frozen=True)
class HandModel:
    """A right- or left-hand of a given size. `scale` multiplies the unit anatomy; `radius` is the
    thumb/index/middle capsule radius (metres), `palm_radius` the palm capsules' radius."""
    side: str
    scale: float
    radius: float
    palm_radius: float

    def base(self, finger: str) -> np.ndarray:
        return self.scale * np.asarray(BASE[finger])

    def lengths(self, finger: str) -> np.ndarray:
        return self.scale * np.asarray(LENGTHS[finger])

    def finger_fk(self, finger: str, abduct_deg: float, t1_deg: float, t2_deg: float) -> np.ndarray:
        """(3, 3) joints after the MCP of index/middle/ring/pinky (right-hand coordinates)."""
        phi = np.radians(SPLAY[finger] + abduct_deg)
        e = np.array([np.sin(phi), np.cos(phi), 0.0])
        return _chain_joints(self.base(finger), e, np.array([0, 0, 1.0]), self.lengths(finger),
                             COUPLING[finger], np.radians(t1_deg), np.radians(t2_deg))

    def finger_ik(self, finger: str, target: np.ndarray) -> np.ndarray | None:
        """(3, 3) joints reaching `target` (3,) with the tip, or None (unreachable / limits)."""
        rel = target - self.base(finger)
        phi = np.arctan2(rel[0], rel[1])
        if abs(np.degrees(phi) - SPLAY[finger]) > 25:
            return None
        e = np.array([np.sin(phi), np.cos(phi), 0.0])
        t2 = _solve_chain(self.lengths(finger), COUPLING[finger], np.linalg.norm(rel),
                          np.radians(105))
        if t2 is None:
            return None
        beta = np.arctan2(rel[2], rel @ e)
        t1 = beta - np.angle(_chain_vec(self.lengths(finger), COUPLING[finger], t2))
        if not np.radians(-30) <= t1 <= np.radians(100):
            return None
        return _chain_joints(self.base(finger), e, np.array([0, 0, 1.0]), self.lengths(finger),
                             COUPLING[finger], t1, t2)

    def thumb_ik(self, target: np.ndarray) -> np.ndarray | None:
        """(3, 3) thumb joints MCP, IP, TIP reaching `target` (3,), or None."""
        rel = target - self.base("thumb")
        e = unit(rel)
        b = unit(THUMB_BEND - (THUMB_BEND @ e) * e)
        k = COUPLING["thumb"]
        t2 = _solve_chain(self.lengths("thumb"), k, np.linalg.norm(rel), np.radians(95))
        if t2 is None:
            return None
        t1 = -np.angle(_chain_vec(self.lengths("thumb"), k, t2))
        return _chain_joints(self.base("thumb"), e, b, self.lengths("thumb"), k, t1, t2)

    def thumb_away(self) -> np.ndarray:
        """(3, 3) thumb joints held radially away from the palm (index-middle grasps)."""
        e, t1, t2 = THUMB_AWAY
        b = unit(THUMB_BEND - (THUMB_BEND @ e) * e)
        return _chain_joints(self.base("thumb"), e, b, self.lengths("thumb"), COUPLING["thumb"],
                             np.radians(t1), np.radians(t2))

    def pose(self, pair: str, tips: tuple[np.ndarray, np.ndarray], posture: str) -> np.ndarray | None:
        """(21, 3) hand-local joints (mirrored for a left hand) with the pair's tips at `tips`
        (given in RIGHT-hand coordinates), the other fingers in `posture`; None if unreachable."""
        J = np.zeros((21, 3))
        for finger, chain in CHAIN.items():
            J[chain[0]] = self.base(finger)
        fa, fb = PAIRS[pair]
        for finger, tip in ((fa, tips[0]), (fb, tips[1])):
            joints = self.thumb_ik(tip) if finger == "thumb" else self.finger_ik(finger, tip)
            if joints is None:
                return None
            J[list(CHAIN[finger][1:])] = joints
        for finger in CHAIN:
            if finger in (fa, fb):
                continue
            if finger == "thumb":
                J[[2, 3, 4]] = self.thumb_away()
            else:
                state = posture if finger in ("index", "middle") else "curled"
                J[list(CHAIN[finger][1:])] = self.finger_fk(finger, *POSTURES[state])
        if self.side == "left":
            J[:, 0] *= -1
        return J

    def bone_radii(self) -> list[tuple[int, int, float]]:
        """(joint a, joint b, radius metres) of every hand capsule (fingers then palm)."""
        bones = [(c[i], c[i + 1], self.radius * RADIUS_FACTOR[f])
                 for f, c in CHAIN.items() for i in range(3)]
        return bones + [(a, b, self.palm_radius * (0.8 if (a, b) == (2, 5) else 1.0))
                        for a, b in PALM_BONES]

    def forearm_dir(self, flex_deg: float, dev_deg: float) -> np.ndarray:
        """(3,) hand-local unit direction from the wrist to the elbow: along -Y, tilted palmar by
        the wrist extension `flex_deg` and sideways by the deviation `dev_deg`."""
        f, d = np.radians(flex_deg), np.radians(dev_deg)
        v = np.array([np.sin(d) * np.cos(f), -np.cos(d) * np.cos(f), np.sin(f)])
        if self.side == "left":
            v[0] *= -1
        return v


def pair_frame_local(model: HandModel, pair: str, rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Right-hand-local grasp centre g (3,) and closing direction y (3,) for `pair`, jittered."""
    g, y = PAIR_TARGETS[pair]
    g = model.scale * (np.asarray(g) + rng.uniform(-0.004, 0.004, 3))
    y = unit(np.asarray(y) + np.array([*rng.uniform(-0.1, 0.1, 2), 0.0]))
    return g, y


def mirror(v: np.ndarray, side: str) -> np.ndarray:
    """Right-hand-local vector(s) (..., 3) -> the given side's local coordinates."""
    return v * np.array([-1.0, 1.0, 1.0]) if side == "left" else v
