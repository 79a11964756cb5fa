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
  distances) nor moves, preferring a run that follows the fingers closing. With noisy joints
  (tested over a window, on smoothed joints), a run that a few frames of shape change join to the
  next run is a pause of a slow closing, not the grasp. Several spells (and both hands) give
  several contact events.
- I_p: the latest earlier frame, at most ``max_gap_s`` before, in which the hand leaves the
  region around the touching tips free and nothing (an arm) stands in front of the remembered scene
  there.

Pixel path (``pixels``): no depth; the hands given by the sidecar or estimated per sampled frame
(``hand_model``, see ``h2a hands``).

- The joints are smoothed over ``smooth_frames`` sampled frames and the camera's motion
  (background homographies, frame to frame) is taken out; the hand is at rest when over the
  next ``rest_frames`` frames its fingertips stay within ``rest_motion_frac`` of the palm length
  and its 2-D shape within ``rest_shape_frac`` on average (each limit raised to ``noise_factor``
  times the joints' own noise floor when that is larger).
- I_c: the first frame of a run of ``rest_frames`` at rest that follows the fingers closing (the
  hand's 2-D shape changed by ``closing_frac`` since the hand last travelled).
- A grasp, not a brush: once the hand has moved ``verify_shift_frac`` palm lengths after I_c, some
  of the image patch around the tips (``grasp_follow_frac`` of the points that either moved with
  the hand or stayed) must have moved with it (a hand that stays at
  rest on the object to the end of the clip counts as a grasp).
- I_p: the latest earlier frame in which neither hand (with its forearm) covers the contact region
  around the tips, else (a hand that starts at the part) the smaller contact patch
  (``patch_frac``); the camera's motion between I_p and I_c, measured on the background, must stay
  within ``max_camera_rotation_deg`` and ``max_camera_shift_frac``.
- A slot for a VLM verifier of the candidate frames (``verifier``); the offline default has none.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import cv2

from human2afford.config import KeyframesConfig, digest
from human2afford.geometry import TIPS, disc_mask, hand_mask, project
from human2afford.media import encode_rgb
from human2afford.motion import (CameraMotion, CameraPath, camera_motion, hand_similarity, max_channel_difference,
                                 moved_with)
from schemas import ClipRecord, HandAnnotation, KeyframeRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import (Hand, Intrinsics, all_kept, arm_and_hand, hand_silhouette_box, hands_by_frame, hold_frames,
                           intrinsics, iter_depth_frames, iter_rgb_frames, keep_frames, palm_px, read_rgb_frames)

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
    du, dv = np.arange(u0, u1) - u, (np.arange(v0, v1) - v)[:, None]  # broadcast, not an mgrid per call
    near = (patch > 0) & (du * du + dv * dv <= reach_px * reach_px)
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

    def update(self, depth: np.ndarray, covered: "CoverCrop | None") -> np.ndarray:
        """Add one frame (H, W) metres with the hand's pixels ``covered`` (its bounding-box crop,
        ``HandCover.crop``; None: no hand)."""
        if self.depth is None:  # work buffers, reused: this runs for every frame of every clip
            self.depth = np.zeros(depth.shape, np.float32)
            self._seen = (depth > 0).view(np.uint8)
            self._values = np.empty(depth.shape, np.float32)
        else:  # unchanged since the previous frame (OpenCV: one pass each, on one core)
            cv2.absdiff(depth, self._previous, self._values)
            cv2.compare(self._values, self.static_tol_m, cv2.CMP_LE, self._seen)
        if covered is not None:
            y0, x0, patch = covered
            self._seen[y0:y0 + patch.shape[0], x0:x0 + patch.shape[1]][patch] = 0
        # the farthest depth where seen: max(memory, depth) there (depth 0, unknown, never wins:
        # depth and memory are >= 0)
        cv2.max(self.depth, depth, self._values)
        cv2.copyTo(self._values, self._seen, self.depth)
        self._previous = depth
        return self.depth


def joint_noise_m(hands: dict[int, Hand]) -> float:
    """Per-coordinate noise std (metres) of the fingertips' 3-D joints, from their second
    differences over consecutive frames: a moving hand's path is smooth (small accelerations),
    white noise of std s gives second differences of std s * sqrt(6). Robust: the median
    absolute value over 0.6745. 0 for fewer than 3 consecutive frames."""
    frames = sorted(hands)
    triples = [(a, b, c) for a, b, c in zip(frames, frames[1:], frames[2:]) if c - a == 2]
    if not triples:
        return 0.0
    ids = list(TIP_IDS)
    second = np.stack([hands[a].joints_cam[ids] - 2 * hands[b].joints_cam[ids] + hands[c].joints_cam[ids]
                       for a, b, c in triples])
    return float(np.median(np.abs(second)) / 0.6745 / np.sqrt(6.0))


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
            return "needs sidecar hands"
        if record.depth_uri is None:
            return "needs sidecar depth"
        return None

    def process(self, record: ClipRecord) -> list[KeyframeRecord]:
        k = intrinsics(record)
        sides = sorted({a.side for a in record.hands})
        hands = {side: hands_by_frame(record, side) for side in sides}
        cover = self._covered(hands, (record.height, record.width), k)
        depth = DepthReplay(lambda frames: iter_depth_frames(self.context, record, frames), record,
                            int(self.config.replay_depth_mb * 2 ** 20))
        states, scenes = self._frame_states(record, hands, k, cover, depth)
        events = sorted(((c, side) for side in sides for c in self._contact_frames(hands[side], states[side])))
        if not events:
            raise Reject("no contact: no frame where two of the thumb/index/middle tips touch the "
                         "object with the hand at rest")
        cfg = self.config
        regions = [self._contact_region(record, hands[side][c], states[side][c], k, cfg.contact_region_m)
                   for c, side in events]
        patches = [self._contact_region(record, hands[side][c], states[side][c], k, cfg.contact_patch_m)[region]
                   for (c, side), region in zip(events, regions)]  # within the region: the patch is smaller
        pre, brushed, no_view = self._pre_contact_frames(record, hands, cover, events, regions, patches, k, depth,
                                                         scenes)
        kept = [i for i in range(len(events)) if pre[i] is not None and i not in brushed]
        if not kept:
            raise Reject(no_view[0] if no_view else
                         "no grasp: every touch was followed by another touch of the same hand without the "
                         "object moving (a brush or a pass over it)")
        events, pre = [events[i] for i in kept], [pre[i] for i in kept]
        # track reads frames [p, c] again and mask one of the second after contact: keep them
        # (stages/common.FrameCache), as ingest's decoder frames where it kept the clip (they become
        # RGB only if asked for: track steps through every other one), else decoded here, once
        spans = sorted({f for (c, _), p in zip(events, pre) for f in range(p, c + 1)})
        after = {f for c, _ in events for f in range(c + 1, c + int(round(record.fps)) + 1)}
        if all_kept("rgb", record, spans):
            frames = read_rgb_frames(self.context, record, {f for (c, _), p in zip(events, pre) for f in (p, c)})
        else:
            frames = read_rgb_frames(self.context, record, spans)
            keep_frames("rgb", record, frames)
        keep_frames("depth", record, depth.kept(after), owned=True)  # the decoder's own arrays, only read here
        hold_frames("rgb", record, set(spans) | after)
        return [KeyframeRecord.extend(record, event_id=digest({"clip": record.clip_id, "side": side, "p": p, "c": c}),
            event_index=index, hand_side=side, pre_contact_frame=p, contact_frame=c,
            rgb_p=encode_rgb(frames[p]), rgb_c=encode_rgb(frames[c]),
            keyframe_source=self.name)
            for index, ((c, side), p) in enumerate(zip(events, pre))]

    def _frame_states(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], k: Intrinsics,
                      cover: "HandCover", depth_frames: "DepthReplay"
                      ) -> tuple[dict[str, dict[int, FrameState]], dict[int, np.ndarray]]:
        """Per side and annotated frame, which tips touch the remembered scene; and the scene as
        remembered at each frame where some hand touches (a contact frame can only be one of
        those) for the second pass, when the clip is short enough for the depth replay to keep
        its frames (then in the same budget again; a longer clip's second pass remembers anew)."""
        cfg = self.config
        memory = SceneMemory(cfg.static_tol_m)
        states: dict[str, dict[int, FrameState]] = {side: {} for side in hands}
        scenes: dict[int, np.ndarray] = {}
        room = depth_frames.max_bytes if depth_frames.keep else 0
        for f, depth in depth_frames(record.num_frames):
            scene = memory.update(depth, cover.crop(f))
            for side, hand in ((side, by_frame[f]) for side, by_frame in hands.items() if f in by_frame):
                states[side][f] = FrameState(tuple(
                    tip_touches(hand.joints_cam[t], scene, k, cfg.finger_radius_m, cfg.touch_tol_m,
                                cfg.occluded_max_m) for t in TIP_IDS))
                if states[side][f].contact and f not in scenes and room >= scene.nbytes:
                    scenes[f], room = scene.copy(), room - scene.nbytes
        return states, scenes

    def _contact_frames(self, hands: dict[int, Hand], states: dict[int, FrameState]) -> list[int]:
        """One contact frame per touching spell: the first frame of the first run of frames in which
        the hand neither changes shape nor moves. Runs of at least ``rest_frames`` that follow the
        fingers closing (a shape change since the spell began, or just before it: a hand pausing
        on its way in is not a grasp) come first, then any long enough, then any after closing,
        then the longest; with no resting frame at all, the frame where the hand moves least."""
        cfg = self.config
        events = []
        speed_m, motion_m = cfg.rest_speed_m, cfg.rest_motion_m
        window = 1
        if joint_noise_m(hands) > cfg.joint_noise_m:
            # noisy joints: averaged before the rest test (touching is still judged on the raw ones),
            # tested over a window of rest_frames (slow closing adds up over it, noise does not),
            # with the limits raised to the noise floor; clean joints keep the frame-to-frame test,
            # since averaging delays the first resting frame by one
            hands = smooth(hands, cfg.smooth_frames)
            window = cfg.rest_frames
            speed_m, motion_m = self._rest_limits(hands, window)
        for spell in _runs([f for f in sorted(states) if states[f].contact]):
            steps = {f: self._change_over(hands, f, window)
                     for f in range(spell[0] - cfg.rest_frames, spell[-1] + 1) if f in hands and f + window in hands}
            changing = {f for f, (shape, _) in steps.items() if shape > speed_m}
            resting = [f for f in spell if f in steps and f not in changing and steps[f][1] <= motion_m]
            runs = _runs(resting)
            if not runs:
                moving = [f for f in spell if f in steps]
                if moving:
                    events.append(min(moving, key=lambda f: steps[f][0] / speed_m + steps[f][1] / motion_m))
                continue
            long_enough = [r for r in runs if len(r) >= cfg.rest_frames]
            after_closing = [r for r in runs if any(f < r[0] for f in changing)]
            closed = [r for r in long_enough if r in after_closing]
            if window > 1:
                closed = self._closing_pauses_dropped(closed, changing, 2 * cfg.rest_frames)
                after_closing = self._closing_pauses_dropped(after_closing, changing, 2 * cfg.rest_frames)
            preferred = closed or long_enough or after_closing or [max(runs, key=len)]
            run = preferred[0]
            events.append(self._settled(hands, run, speed_m, motion_m) if window > 1 else run[0])
        return events

    @staticmethod
    def _closing_pauses_dropped(runs: list[list[int]], changing: set[int], gap: int) -> list[list[int]]:
        """``runs`` (resting, after the fingers closed) without those that the closing goes on
        from: a run followed by at most ``gap`` frames, all of them changing shape, and then by
        another of the runs. With noisy joints a slow closing's steps are within the rest
        limits, so it reads as pauses between a few frames of change: a synth clip with 1 mm of
        joint noise rested at 38-40, changed at 41-42 and rested at 43-48, its fingers closed at
        45; another rested at 26-30, changed at 31-34 and rested at 35-39, closed at 37. (A change
        between two frames flags up to ``rest_frames`` windows, hence a gap of twice that.) A
        grasp held, then moved or let go, is followed by motion, not straight by another rest."""
        def closing_goes_on(r: list[int], nxt: list[int]) -> bool:
            between = range(r[-1] + 1, nxt[0])
            return len(between) <= gap and all(f in changing for f in between)

        return [r for r, nxt in zip(runs, runs[1:]) if not closing_goes_on(r, nxt)] + runs[-1:]

    @staticmethod
    def _settled(hands: dict[int, Hand], run: list[int], speed_m: float, motion_m: float) -> int:
        """The first frame of a resting ``run`` that already has the grasp's final shape and place
        (within the rest limits of the run's last frame). With noisy joints a slow closing can pass
        the frame-to-frame rest test: each step is within the noise, but what adds up over the
        closing is not."""
        last = hands[run[-1]]
        return next((f for f in run if shape_change(hands[f], last) <= speed_m and tip_motion(hands[f], last) <= motion_m),
                    run[0])

    @staticmethod
    def _change_over(hands: dict[int, Hand], f: int, window: int) -> tuple[float, float]:
        """(shape change, fingertip motion), metres: the largest from frame f to any of the next
        ``window`` frames (those present)."""
        later = [hands[g] for g in range(f + 1, f + window + 1) if g in hands]
        return (max(shape_change(hands[f], h) for h in later), max(tip_motion(hands[f], h) for h in later))

    def _rest_limits(self, hands: dict[int, Hand], window: int = 1) -> tuple[float, float]:
        """(shape change, fingertip motion) per frame, metres, below which the hand is at rest:
        ``rest_speed_m`` and ``rest_motion_m``, each raised to ``noise_factor`` times the joints'
        own noise floor (the 10th percentile of their frame-to-frame changes: a hand is still in
        at least a tenth of a clip) when that is larger. Annotated joints jitter by a millimetre or
        two (triangulation, fitting), which alone exceeds a fixed limit in most frames."""
        cfg = self.config
        changes = [self._change_over(hands, f, window) for f in sorted(hands) if f + window in hands]
        if len(changes) < 10:
            return cfg.rest_speed_m, cfg.rest_motion_m
        shape = np.percentile([c[0] for c in changes], 10)
        motion = np.percentile([c[1] for c in changes], 10)
        return max(cfg.rest_speed_m, cfg.noise_factor * float(shape)), max(cfg.rest_motion_m, cfg.noise_factor * float(motion))

    def _contact_region(self, record: ClipRecord, hand_c: Hand, state: FrameState, k: Intrinsics,
                        radius_m: float) -> np.ndarray:
        """(H, W) bool: the capsule through the tips that touch at contact, ``radius_m`` around them
        (the surface the grasp closes on lies between them)."""
        touching = [t for t, on in zip(TIP_IDS, state.touching) if on]
        tips = hand_c.joints_cam[touching]
        radius_px = k.fx * radius_m / max(float(tips[:, 2].mean()), 0.05)
        return disc_mask((record.height, record.width), project(tips, *k.as_tuple()), radius_px)

    def _earliest(self, record: ClipRecord, c: int) -> int:
        return max(0, c - int(round(self.config.max_gap_s * record.fps)))

    def _pre_contact_frames(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], cover: "HandCover",
                            events: list[tuple[int, str]], regions: list[np.ndarray], patches: list[np.ndarray],
                            k: Intrinsics, depth_frames: "DepthReplay", scenes: dict[int, np.ndarray]
                            ) -> tuple[list[int | None], set[int], list[str]]:
        """One pass over the depth for all events: per event, the scene remembered at its contact
        frame over its region, (R,) metres, and each earlier frame's depth there, {frame: (R,)},
        from which ``_pre_contact_frame`` picks I_p as the pass reaches the contact frame. A second
        pass after ``_frame_states`` (with the scenes it remembered at contact, else replaying the
        same memory), because the patches are known
        only once the contacts are; its frames are decoded again only for a clip too long to
        keep them (``DepthReplay``). The
        depth frames [p, c] go to the frame cache for the depth and track stages; frames are held
        only while they can still be some event's I_p (within ``max_gap_s`` of a coming contact).

        Returns I_p per event (None where none is in view, with the reason in the third list) and
        the events that were brushes (``_brushed``)."""
        memory = SceneMemory(self.config.static_tol_m)
        seen: list[dict[int, np.ndarray]] = [{} for _ in events]
        pre: list[int | None] = [None] * len(events)
        no_view: list[str] = []
        left = self._left_frames(hands, events)
        next_c = {i: min(c2 for c2, s2 in events[i + 1:] if s2 == events[i][1]) for i in left}
        at_c: dict[int, np.ndarray] = {}
        after: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        window: dict[int, np.ndarray] = {}
        last = max([c for c, _ in events] + [g for g in left.values() if g is not None])
        remember = not all(c in scenes for c, _ in events)  # else the first pass's scenes at contact serve
        for f, depth in depth_frames(last + 1):
            if remember:
                memory.update(depth, cover.crop(f))
            pending = [i for i, (c, _) in enumerate(events) if f <= c]
            if any(self._earliest(record, events[i][0]) <= f for i in pending):
                window[f] = depth
            for i, ((c, side), region) in enumerate(zip(events, regions)):
                if self._earliest(record, c) <= f < c:
                    seen[i][f] = depth[region]
                elif f == c:
                    at_c[i] = (memory.depth if remember else scenes[c])[region].copy()
                    try:
                        pre[i] = self._pre_contact_frame(record, hands[side], c, region, patches[i],
                                                         (at_c[i], seen[i]), k)
                        keep_frames("depth", record, {g: window[g] for g in range(pre[i], c + 1) if g in window},
                                    owned=True)
                    except Reject as e:
                        no_view.append(str(e))
                    seen[i] = {}
                if left.get(i) is not None and i not in after and left[i] <= f < next_c[i]:
                    # the first frame after the hand left in which the patch is seen again
                    seen_now = (depth[region][patches[i]], cover(f)[region][patches[i]])
                    if self._visible(at_c[i][patches[i]], *seen_now):
                        after[i] = seen_now
            later = [self._earliest(record, c) for c, _ in events if c > f]
            for g in [g for g in window if not later or g < min(later)]:
                del window[g]
        brushed = {i for i in left if self._brushed(at_c[i][patches[i]] if i in at_c else None, after.get(i),
                                                    left[i] is not None)}
        return pre, brushed, no_view

    def _left_frames(self, hands: dict[str, dict[int, Hand]], events: list[tuple[int, str]]) -> dict[int, int | None]:
        """For each event followed by a later event of the same hand: the first frame between them
        in which the hand has left the touched object (fingertips ``leave_m`` from where they
        touched), None if it never left (it settled its grasp on the same object)."""
        out: dict[int, int | None] = {}
        for i, (c, side) in enumerate(events):
            nxt = [c2 for c2, s2 in events[i + 1:] if s2 == side]
            if not nxt:
                continue
            tips_c = hands[side][c].joints_cam[list(TIP_IDS)]
            out[i] = next((f for f in range(c + 1, nxt[0]) if f in hands[side] and np.max(np.linalg.norm(
                hands[side][f].joints_cam[list(TIP_IDS)] - tips_c, axis=1)) >= self.config.leave_m), None)
        return out

    def _visible(self, at_c: np.ndarray, depth: np.ndarray, covered: np.ndarray) -> bool:
        """Whether enough of the contact patch ((R,) remembered at contact, and now) is in sight
        to judge whether the object moved: a third of it with depth, outside the hand."""
        return int(((at_c > 0) & (depth > 0) & ~covered).sum()) >= max(3, 0.3 * len(at_c))

    def _brushed(self, at_c: np.ndarray | None, after: tuple[np.ndarray, np.ndarray] | None, left: bool) -> bool:
        """Whether a touch that another touch of the same hand follows was no grasp: the hand left
        and the contact patch (``at_c``, (R,) metres remembered at contact) still holds the same
        surface (``after``: depth and hand cover there in the first frame after the hand left in
        which the patch is in sight again), or the hand never ``left`` (the later touch is the
        settled grasp of the same object). A grasped object goes with the hand; a brushed or
        passed-over one stays where it was. No frame with the patch in sight: no evidence, kept."""
        if not left or at_c is None:
            return True
        if after is None:
            return False
        depth, covered = after
        usable = (at_c > 0) & (depth > 0) & ~covered
        moved = np.abs(depth[usable] - at_c[usable]) > self.config.static_tol_m * 2
        return bool(moved.mean() < self.config.moved_fraction_min)

    def _pre_contact_frame(self, record: ClipRecord, hands: dict[int, Hand], c: int, region: np.ndarray,
                           patch: np.ndarray, view: tuple[np.ndarray, dict[int, np.ndarray]], k: Intrinsics) -> int:
        """I_p: the latest frame before ``c`` in which the contact ``region`` is in plain view (the
        hand leaves it free and at most ``occluded_fraction_max`` of it lies behind anything, an
        arm, nearer than the scene remembered there at ``c``: ``view``, from
        ``_pre_contact_frames``). Failing that, the latest frame that shows the contact ``patch``
        ((R,) bool within the region): at most that fraction of it under the hand's silhouette or
        behind something. The paper's I_p shows the object unoccluded where it will be touched; a
        hand that starts close by (at a handle) may stay near the patch in every earlier frame."""
        cfg = self.config
        scene, seen = view
        shape = (record.height, record.width)
        candidates = range(c - cfg.min_gap_frames, self._earliest(record, c) - 1, -1)
        in_front: dict[int, np.ndarray] = {}
        silhouettes: dict[int, np.ndarray] = {}
        for p in candidates:
            in_front[p] = self._in_front(seen[p], scene)
            silhouettes[p] = self._silhouette(hands.get(p), shape, k)[region]
            if not silhouettes[p].any() and in_front[p].mean() <= cfg.occluded_fraction_max:
                return p
        # sensor depth flickers at the object's edges, and a small patch is mostly edge: what the
        # depth test finds "in front" in the patch's clearest frame is its noise floor, not an arm
        floor = min((in_front[p][patch].mean() for p in candidates), default=0.0)
        for p in candidates:
            covered = in_front[p][patch] | silhouettes[p][patch]
            if covered.mean() <= floor + cfg.occluded_fraction_max:
                return p
        raise Reject(f"no pre-contact frame within {cfg.max_gap_s:g} s of contact (frame {c}) "
                     "with the contact region in view")

    def _in_front(self, z: np.ndarray, scene: np.ndarray) -> np.ndarray:
        return (z > 0) & (scene > 0) & (z < scene - self.config.occluder_m)

    def _silhouette(self, hand: Hand | None, shape: tuple[int, int], k: Intrinsics) -> np.ndarray:
        if hand is None:
            return np.zeros(shape, bool)
        return hand_mask(hand.joints_uv, hand.joints_cam, shape, k.fx, self.config.finger_radius_m,
                         self.config.hand_margin_px)

    def _covered(self, hands: dict[str, dict[int, Hand]], shape: tuple[int, int], k: Intrinsics) -> "HandCover":
        return HandCover(hands, shape, k.fx, self.config.finger_radius_m, self.config.hand_clearance_m)


