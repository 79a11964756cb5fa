"""Key frames: the contact frame I_c (the grasp closes) and the pre-contact frame I_p.

Annotated path (``sidecar``): given hand joints and sensor depth. I_c is the frame in which the grasp
closes: at least two of the thumb/index/middle tips are on the object's surface, and the hand has
come to rest against it: within each spell of touching frames, the first frame of the longest run
of frames in which the hand's shape does not change (distances between joints, so camera motion
does not matter; the approach ends and the closing fingers change shape, the hold does not). A tip is on the surface when non-hand depth points lie
within ``finger_radius + touch_tol`` of it, or when it is hidden behind a surface at most
``occluded_max_m`` in front of it (the far finger of a side grasp touches a face the camera cannot
see). I_p is the latest earlier frame, at most ``max_gap_s`` before, in which the hand leaves a disc
of ``contact_region_m`` around the touching tips free.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from human2afford.config import KeyframesConfig, digest
from human2afford.geometry import TIPS, backproject, disc_mask, hand_mask, project
from human2afford.media import encode_rgb
from schemas import ClipRecord, KeyframeRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import Hand, Intrinsics, hands_by_frame, intrinsics, iter_depth_frames, read_rgb_frames

REGISTRY = Registry("keyframes")
TIP_IDS = tuple(TIPS.values())
SHAPE_JOINTS = (0, 4, 8, 12, 5, 17)


def tip_touches(tip: np.ndarray, depth: np.ndarray, not_hand: np.ndarray, k: Intrinsics,
                radius_m: float, tol_m: float, occluded_max_m: float) -> bool:
    """Whether a fingertip (3,) metres is on a surface seen in ``depth`` (H, W) metres."""
    u, v = project(tip, *k.as_tuple())
    h, w = depth.shape
    if not (0 <= u < w and 0 <= v < h) or tip[2] <= 0:
        return False
    win = int(np.ceil(k.fx * (radius_m + tol_m + 0.01) / tip[2]))
    u0, u1 = max(0, int(u) - win), min(w, int(u) + win + 1)
    v0, v1 = max(0, int(v) - win), min(h, int(v) + win + 1)
    patch = depth[v0:v1, u0:u1]
    valid = (patch > 0) & not_hand[v0:v1, u0:u1]
    if not valid.any():
        return False
    vv, uu = np.nonzero(valid)
    z = patch[vv, uu]
    pts = backproject(uu + u0, vv + v0, z, *k.as_tuple())
    if np.min(np.linalg.norm(pts - tip, axis=1)) <= radius_m + tol_m:
        return True
    # hidden: a surface right in front of the tip along its line of sight
    near = np.hypot(uu + u0 - u, vv + v0 - v) <= max(2.0, k.fx * radius_m / tip[2])
    if not near.any():
        return False
    front = float(np.median(z[near]))
    return radius_m < tip[2] - front <= occluded_max_m


def shape_change(a: Hand, b: Hand) -> float:
    """Largest change (metres) of the distances among key joints between two frames: zero when the
    hand keeps its shape, whatever the camera does."""
    def dists(h: Hand) -> np.ndarray:
        j = h.joints_cam[list(SHAPE_JOINTS)]
        return np.linalg.norm(j[:, None] - j[None], axis=-1)
    return float(np.max(np.abs(dists(a) - dists(b))))


@dataclass
class FrameState:
    touching: tuple[bool, bool, bool]  # thumb, index, middle

    @property
    def contact(self) -> bool:
        return sum(self.touching) >= 2


@REGISTRY.register("sidecar")
class SidecarKeyframes(Backend):
    """Contact events from given hand joints and sensor depth."""

    config: KeyframesConfig

    def unsupported(self, record: ClipRecord) -> str | None:
        if not record.hands:
            return "needs sidecar hands (the pixel-only path is not available yet)"
        if record.depth_uri is None:
            return "needs sidecar depth"
        return None

    def process(self, record: ClipRecord) -> list[KeyframeRecord]:
        k = intrinsics(record)
        events = []
        for side in sorted({a.side for a in record.hands}):
            hands = hands_by_frame(record, side)
            states = self._frame_states(record, hands, k)
            events += [(side, c) for c in self._contact_frames(hands, states)]
        if not events:
            raise Reject("no contact: no frame where two of the thumb/index/middle tips touch the "
                         "object with the hand at rest")
        out = []
        for index, (side, c) in enumerate(sorted(events, key=lambda e: e[1])):
            hands = hands_by_frame(record, side)
            p = self._pre_contact_frame(record, hands, c, k)
            frames = read_rgb_frames(self.context, record, [p, c])
            out.append(KeyframeRecord(
                **record.model_dump(),
                event_id=digest({"clip": record.clip_id, "side": side, "p": p, "c": c}),
                event_index=index, hand_side=side, pre_contact_frame=p, contact_frame=c,
                rgb_p=encode_rgb(frames[p]), rgb_c=encode_rgb(frames[c]), keyframe_source=self.name))
        return out

    def _frame_states(self, record: ClipRecord, hands: dict[int, Hand], k: Intrinsics) -> dict[int, FrameState]:
        cfg = self.config
        states = {}
        for f, depth in iter_depth_frames(self.context, record, sorted(hands)):
            hand = hands[f]
            not_hand = ~hand_mask(hand.joints_uv, hand.joints_cam, depth.shape, k.fx, cfg.finger_radius_m, margin_px=2)
            states[f] = FrameState(tuple(
                tip_touches(hand.joints_cam[t], depth, not_hand, k, cfg.finger_radius_m, cfg.touch_tol_m,
                            cfg.occluded_max_m) for t in TIP_IDS))
        return states

    def _contact_frames(self, hands: dict[int, Hand], states: dict[int, FrameState]) -> list[int]:
        """One contact frame per touching spell: the first frame of the spell's longest run of
        frames in which the hand keeps its shape (the grasp has closed and holds)."""
        events = []
        for spell in _runs([f for f in sorted(states) if states[f].contact]):
            resting = [f for f in spell if f + 1 in hands and shape_change(hands[f], hands[f + 1]) <= self.config.rest_speed_m]
            runs = _runs(resting)
            if runs:
                events.append(max(runs, key=len)[0])  # max keeps the first of equally long runs
        return events

    def _pre_contact_frame(self, record: ClipRecord, hands: dict[int, Hand], c: int, k: Intrinsics) -> int:
        cfg = self.config
        hand_c = hands[c]
        tips = hand_c.joints_cam[list(TIP_IDS)]
        centre = tips.mean(axis=0)
        radius_px = k.fx * cfg.contact_region_m / max(centre[2], 0.05)
        shape = (record.height, record.width)
        region = disc_mask(shape, project(centre, *k.as_tuple()), radius_px)
        earliest = max(0, c - int(round(cfg.max_gap_s * record.fps)))
        for p in range(c - cfg.min_gap_frames, earliest - 1, -1):
            hand = hands.get(p)
            if hand is None:
                return p  # no hand annotated in this frame: nothing in view occludes the object
            silhouette = hand_mask(hand.joints_uv, hand.joints_cam, shape, k.fx, cfg.finger_radius_m, cfg.hand_margin_px)
            if not (silhouette & region).any():
                return p
        raise Reject(f"no pre-contact frame within {cfg.max_gap_s:g} s of contact (frame {c})")


def _runs(frames: list[int]) -> list[list[int]]:
    """Split sorted frame indices into runs of consecutive frames."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][-1] + 1:
            runs[-1].append(f)
        else:
            runs.append([f])
    return runs


class KeyframesStage(Stage):
    name = "keyframes"
    config_model = KeyframesConfig
    input_model = ClipRecord
    output_model = KeyframeRecord
    registry = REGISTRY
