"""What the two keyframes algorithms share: the thumb/index/middle tips and the key joints of the
hand's shape, joints smoothed over time, runs of consecutive frames, rest limits raised to the
joints' noise floor, and the frames the pre-contact search looks at."""
from __future__ import annotations

import numpy as np

from human2afford.config import KeyframesConfig
from human2afford.geometry import TIPS
from schemas import ClipRecord
from stages.common import Hand

TIP_IDS = tuple(TIPS.values())
SHAPE_JOINTS = (0, 4, 8, 12, 5, 17)


def runs_of(frames: list[int]) -> list[list[int]]:
    """Split sorted frame indices into runs of consecutive frames."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][-1] + 1:
            runs[-1].append(f)
        else:
            runs.append([f])
    return runs


def smooth(hands: dict[int, Hand], window: int) -> dict[int, Hand]:
    """Joints averaged over a centred window of ``window`` consecutive frames (runs only)."""
    if window <= 1:
        return hands
    half = window // 2
    out = {}
    for f, h in hands.items():
        near = [hands[g] for g in range(f - half, f + half + 1) if g in hands]
        out[f] = Hand(f, h.side, np.mean([n.joints_cam for n in near], axis=0),
                      np.mean([n.joints_uv for n in near], axis=0))
    return out


def noise_raised_limits(limits: tuple[float, float], changes: list[tuple[float, float]], factor: float,
                        min_changes: int) -> tuple[float, float]:
    """The rest ``limits``, each raised to ``factor`` times the joints' own noise floor when that is
    larger: the 10th percentile of the matching entry of the frame-to-frame ``changes`` (joints,
    annotated or estimated, are never quite still; a hand is still in at least a tenth of a clip).
    With fewer than ``min_changes`` changes, the limits as they are."""
    if len(changes) < min_changes:
        return limits
    first, second = limits
    return (max(first, factor * float(np.percentile([c[0] for c in changes], 10))),
            max(second, factor * float(np.percentile([c[1] for c in changes], 10))))


def earliest_frame(record: ClipRecord, c: int, max_gap_s: float) -> int:
    """The earliest frame that may be the pre-contact frame of a contact at ``c``."""
    return max(0, c - int(round(max_gap_s * record.fps)))


def pre_contact_candidates(record: ClipRecord, c: int, config: KeyframesConfig) -> range:
    """The frames that may be I_p for a contact at ``c``, latest first: from ``min_gap_frames``
    before it back to ``max_gap_s`` before it."""
    return range(c - config.min_gap_frames, earliest_frame(record, c, config.max_gap_s) - 1, -1)