class DepthReplay:
    """The sidecar depth for the two passes over a clip: the first pass decodes it (a sequential
    decode from frame 0, the stage's largest cost) and keeps the frames when the whole clip fits in
    ``max_bytes``; the second replays them. A longer clip is decoded again, so memory stays bounded
    whatever the clip's length; either way the frames are the same."""

    def __init__(self, decode, record: ClipRecord, max_bytes: int):
        self.decode = decode  # frames -> iterator of (frame, (H, W) float32 metres)
        self.max_bytes = max_bytes
        self.keep = record.num_frames * record.height * record.width * 4 <= max_bytes
        self._kept: list[np.ndarray] = []

    def kept(self, frames) -> dict[int, np.ndarray]:
        """Those of ``frames`` that the first pass kept."""
        return {f: self._kept[f] for f in frames if 0 <= f < len(self._kept)}

    def __call__(self, stop: int):
        """(frame, depth) for frames 0 .. stop - 1, in order."""
        if self._kept and len(self._kept) >= stop:
            yield from enumerate(self._kept[:stop])
            return
        self._kept = []
        for f, depth in self.decode(range(stop)):
            if self.keep:
                self._kept.append(depth)
            yield f, depth


CoverCrop = tuple[int, int, np.ndarray]  # (y0, x0, (h, w) bool): a hand cover's bounding-box crop


