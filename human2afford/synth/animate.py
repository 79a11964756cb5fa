"""Clip timing and motion: approach -> close -> hold -> lift, plus optional handheld camera jitter.

Frames (0-based), with A = approach, C = close, H = hold, L = lift frame counts:
  [0, A)            approach: fingers open (tau = 0); the hand travels from its start pose to a
                    pre-grasp pose backed off along the approach axis, then slides in; it comes to
                    rest at the grasp placement in frame A - 1.
  [A, A + C)        close: only the fingers move, tau = (k + 1) / (C + 1) for k = 0..C-1.
  [A + C, A + C + H) hold: tau = 1, tips on the surface, nothing moves. contact_frame = A + C.
  [A + C + H, T)    lift: hand and object translate together along the lift direction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rigid import rotvec, slerp


@dataclass(frozen=True)
class Timeline:
    """Frame counts of the four phases (see module doc)."""
    approach: int
    close: int
    hold: int
    lift: int

    @property
    def frames(self) -> int:
        return self.approach + self.close + self.hold + self.lift

    @property
    def contact(self) -> int:
        """The first hold frame: the grasp has closed, the object has not moved yet."""
        return self.approach + self.close

    @property
    def lift_start(self) -> int:
        return self.contact + self.hold

    def tau(self, t: int) -> float:
        """Finger closure in [0, 1] at frame t."""
        if t < self.approach:
            return 0.0
        return min(1.0, (t - self.approach + 1) / (self.close + 1))

    def lift_progress(self, t: int) -> float:
        """Eased fraction in [0, 1] of the lift travel reached at frame t (0 before the lift)."""
        return smoothstep((t - self.lift_start + 1) / self.lift) if t >= self.lift_start else 0.0

    def phases(self) -> dict[str, list[int]]:
        """{phase: [first, last]} frame ranges."""
        a, c = self.approach, self.contact
        return {"approach": [0, a - 1], "close": [a, c - 1], "hold": [c, self.lift_start - 1],
                "lift": [self.lift_start, self.frames - 1]}


def sample_timeline(rng: np.random.Generator, frames: int | None = None) -> Timeline:
    """52-70 frames (C 6-10, H 4-7, L 10-15); with `frames` given (>= 34) the phases are scaled
    to the minimum so short test clips keep >= 14 approach frames."""
    if frames is not None:
        if frames < 34:
            raise ValueError("frames must be >= 34")
        return Timeline(frames - 20, 6, 4, 10)
    close, hold, lift = int(rng.integers(6, 11)), int(rng.integers(4, 8)), int(rng.integers(10, 16))
    total = int(rng.integers(52, 71))
    return Timeline(total - close - hold - lift, close, hold, lift)


def smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x)


def hand_track(tl: Timeline, start: tuple[np.ndarray, np.ndarray], pre: np.ndarray,
               final: tuple[np.ndarray, np.ndarray], lift: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame hand placement: rotations (T, 3, 3) and positions (T, 3) of the grasp anchor.

    `start` and `final` are (R, p) placements, `pre` (3,) the pre-grasp position (final
    orientation), `lift` (3,) the full lift displacement. The first 65 % of the approach goes
    start -> pre while turning, the rest slides pre -> final."""
    R0, p0 = start
    R1, p1 = final
    split = max(1, round(0.65 * (tl.approach - 1)))
    Rs, ps = [], []
    for t in range(tl.frames):
        if t <= split:
            s = smoothstep(t / split)
            Rs.append(slerp(R0, R1, s))
            ps.append(p0 + s * (pre - p0))
        elif t < tl.approach:
            s = smoothstep((t - split) / (tl.approach - 1 - split))
            Rs.append(R1)
            ps.append(pre + s * (p1 - pre))
        else:
            Rs.append(R1)
            ps.append(p1 + tl.lift_progress(t) * lift)
    return np.stack(Rs), np.stack(ps)


def camera_jitter(rng: np.random.Generator, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Smooth handheld wobble: (T, 3, 3) rotations (|angle| < 0.35 deg) and (T, 3) translations
    (|t| < 1.75 mm), both expressed in the nominal camera frame."""
    t = np.arange(frames)[:, None, None] / 30.0
    freq = rng.uniform(0.4, 2.0, (1, 6, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, 6, 3))
    amp = rng.uniform(0.3, 1.0, (1, 6, 3))
    wave = (amp * np.sin(2 * np.pi * freq * t + phase)).sum(axis=2) / amp.sum(axis=2)  # |.| <= 1
    rot = np.radians(0.2) * wave[:, :3]
    trans = 0.001 * wave[:, 3:]
    return np.stack([rotvec(r) for r in rot]), trans
