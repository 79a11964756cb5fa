"""Key frames: the contact frame I_c (the grasp closes) and the pre-contact frame I_p.

Annotated path (``sidecar``): given hand joints and sensor depth.

- The scene is remembered: each pixel keeps the farthest depth at which it was seen static and
  clear of the hand (``SceneMemory``), so the surface the fingers close on is known even when the
  hand hides it at contact.
- A tip touches when remembered scene lies within ``finger_radius + touch_tol`` of it across the
  image, at most that far behind it and at most ``occluded_max_m`` in front of it (the far finger
  of a side grasp is on a face the camera cannot see).
- I_c: within each spell of frames where two of thumb/index/middle touch, the first frame of the
  first run of ``rest_frames`` frames in which the hand neither changes shape (joint-to-joint
  distances) nor moves, preferring a run that follows the fingers closing. Several spells (and
  both hands) give several contact events.
- I_p: the latest earlier frame, at most ``max_gap_s`` before, in which the hand leaves the
  region around the touching tips free and nothing (an arm) stands in front of the remembered scene
  there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from human2afford.config import KeyframesConfig, digest
from human2afford.geometry import TIPS, disc_mask, hand_mask, project
from human2afford.media import encode_rgb
from schemas import ClipRecord, KeyframeRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import Hand, hand_silhouette, Intrinsics, hands_by_frame, intrinsics, iter_depth_frames, read_rgb_frames

REGISTRY = Registry("keyframes")
TIP_IDS = tuple(TIPS.values())
SHAPE_JOINTS = (0, 4, 8, 12, 5, 17)


def tip_touches(tip: np.ndarray, scene: np.ndarray, k: Intrinsics, radius_m: float, tol_m: float,
                occluded_max_m: float) -> bool:
    """Whether a fingertip (3,) metres is on a surface of ``scene`` (H, W) metres (0 = unknown).

    Touching: some scene point seen within ``radius_m + tol_m`` of the tip across the image lies at
    most that far behind the tip and at most ``occluded_max_m`` in front of it. In front covers
    the far finger of a side grasp, on a face that the camera cannot see: the object stands between
    it and the camera, or beside it when the face is turned away.
    """
    u, v = project(tip, *k.as_tuple())
    h, w = scene.shape
    if not (0 <= u < w and 0 <= v < h) or tip[2] <= 0:
        return False
    reach_m = radius_m + tol_m
    reach_px = max(1.5, k.fx * reach_m / tip[2])
    win = int(np.ceil(reach_px))
    u0, u1 = max(0, int(u) - win), min(w, int(u) + win + 2)
    v0, v1 = max(0, int(v) - win), min(h, int(v) + win + 2)
    patch = scene[v0:v1, u0:u1]
    vv, uu = np.mgrid[v0:v1, u0:u1]
    near = (patch > 0) & (np.hypot(uu - u, vv - v) <= reach_px)
    z = patch[near]
    return bool(np.any((z <= tip[2] + reach_m) & (z >= tip[2] - occluded_max_m)))


class SceneMemory:
    """The static scene behind the hand: (H, W) float32 metres, 0 = never seen.

    The touched surface usually lies under the hand at contact; before the hand arrived the camera
    saw it. Each pixel keeps the farthest depth at which it was seen outside the (widened) hand
    silhouette and unchanged since the previous frame: the arm and a hand that pass in front of the
    object are nearer than it, so they are never kept in its place.
    """

    def __init__(self, static_tol_m: float):
        self.static_tol_m = static_tol_m
        self.depth: np.ndarray | None = None
        self._previous: np.ndarray | None = None

    def update(self, depth: np.ndarray, covered: np.ndarray) -> np.ndarray:
        """Add one frame (H, W) metres with the hand's pixels ``covered`` (H, W) bool."""
        seen = (depth > 0) & ~covered
        if self.depth is None:
            self.depth = np.zeros(depth.shape, np.float32)
        else:
            seen &= np.abs(depth - self._previous) <= self.static_tol_m
        np.maximum(self.depth, np.where(seen, depth, 0), out=self.depth)
        self._previous = depth
        return self.depth