class HandCover:
    """(H, W) bool per frame: every annotated hand, widened by ``clearance_m``. Both depth passes
    of the sidecar backend ask for the same frames, so each is drawn once and kept as its bounding
    box crop, packed to a bit a pixel (a 60 s clip keeps a few MB, not GBs)."""

    def __init__(self, hands: dict[str, dict[int, Hand]], shape: tuple[int, int], fx: float,
                 finger_radius_m: float, clearance_m: float):
        self.hands, self.shape, self.fx = hands, shape, fx
        self.finger_radius_m, self.clearance_m = finger_radius_m, clearance_m
        self._crops: dict[int, tuple[int, int, tuple[int, int], np.ndarray] | None] = {}

    def __call__(self, f: int) -> np.ndarray:
        covered = np.zeros(self.shape, bool)
        crop = self.crop(f)
        if crop is not None:
            y0, x0, patch = crop
            covered[y0:y0 + patch.shape[0], x0:x0 + patch.shape[1]] = patch
        return covered

    def crop(self, f: int) -> "CoverCrop | None":
        """Frame f's cover as (y0, x0, (h, w) bool) at its bounding box; None without a hand."""
        if f not in self._crops:
            self._crops[f] = self._draw(f)
        crop = self._crops[f]
        if crop is None:
            return None
        y0, x0, (h, w), bits = crop
        return y0, x0, np.unpackbits(bits, count=h * w).reshape(h, w).view(bool)

    def _draw(self, f: int) -> tuple[int, int, tuple[int, int], np.ndarray] | None:
        boxes = [hand_silhouette_box(by_frame[f], self.shape, self.fx, self.finger_radius_m, self.clearance_m)
                 for by_frame in self.hands.values() if f in by_frame]
        if not boxes:
            return None
        # the hands drawn in their boxes, joined in the box around both (not a whole frame each)
        y0, x0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
        y1, x1 = max(b[0] + b[2].shape[0] for b in boxes), max(b[1] + b[2].shape[1] for b in boxes)
        covered = np.zeros((max(0, y1 - y0), max(0, x1 - x0)), bool)
        for by, bx, patch in boxes:
            covered[by - y0:by - y0 + patch.shape[0], bx - x0:bx - x0 + patch.shape[1]] |= patch
        ys, xs = np.nonzero(covered.any(axis=1))[0], np.nonzero(covered.any(axis=0))[0]
        if not len(ys):
            return None
        patch = covered[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1]
        return y0 + int(ys[0]), x0 + int(xs[0]), patch.shape, np.packbits(patch)  # a bit a pixel


