"""Key frames on the annotated path (``sidecar``): given hand joints and sensor depth.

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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import cv2

from human2afford.config import KeyframesConfig, digest
from human2afford.geometry import disc_mask, hand_mask, project
from human2afford.media import encode_rgb
from schemas import ClipRecord, KeyframeRecord
from stages.base import Backend, Reject
from stages.common import (Hand, Intrinsics, all_kept, hand_silhouette_box, hands_by_frame, hold_frames, intrinsics,
                           iter_depth_frames, keep_frames, read_rgb_frames)
from stages.keyframes.events import (SHAPE_JOINTS, TIP_IDS, earliest_frame, noise_raised_limits, pre_contact_candidates,
                                     runs_of, smooth)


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


def bridged(runs: list[list[int]], max_gap: int) -> list[list[int]]:
    """Runs of frames with gaps of at most ``max_gap`` frames between them joined, the gaps filled:
    at the edge of a grasp the touching test flickers (a tip a millimetre either side of the
    limit, a noisy depth pixel), and one spell of touching must not read as two."""
    out: list[list[int]] = []
    for run in runs:
        if out and run[0] - out[-1][-1] - 1 <= max_gap:
            out[-1] = list(range(out[-1][0], run[-1] + 1))
        else:
            out.append(list(run))
    return out


@dataclass
class FrameState:
    touching: tuple[bool, bool, bool]  # thumb, index, middle

    @property
    def contact(self) -> bool:
        return sum(self.touching) >= 2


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
        else:
            # clean joints still shake by a millimetre where a hand model or a fit wobbles: the
            # limits rise to that floor (where there is none they stay as configured)
            speed_m, motion_m = self._rest_limits(hands, window)
        for spell in bridged(runs_of([f for f in sorted(states) if states[f].contact]), cfg.rest_frames - 1):
            steps = {f: self._change_over(hands, f, window)
                     for f in range(spell[0] - cfg.rest_frames, spell[-1] + 1) if f in hands and f + window in hands}
            changing = {f for f, (shape, _) in steps.items() if shape > speed_m}
            resting = [f for f in spell if f in steps and f not in changing and steps[f][1] <= motion_m]
            runs = runs_of(resting)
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
        limits, so it reads as pauses between a few frames of change, the fingers closing only
        in the last of them. (A change
        between two frames flags up to ``rest_frames`` windows, hence a gap of twice that.) A
        grasp held, then moved or let go, is followed by motion, not straight by another rest."""
        def closing_goes_on(r: list[int], nxt: list[int]) -> bool:
            between = range(r[-1] + 1, nxt[0])
            return len(between) <= gap and all(f in changing for f in between)

        return [r for r, nxt in zip(runs, runs[1:]) if not closing_goes_on(r, nxt)] + runs[-1:]

    @staticmethod
    def _settled(hands: dict[int, Hand], run: list[int], speed_m: float, motion_m: float) -> int:
        """The first frame of a resting ``run`` that already has the grasp's final shape (within the
        rest limit of the run's last frame). With noisy joints a slow closing can pass the
        frame-to-frame rest test: each step is within the noise, but what adds up over the closing
        is not. Shape only: a slow lift passes that test too, and the run's last frame may be one
        the object is already rising in; the hand keeps its shape while it lifts."""
        last = hands[run[-1]]
        return next((f for f in run if shape_change(hands[f], last) <= speed_m), run[0])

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
        return noise_raised_limits((cfg.rest_speed_m, cfg.rest_motion_m), changes, cfg.noise_factor, 10)

    def _contact_region(self, record: ClipRecord, hand_c: Hand, state: FrameState, k: Intrinsics,
                        radius_m: float) -> np.ndarray:
        """(H, W) bool: the capsule through the tips that touch at contact, ``radius_m`` around them
        (the surface the grasp closes on lies between them)."""
        touching = [t for t, on in zip(TIP_IDS, state.touching) if on]
        tips = hand_c.joints_cam[touching]
        radius_px = k.fx * radius_m / max(float(tips[:, 2].mean()), 0.05)
        return disc_mask((record.height, record.width), project(tips, *k.as_tuple()), radius_px)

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
        gap_s = self.config.max_gap_s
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
            if any(earliest_frame(record, events[i][0], gap_s) <= f for i in pending):
                window[f] = depth
            for i, ((c, side), region) in enumerate(zip(events, regions)):
                if earliest_frame(record, c, gap_s) <= f < c:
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
            later = [earliest_frame(record, c, gap_s) for c, _ in events if c > f]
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
        candidates = pre_contact_candidates(record, c, cfg)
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