def shape_change(a: Hand, b: Hand) -> float:
    """Largest change (metres) of the distances among key joints between two frames: zero when the
    hand keeps its shape, whatever the camera does."""
    def dists(h: Hand) -> np.ndarray:
        j = h.joints_cam[list(SHAPE_JOINTS)]
        return np.linalg.norm(j[:, None] - j[None], axis=-1)
    return float(np.max(np.abs(dists(a) - dists(b))))


def tip_motion(a: Hand, b: Hand) -> float:
    """Largest fingertip displacement (metres) between two frames."""
    ids = list(TIP_IDS)
    return float(np.max(np.linalg.norm(a.joints_cam[ids] - b.joints_cam[ids], axis=1)))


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
        sides = sorted({a.side for a in record.hands})
        hands = {side: hands_by_frame(record, side) for side in sides}
        states = self._frame_states(record, hands, k)
        events = sorted(((c, side) for side in sides for c in self._contact_frames(hands[side], states[side])))
        if not events:
            raise Reject("no contact: no frame where two of the thumb/index/middle tips touch the "
                         "object with the hand at rest")
        regions = [self._contact_region(record, hands[side][c], states[side][c], k) for c, side in events]
        views = self._region_views(record, hands, k, [c for c, _ in events], regions)
        pre = [self._pre_contact_frame(record, hands[side], c, region, view, k)
               for (c, side), region, view in zip(events, regions, views)]
        frames = read_rgb_frames(self.context, record, sorted({f for (c, _), p in zip(events, pre) for f in (p, c)}))
        return [KeyframeRecord(
            **record.model_dump(),
            event_id=digest({"clip": record.clip_id, "side": side, "p": p, "c": c}),
            event_index=index, hand_side=side, pre_contact_frame=p, contact_frame=c,
            rgb_p=encode_rgb(frames[p]), rgb_c=encode_rgb(frames[c]), keyframe_source=self.name)
            for index, ((c, side), p) in enumerate(zip(events, pre))]

    def _frame_states(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], k: Intrinsics
                      ) -> dict[str, dict[int, FrameState]]:
        """Per side and annotated frame, which tips touch the remembered scene."""
        cfg = self.config
        memory = SceneMemory(cfg.static_tol_m)
        shape = (record.height, record.width)
        states: dict[str, dict[int, FrameState]] = {side: {} for side in hands}
        for f, depth in iter_depth_frames(self.context, record, range(record.num_frames)):
            scene = memory.update(depth, self._covered(hands, f, shape, k))
            for side, hand in ((side, by_frame[f]) for side, by_frame in hands.items() if f in by_frame):
                states[side][f] = FrameState(tuple(
                    tip_touches(hand.joints_cam[t], scene, k, cfg.finger_radius_m, cfg.touch_tol_m,
                                cfg.occluded_max_m) for t in TIP_IDS))
        return states

    def _contact_frames(self, hands: dict[int, Hand], states: dict[int, FrameState]) -> list[int]:
        """One contact frame per touching spell: the first frame of the first run of frames in which
        the hand neither changes shape nor moves. Runs of at least ``rest_frames`` that follow the
        fingers closing (a shape change since the spell began, or just before it: a hand pausing
        on its way in is not a grasp) come first, then any long enough, then any after closing,
        then the longest; with no resting frame at all, the frame where the hand moves least."""
        cfg = self.config
        events = []
        for spell in _runs([f for f in sorted(states) if states[f].contact]):
            steps = {f: (shape_change(hands[f], hands[f + 1]), tip_motion(hands[f], hands[f + 1]))
                     for f in range(spell[0] - cfg.rest_frames, spell[-1] + 1) if f in hands and f + 1 in hands}
            changing = {f for f, (shape, _) in steps.items() if shape > cfg.rest_speed_m}
            resting = [f for f in spell if f in steps and f not in changing and steps[f][1] <= cfg.rest_motion_m]
            runs = _runs(resting)
            if not runs:
                moving = [f for f in spell if f in steps]
                if moving:
                    events.append(min(moving, key=lambda f: steps[f][0] / cfg.rest_speed_m + steps[f][1] / cfg.rest_motion_m))
                continue
            long_enough = [r for r in runs if len(r) >= cfg.rest_frames]
            after_closing = [r for r in runs if any(f < r[0] for f in changing)]
            preferred = ([r for r in long_enough if r in after_closing] or long_enough or after_closing
                         or [max(runs, key=len)])
            events.append(preferred[0][0])
        return events

    def _contact_region(self, record: ClipRecord, hand_c: Hand, state: FrameState, k: Intrinsics) -> np.ndarray:
        """(H, W) bool: the capsule through the tips that touch at contact, ``contact_region_m`` wide."""
        touching = [t for t, on in zip(TIP_IDS, state.touching) if on]
        tips = hand_c.joints_cam[touching]
        radius_px = k.fx * self.config.contact_region_m / max(float(tips[:, 2].mean()), 0.05)
        return disc_mask((record.height, record.width), project(tips, *k.as_tuple()), radius_px)

    def _earliest(self, record: ClipRecord, c: int) -> int:
        return max(0, c - int(round(self.config.max_gap_s * record.fps)))

    def _region_views(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], k: Intrinsics,
                      contacts: list[int], regions: list[np.ndarray]) -> list[tuple[np.ndarray, dict[int, np.ndarray]]]:
        """One pass over the depth for all events: per event, the scene remembered at its contact
        frame over its region, (R,) metres, and each earlier frame's depth there, {frame: (R,)}.
        A second pass after ``_frame_states`` (replaying the same memory), because the regions are
        known only once the contacts are, and buffering whole frames until then would not stream."""
        memory = SceneMemory(self.config.static_tol_m)
        views: list[tuple[np.ndarray, dict[int, np.ndarray]]] = [(np.zeros(0), {}) for _ in contacts]
        for f, depth in iter_depth_frames(self.context, record, range(max(contacts) + 1)):
            memory.update(depth, self._covered(hands, f, depth.shape, k))
            for i, (c, region) in enumerate(zip(contacts, regions)):
                if self._earliest(record, c) <= f < c:
                    views[i][1][f] = depth[region]
                elif f == c:
                    views[i] = (memory.depth[region].copy(), views[i][1])
        return views

    def _pre_contact_frame(self, record: ClipRecord, hands: dict[int, Hand], c: int, region: np.ndarray,
                           view: tuple[np.ndarray, dict[int, np.ndarray]], k: Intrinsics) -> int:
        """The latest frame before ``c`` in which the contact ``region`` is in plain view: the hand
        leaves it free and nothing else (an arm) stands in front of the scene remembered there at
        ``c`` (``view``, from ``_region_views``)."""
        cfg = self.config
        scene, seen = view
        shape = (record.height, record.width)
        for p in range(c - cfg.min_gap_frames, self._earliest(record, c) - 1, -1):
            hand = hands.get(p)
            if hand is not None:
                silhouette = hand_mask(hand.joints_uv, hand.joints_cam, shape, k.fx, cfg.finger_radius_m,
                                       cfg.hand_margin_px)
                if (silhouette & region).any():
                    continue
            z = seen[p]
            in_front = (z > 0) & (scene > 0) & (z < scene - cfg.occluder_m)
            if in_front.mean() <= cfg.occluded_fraction_max:
                return p
        raise Reject(f"no pre-contact frame within {cfg.max_gap_s:g} s of contact (frame {c}) "
                     "with the contact region in view")

    def _covered(self, hands: dict[str, dict[int, Hand]], f: int, shape: tuple[int, int], k: Intrinsics) -> np.ndarray:
        """(H, W) bool: every annotated hand in frame ``f``, widened by ``hand_clearance_m``."""
        covered = np.zeros(shape, bool)
        for by_frame in hands.values():
            covered |= hand_silhouette(by_frame.get(f), shape, k.fx, self.config.finger_radius_m,
                                       self.config.hand_clearance_m)
        return covered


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