# ---------------------------------------------------------------- the pixel path (no depth)


def shape_2d(hand: Hand) -> np.ndarray:
    """Distances among the key joints in the image over the palm length: (15,), unitless."""
    j = hand.joints_uv[list(SHAPE_JOINTS)]
    d = np.linalg.norm(j[:, None] - j[None], axis=-1)
    return d[np.triu_indices(len(SHAPE_JOINTS), 1)] / palm_px(hand)


def fill_gaps(hands: dict[int, Hand], max_gap: int) -> dict[int, Hand]:
    """Hands in frames between two seen ones at most ``max_gap + 1`` apart, linearly interpolated
    (a detector's miss, or frames not sampled): a hand that was there before and after was there."""
    frames = sorted(hands)
    out = dict(hands)
    for a, b in zip(frames[:-1], frames[1:]):
        if 1 < b - a <= max_gap + 1:
            for f in range(a + 1, b):
                w = (f - a) / (b - a)
                ha, hb = hands[a], hands[b]
                out[f] = Hand(f, ha.side, (1 - w) * ha.joints_cam + w * hb.joints_cam,
                              (1 - w) * ha.joints_uv + w * hb.joints_uv)
    return out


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


@dataclass
class PixelEvent:
    side: str
    contact: int
    region: np.ndarray  # (H, W) bool at I_c
    pre: int | None = None
    verify_until: int | None = None  # the frame by which the hand has moved away, if it does


class NoVerifier:
    """The offline default: the pixel evidence stands (a VLM verifier slots in here)."""

    def __init__(self, config: KeyframesConfig):
        self.config = config

    def keep(self, record: ClipRecord, event: PixelEvent) -> str | None:
        """None to keep the event, else why it is dropped."""
        return None

    def description(self, record: ClipRecord, event: PixelEvent) -> dict[str, str]:
        """What the verifier says the kept event shows (instruction, action, object_category)."""
        return {}


VERIFIERS = {"none": NoVerifier}
from stages.vlm import DESCRIBED, VlmVerifier, described  # noqa: E402 -- the OpenAI-compatible VLM verifier (stages/vlm.py)
VERIFIERS["vlm"] = VlmVerifier


@REGISTRY.register("pixels")
class PixelKeyframes(Backend):
    """Contact events from the hands' motion in the pixels; no depth. Hands come from the sidecar
    or from the hand estimator ``hand_model`` run at ``sample_fps``."""

    config: KeyframesConfig

    def setup(self) -> None:
        cfg = self.config
        try:
            self.verifier = VERIFIERS[cfg.verifier](cfg)
        except KeyError:
            from human2afford.config import ConfigError
            raise ConfigError(f"unknown keyframes verifier {cfg.verifier!r}; known: {', '.join(VERIFIERS)}") from None
        self.estimator = None

    def _estimator(self):
        if self.estimator is None:
            from human2afford.handpose import make_estimator  # the models load only when a clip needs them
            self.estimator = make_estimator(self.config.hand_model)
            self.estimator.setup()
        return self.estimator

    def process(self, record: ClipRecord) -> list[KeyframeRecord]:
        cfg = self.config
        k = intrinsics(record)
        seen, source, sampled = self._hands(record, k)
        if not any(seen.values()):
            raise Reject(f"no hand in any of the {sampled} sampled frames")
        step = max(1, int(round(record.fps / cfg.sample_fps))) if not record.hands else 1
        hands = {side: fill_gaps(by_frame, max(cfg.max_hand_gap_frames, step)) for side, by_frame in seen.items()}
        camera = CameraPath.measure(iter_rgb_frames(self.context, record, range(record.num_frames)),
                                    lambda f, shape: self._silhouettes(hands, f, shape, k))
        events = self._events(record, hands, camera, k,
                              seen_share=sum(map(len, seen.values())) * step / record.num_frames)
        frames = self._frames_needed(events)
        rgb = read_rgb_frames(self.context, record, frames)
        kept, dropped = [], []
        for e in events:
            why = self._check(record, hands, e, rgb, k) or self.verifier.keep(record, e)
            (dropped if why else kept).append((e, why))
        if not kept:
            raise Reject(dropped[0][1])
        record_hands = self._record_hands(record, hands, [e for e, _ in kept])
        return [KeyframeRecord(
            **record.model_dump(exclude={"hands", "hands_source", *DESCRIBED}),
            **described(record, self.verifier.description(record, e)), hands=record_hands, hands_source=source,
            event_id=digest({"clip": record.clip_id, "side": e.side, "p": e.pre, "c": e.contact}),
            event_index=index, hand_side=e.side, pre_contact_frame=e.pre, contact_frame=e.contact,
            rgb_p=encode_rgb(rgb[e.pre]), rgb_c=encode_rgb(rgb[e.contact]),
            keyframe_source=self.name)
            for index, (e, _) in enumerate(kept)]

    # --- hands per frame -------------------------------------------------------------------
    def _hands(self, record: ClipRecord, k: Intrinsics) -> tuple[dict[str, dict[int, Hand]], str, int]:
        """({side: {frame: Hand}}, who produced them, how many frames were looked at)."""
        if record.hands:
            sides = sorted({a.side for a in record.hands})
            return {side: hands_by_frame(record, side) for side in sides}, record.hands_source, record.num_frames
        step = max(1, int(round(record.fps / self.config.sample_fps)))
        wanted = range(0, record.num_frames, step)
        estimator = self._estimator()
        found: dict[str, dict[int, Hand]] = {}
        for f, estimates in estimator.track(iter_rgb_frames(self.context, record, wanted), k.as_tuple()):
            for est in sorted(estimates, key=lambda e: -e.score):
                if est.joints_cam is None:
                    continue
                found.setdefault(est.side, {}).setdefault(f, Hand(f, est.side, np.asarray(est.joints_cam, np.float64),
                                                                  np.asarray(est.joints_uv, np.float64)))
        return found, self.config.hand_model.estimator, len(wanted)

    # --- events ----------------------------------------------------------------------------
    def _events(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], camera: CameraPath, k: Intrinsics,
                seen_share: float) -> list[PixelEvent]:
        """Contact events of both hands (``hands`` with the gaps filled), I_p found where there is one."""
        events = []
        for side, by_frame in hands.items():
            for c in self._contact_frames(smooth(by_frame, self.config.smooth_frames), camera):
                events.append(PixelEvent(side, c, self._region(by_frame[c], (record.height, record.width))))
        if not events:
            moving = self._moving_share(hands, camera)
            raise Reject(f"no grasp: a hand is in view in {min(seen_share, 1.0):.0%} of the frames and moving in "
                         f"{moving:.0%} of those, but it never closes its fingers and then holds still; the clip "
                         "must show the hand reach the object, close on it and rest (a clip that starts "
                         "mid-grasp has no pre-contact frame)")
        for e in events:
            e.verify_until = self._moved_away(hands[e.side], e.contact)
        events = self._superseded_dropped(events)
        for e in events:
            e.pre = self._pre_contact_frame(record, hands, e, k)
        return sorted(events, key=lambda e: (e.contact, e.side))

    def _moving_share(self, hands: dict[str, dict[int, Hand]], camera: CameraPath) -> float:
        """Of the frames with a hand, the share in which it is not at rest (camera motion out)."""
        flags = []
        for by_frame in hands.values():
            limits = self._rest_limits(by_frame, camera)  # once per hand, not once per frame
            flags += [not self._rests_from(by_frame, f, camera, limits) for f in by_frame
                      if all(g in by_frame for g in range(f + 1, f + self.config.rest_frames + 1))]
        return float(np.mean(flags)) if flags else 0.0

    @staticmethod
    def _superseded_dropped(events: list[PixelEvent]) -> list[PixelEvent]:
        """A hand that closes and rests again before it has moved away did not grasp the first
        time (a pause on the way, the fingers still settling): its last closing is the grasp."""
        kept = []
        for e in events:
            later = [o.contact for o in events if o.side == e.side and o.contact > e.contact]
            if later and (e.verify_until is None or e.verify_until > min(later)):
                continue
            kept.append(e)
        return kept

    def _contact_frames(self, hands: dict[int, Hand], camera: CameraPath) -> list[int]:
        """First frames of the runs at rest that follow the fingers closing (``_rests_from``)."""
        limits = self._rest_limits(hands, camera)
        at_rest = [f for f in sorted(hands) if self._rests_from(hands, f, camera, limits)]
        return [run[0] for run in _runs(at_rest) if self._closed_before(hands, run[0], camera)]

    def _rest_limits(self, hands: dict[int, Hand], camera: CameraPath) -> tuple[float, float]:
        """(tip motion in palms, mean shape change) a rest may show: the configured limits, or
        ``noise_factor`` times the joints' own noise floor when it is larger (the 10th percentile
        of the frame-to-frame changes: estimated or hand-labelled joints are never still)."""
        cfg = self.config
        motion, shape = [], []
        for f in sorted(hands):
            if f + 1 in hands:
                motion.append(self._tip_motion(hands[f], hands[f + 1], camera))
                shape.append(float(np.mean(np.abs(shape_2d(hands[f + 1]) - shape_2d(hands[f])))))
        if len(motion) < 5:
            return cfg.rest_motion_frac, cfg.rest_shape_frac
        return (max(cfg.rest_motion_frac, cfg.noise_factor * float(np.percentile(motion, 10))),
                max(cfg.rest_shape_frac, cfg.noise_factor * float(np.percentile(shape, 10))))

    @staticmethod
    def _tip_motion(a: Hand, b: Hand, camera: CameraPath) -> float:
        """Largest fingertip move from a's frame to b's, the camera's own motion taken out, palms."""
        tips = list(TIP_IDS)
        seen_from_a = camera.map(b.joints_uv[tips], b.frame, a.frame)
        return float(np.max(np.linalg.norm(seen_from_a - a.joints_uv[tips], axis=1))) / palm_px(a)

    def _rests_from(self, hands: dict[int, Hand], f: int, camera: CameraPath, limits: tuple[float, float]) -> bool:
        """At rest at ``f``: over the next ``rest_frames`` frames no fingertip moves further than
        the motion limit from where it is and the hand's 2-D shape (key-joint distances over the
        palm length) changes by less than the shape limit on average: a window, so that slowly
        closing fingers are told apart from still ones."""
        window = [hands.get(g) for g in range(f + 1, f + self.config.rest_frames + 1)]
        if any(h is None for h in window):
            return False
        start = hands[f]
        shape = shape_2d(start)
        return all(self._tip_motion(start, h, camera) <= limits[0]
                   and float(np.mean(np.abs(shape_2d(h) - shape))) <= limits[1] for h in window)

    def _closed_before(self, hands: dict[int, Hand], start: int, camera: CameraPath) -> bool:
        """Whether the fingers closed (moved relative to the hand: its 2-D shape differs from the
        shape at ``start`` by ``closing_frac``) in the frames since the hand last travelled (its
        wrist was more than a palm length from where it rests)."""
        now = hands[start]
        shape_now = shape_2d(now)
        for f in range(start - 1, -1, -1):
            h = hands.get(f)
            if h is None or np.linalg.norm(camera.map(h.joints_uv[:1], f, start)[0] - now.joints_uv[0]) > palm_px(now):
                return False
            if np.max(np.abs(shape_2d(h) - shape_now)) >= self.config.closing_frac:
                return True
        return False

    def _region(self, hand_c: Hand, shape: tuple[int, int], frac: float | None = None) -> np.ndarray:
        """(H, W) bool: the hull of the thumb/index/middle tips at I_c, ``frac`` (``region_frac``)
        palms wider."""
        tips = np.rint(hand_c.joints_uv[list(TIP_IDS)]).astype(np.int32)
        area = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(area, cv2.convexHull(tips), 1)
        r = max(2, int(round((self.config.region_frac if frac is None else frac) * palm_px(hand_c))))
        return cv2.dilate(area, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))).astype(bool)

    def _silhouettes(self, hands: dict[str, dict[int, Hand]], f: int, shape: tuple[int, int], k: Intrinsics,
                     extra_margin_px: int = 0, arm_length_frac: float | None = None) -> np.ndarray:
        """(H, W) bool: both hands with their forearms (``arm_length_frac`` palms, default the
        config's) at frame f."""
        cfg = self.config
        arm = cfg.arm_length_frac if arm_length_frac is None else arm_length_frac
        covered = np.zeros(shape, bool)
        for by_frame in hands.values():
            covered |= arm_and_hand(by_frame.get(f), shape, k.fx, cfg.finger_radius_m,
                                    cfg.hand_margin_px + extra_margin_px, arm)
        return covered

    def _pre_contact_frame(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], e: PixelEvent,
                           k: Intrinsics) -> int | None:
        """The latest frame before I_c with the contact region free of both hands and forearms;
        else, for a hand that starts at the part (a handle), the latest that leaves the contact
        patch (``patch_frac``) free, as the annotated path does."""
        cfg = self.config
        shape = (record.height, record.width)
        earliest = self._earliest(record, e.contact)
        frames = range(e.contact - cfg.min_gap_frames, earliest - 1, -1)
        covers: dict[int, np.ndarray] = {}  # drawn once, as far back as a pass looks

        def covered(p: int, area: np.ndarray) -> bool:
            if p not in covers:
                covers[p] = self._silhouettes(hands, p, shape, k)
            return bool((covers[p] & area).any())

        patch = self._region(hands[e.side][e.contact], shape, cfg.patch_frac)
        for area in (e.region, patch):
            free = next((p for p in frames if not covered(p, area)), None)
            if free is not None:
                return free
        return None

    def _moved_away(self, hands: dict[int, Hand], c: int) -> int | None:
        """The first frame after ``c`` by which the wrist has moved ``verify_shift_frac`` palms."""
        start = hands[c]
        for f in sorted(g for g in hands if g > c):
            if np.linalg.norm(hands[f].joints_uv[0] - start.joints_uv[0]) >= self.config.verify_shift_frac * palm_px(start):
                return f
        return None

    def _earliest(self, record: ClipRecord, c: int) -> int:
        return max(0, c - int(round(self.config.max_gap_s * record.fps)))

    @staticmethod
    def _frames_needed(events: list[PixelEvent]) -> list[int]:
        frames = set()
        for e in events:
            if e.pre is not None:
                frames.update((e.pre, e.contact))
            if e.verify_until is not None:
                frames.update((e.contact, e.verify_until))
                if e.pre is not None:
                    frames.add(e.pre)
        return sorted(frames)

    # --- checks on the pixels --------------------------------------------------------------
    def _check(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], e: PixelEvent,
               rgb: dict[int, np.ndarray], k: Intrinsics) -> str | None:
        """Why the event is not a usable sample, or None."""
        cfg = self.config
        if e.pre is None:
            earliest = self._earliest(record, e.contact)
            if earliest == 0:
                return (f"the hand never left the contact region: it covers it in every frame from the start of "
                        f"the clip to contact (frame {e.contact}), so the object is never seen unoccluded")
            return (f"the hand never left the contact region in the {cfg.max_gap_s:g} s before contact "
                    f"(frames {earliest}-{e.contact}); no pre-contact frame")
        brush = self._brush(hands, e, rgb, k)
        if brush:
            return brush
        grey = {f: cv2.cvtColor(rgb[f], cv2.COLOR_RGB2GRAY) for f in (e.pre, e.contact)}
        shape = grey[e.contact].shape
        background = ~(self._silhouettes(hands, e.pre, shape, k) | self._silhouettes(hands, e.contact, shape, k))
        background &= ~cv2.dilate(e.region.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
        moved = camera_motion(grey[e.pre], grey[e.contact], background, k.as_tuple())
        if moved.rotation_deg > cfg.max_camera_rotation_deg:
            return (f"the camera turned {moved.rotation_deg:.1f} deg between I_p (frame {e.pre}) and I_c "
                    f"(frame {e.contact}); at most {cfg.max_camera_rotation_deg:g} deg allowed")
        if moved.shift_px > cfg.max_camera_shift_frac * record.width:
            return (f"the camera moved: the background shifted {moved.shift_px:.0f} px between I_p (frame {e.pre}) "
                    f"and I_c (frame {e.contact}); at most {cfg.max_camera_shift_frac:.0%} of the width allowed")
        return self._scene_moved(hands, e, rgb, moved, k)

    def _scene_moved(self, hands: dict[str, dict[int, Hand]], e: PixelEvent, rgb: dict[int, np.ndarray],
                     camera: CameraMotion, k: Intrinsics) -> str | None:
        """Before a grasp the object rests: around the fingertips at I_c, outside both hands and
        forearms, I_c must look as I_p did (the camera's motion between them taken out). When most
        of that ring changed, the object was already moving (held from before I_p, or swung)."""
        cfg = self.config
        c, p = e.contact, e.pre
        shape = rgb[c].shape[:2]
        palm = palm_px(hands[e.side][c])
        ring = cv2.dilate(e.region.astype(np.uint8), np.ones((int(palm) | 1, int(palm) | 1), np.uint8)).astype(bool)
        ring &= ~e.region & ~self._bodies(hands, p, shape, k) & ~self._bodies(hands, c, shape, k)
        if ring.sum() < 50:
            return None
        before = rgb[p]
        if camera.homography is not None:
            before = cv2.warpPerspective(before, camera.homography, shape[::-1], borderMode=cv2.BORDER_REPLICATE)
        diff = max_channel_difference(rgb[c], before)
        changed = float(np.mean(diff[ring] > cfg.change_tol))
        if changed > cfg.max_scene_change_frac:
            return (f"the object was not at rest before the grasp: around the fingertips {changed:.0%} of the scene "
                    f"changed between I_p (frame {p}) and I_c (frame {c}) (held or swung already?)")
        return None

    def _brush(self, hands: dict[str, dict[int, Hand]], e: PixelEvent, rgb: dict[int, np.ndarray],
               k: Intrinsics) -> str | None:
        """A grasp takes the object along. Once the hand has moved away (frame g), the contact
        region, where I_p showed the object unoccluded, must look different in g (the object
        left: ``grasp_change_frac`` of the region's pixels seen in both changed), or pixels near
        the tips at I_c must have been carried by the hand's own motion onto matching colour in g
        (``grasp_follow_frac`` palm lengths squared of them: a drawer front pulled along). A
        touch or a pause in mid-air leaves the region as it was."""
        cfg = self.config
        if e.verify_until is None:
            return None  # at rest on the object to the end of the clip: the closed hand holds it
        p, c, g = e.pre, e.contact, e.verify_until
        hand_c, hand_g = hands[e.side][c], hands[e.side].get(g)
        if hand_g is None:
            return None
        shape = rgb[c].shape[:2]
        seen = e.region & ~self._bodies(hands, p, shape, k) & ~self._bodies(hands, g, shape, k)
        if seen.sum() >= 20:
            diff = max_channel_difference(rgb[g], rgb[p])
            changed = float(np.mean(diff[seen] > cfg.change_tol))
            if changed >= cfg.grasp_change_frac:
                return None
        else:
            changed = float("nan")
        m = hand_similarity(hand_c.joints_uv, hand_g.joints_uv)
        palm = palm_px(hand_c)
        share = 0.0
        if m is not None:
            near = cv2.dilate(e.region.astype(np.uint8), np.ones((int(palm) | 1, int(palm) | 1), np.uint8)).astype(bool)
            near &= ~self._bodies(hands, c, shape, k) & ~self._bodies(hands, g, shape, k)
            went = moved_with(rgb[c], rgb[g], m, cfg.match_tol, cfg.change_tol) & near
            share = float(cv2.morphologyEx(went.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).sum()) / palm ** 2
            if share >= cfg.grasp_follow_frac:
                return None
        if np.isnan(changed):
            return None  # the region is hidden in I_p or in g: no evidence either way
        return (f"a touch, not a grasp: the hand left frame {c}'s contact and the object stayed ({changed:.0%} "
                f"of the contact region changed by frame {g}, nothing went along with the hand)")

    def _bodies(self, hands: dict[str, dict[int, Hand]], f: int, shape: tuple[int, int], k: Intrinsics) -> np.ndarray:
        """Both hands with long forearms (to the image border, as arms are) at frame f."""
        return self._silhouettes(hands, f, shape, k, extra_margin_px=2, arm_length_frac=6.0)

    @staticmethod
    def _record_hands(record: ClipRecord, hands: dict[str, dict[int, Hand]], events: list[PixelEvent]
                      ) -> list[HandAnnotation]:
        """Given hands as they came; estimated ones (gaps filled) for the frames the later stages
        look at: I_p to I_c, and on to where the hand moved away (the mask follows the object)."""
        if record.hands:
            return record.hands
        lo = min(e.pre for e in events)
        hi = max(e.verify_until or e.contact for e in events)
        out = [HandAnnotation(frame=f, side=side, joints_cam=h.joints_cam.ravel().tolist(),
                              joints_uv=h.joints_uv.ravel().tolist())
               for side, by_frame in hands.items() for f, h in by_frame.items() if lo <= f <= hi]
        return sorted(out, key=lambda a: (a.frame, a.side))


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
