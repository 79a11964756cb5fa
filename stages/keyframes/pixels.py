"""Key frames on the pixel path (``pixels``): no depth; the hands given by the sidecar or estimated
per sampled frame (``hand_model``, see ``h2a hands``).

- The joints are smoothed over ``smooth_frames`` sampled frames and the camera's motion
  (background homographies, frame to frame) is taken out; the hand is at rest when over the
  next ``rest_frames`` frames its fingertips stay within ``rest_motion_frac`` of the palm length
  and its 2-D shape within ``rest_shape_frac`` on average (each limit raised to ``noise_factor``
  times the joints' own noise floor when that is larger).
- I_c: the first frame of a run of ``rest_frames`` at rest that follows the fingers closing (the
  hand's 2-D shape changed by ``closing_frac`` since the hand last travelled).
- A grasp, not a brush: once the hand has moved ``verify_shift_frac`` palm lengths after I_c, some
  of the image patch around the tips (``grasp_follow_frac`` of the points that either moved with
  the hand or stayed) must have moved with it; a hand that stays on the object to the end of the
  clip shows no grasp (``require_moved_with_hand``).
- Estimated hands (no sidecar) besides: one side per hand track; a travelling hand that stops
  where it meets something is a contact candidate too (``arrival_events``); I_p is a frame in
  which the estimator found the hand, with the contact region ``estimated_clearance_frac`` palms
  wider free; the hand must be found in ``min_hand_seen_frac`` of the frames from I_p to I_c;
  the object must look at I_c as at I_p beside the hand (``max_arrived_frac``) and at I_p as
  ``rest_before_s`` earlier (``max_before_change_frac``).
- I_p: the latest earlier frame in which neither hand (with its forearm) covers the contact region
  around the tips, else (a hand that starts at the part) the smaller contact patch
  (``patch_frac``); the camera's motion between I_p and I_c, measured on the background, must stay
  within ``max_camera_rotation_deg`` and ``max_camera_shift_frac``.
- The VLM verifier (``verifier``) reviews the events this path keeps as it does the annotated
  path's (the stage runs it, ``verify.py``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

import cv2

from human2afford.config import KeyframesConfig, digest
from human2afford.geometry import dilate_ellipse
from human2afford.media import encode_rgb
from human2afford.motion import (CameraMotion, CameraPath, camera_motion, hand_similarity, max_channel_difference,
                                 moved_with)
from schemas import ClipRecord, HandAnnotation, KeyframeRecord
from stages.base import Backend, Reject
from stages.common import (ARM_TO_BORDER_FRAC, Hand, Intrinsics, arm_and_hand, hands_by_frame, intrinsics,
                           iter_rgb_frames, palm_px, read_rgb_frames, tips_hull)
from stages.keyframes.events import (SHAPE_JOINTS, TIP_IDS, earliest_frame, noise_raised_limits, pre_contact_candidates,
                                     runs_of, smooth)
from stages.vlm import DESCRIBED, described

if TYPE_CHECKING:
    from human2afford.handpose import HandEstimate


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


def sides_by_track(found: list[tuple[int, "HandEstimate"]]) -> list[tuple[int, "HandEstimate"]]:
    """The estimates with one side per track: its presence-weighted vote of P(right) over all its
    frames; of two tracks seen together that vote for the same side, the one less sure of it
    (P(right) nearer 0.5 from that side) takes the other. A per-frame side flickers on hands seen
    from the back or edge-on, and two hands with one side would be read as one hand jumping
    between them."""
    votes: dict[int, list[float]] = {}
    frames: dict[int, set[int]] = {}
    for f, est in found:
        w = max(float(est.score), 1e-3)
        votes.setdefault(est.track_id, [0.0, 0.0])
        votes[est.track_id][0] += w * float(est.side_score)
        votes[est.track_id][1] += w
        frames.setdefault(est.track_id, set()).add(f)
    p_right = {t: v[0] / v[1] for t, v in votes.items()}
    side = {t: "right" if p >= 0.5 else "left" for t, p in p_right.items()}
    for a in sorted(p_right):
        for b in sorted(p_right):
            if a < b and side[a] == side[b] and len(frames[a] & frames[b]) >= 2:
                weaker = min((a, b), key=lambda t: abs(p_right[t] - 0.5))
                side[weaker] = "left" if side[weaker] == "right" else "right"
    return [(f, replace(est, side=side[est.track_id])) for f, est in found]


@dataclass
class PixelEvent:
    side: str
    contact: int
    region: np.ndarray  # (H, W) bool at I_c
    pre: int | None = None
    verify_until: int | None = None  # the frame by which the hand has moved away, if it does
    estimated: bool = False  # the hands come from the estimator (not given)
    before: int | None = None  # estimated hands: a frame before I_p in which the object must look as at I_p
    # the evidence for the sample's confidence (KeyframeRecord), each in [0, 1]
    hand_evidence: float = 1.0
    grasp_evidence: float = 1.0
    camera_evidence: float = 1.0


ESTIMATE_SLACK_FRAC = 0.2  # palms by which an estimated hand may be wider than drawn
BORDER_FRAC = 0.2  # the camera's motion is measured first on this fraction of the frame along its edges


def border_band(shape: tuple[int, int], frac: float) -> np.ndarray:
    """(H, W) bool: the band ``frac`` of the height (and width) wide along the frame's edges."""
    h, w = shape
    band = np.ones(shape, bool)
    dy, dx = int(round(frac * h)), int(round(frac * w))
    band[dy:h - dy, dx:w - dx] = False
    return band


# grasp evidence: a grasp whose object could not be seen going with the hand (the region hidden,
# the hand lost) is kept on the strength of the hand's motion alone
UNVERIFIED_GRASP = 0.3
# the evidence is clear (1) at this many times the least that passes the test
CLEAR_EVIDENCE = 3.0

class PixelKeyframes(Backend):
    """Contact events from the hands' motion in the pixels; no depth. Hands come from the sidecar
    or from the hand estimator ``hand_model`` run at ``sample_fps``."""

    config: KeyframesConfig

    def setup(self) -> None:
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
        # given hands are the truth, frames without one have none; an estimator's gaps are
        # frames in which nobody knows where the hand was
        detected = None if record.hands else {side: set(by_frame) for side, by_frame in seen.items()}
        camera = CameraPath.measure(iter_rgb_frames(self.context, record, range(record.num_frames)),
                                    lambda f, shape: self._silhouettes(hands, f, shape, k))
        events = self._events(record, hands, camera, k,
                              seen_share=sum(map(len, seen.values())) * step / record.num_frames, detected=detected)
        frames = self._frames_needed(events)
        rgb = read_rgb_frames(self.context, record, frames)
        kept, dropped = [], []
        for e in events:
            why = (self._hand_seen(e, detected, step) or self._check(record, hands, e, rgb, k)
                   or self._still_before(hands, e, rgb, k, camera))
            (dropped if why else kept).append((e, why))
        if not kept:
            raise Reject(dropped[0][1])
        record_hands = self._record_hands(record, hands, [e for e, _ in kept])
        return [KeyframeRecord(
            **record.model_dump(exclude={"hands", "hands_source", *DESCRIBED}),
            **described(record, {}), hands=record_hands, hands_source=source,
            event_id=digest({"clip": record.clip_id, "side": e.side, "p": e.pre, "c": e.contact}),
            event_index=index, hand_side=e.side, pre_contact_frame=e.pre, contact_frame=e.contact,
            rgb_p=encode_rgb(rgb[e.pre]), rgb_c=encode_rgb(rgb[e.contact]),
            keyframe_source=self.name, hand_evidence=e.hand_evidence, grasp_evidence=e.grasp_evidence,
            camera_evidence=e.camera_evidence)
            for index, (e, _) in enumerate(kept)]

    # --- hands per frame -------------------------------------------------------------------
    def _hands(self, record: ClipRecord, k: Intrinsics) -> tuple[dict[str, dict[int, Hand]], str, int]:
        """({side: {frame: Hand}}, who produced them, how many frames were looked at)."""
        if record.hands:
            sides = sorted({a.side for a in record.hands})
            return {side: hands_by_frame(record, side) for side in sides}, record.hands_source, record.num_frames
        step = max(1, int(round(record.fps / self.config.sample_fps)))
        wanted = range(0, record.num_frames, step)
        found: dict[str, dict[int, Hand]] = {}
        for f, est in sorted(self._estimates(record, k, wanted), key=lambda fe: (fe[0], -fe[1].score)):
            found.setdefault(est.side, {}).setdefault(f, Hand(f, est.side, np.asarray(est.joints_cam, np.float64),
                                                              np.asarray(est.joints_uv, np.float64)))
        return found, self.config.hand_model.estimator, len(wanted)

    def _estimates(self, record: ClipRecord, k: Intrinsics, wanted: range) -> list[tuple[int, "HandEstimate"]]:
        """(frame, hand) for every metric hand the estimator found in the sampled frames, each with the
        side of its track (``sides_by_track``)."""
        estimator = self._estimator()
        found = [(f, est) for f, estimates in estimator.track(iter_rgb_frames(self.context, record, wanted), k.as_tuple())
                 for est in estimates if est.joints_cam is not None]
        return sides_by_track(found)

    # --- events ----------------------------------------------------------------------------
    def _events(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], camera: CameraPath, k: Intrinsics,
                seen_share: float, detected: dict[str, set[int]] | None) -> list[PixelEvent]:
        """Contact events of both hands (``hands`` with the gaps filled), I_p found where there is one
        (among the frames in which the estimator found the event's hand, ``detected``, when estimated)."""
        events = []
        for side, by_frame in hands.items():
            smoothed = smooth(by_frame, self.config.smooth_frames)
            contacts = set(self._contact_frames(smoothed, camera))
            if detected is not None and self.config.arrival_events:
                contacts |= set(self._arrival_frames(smoothed, camera, record.fps))
            for c in sorted(contacts):
                events.append(PixelEvent(side, c, self._region(by_frame[c], (record.height, record.width)),
                                         estimated=detected is not None))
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
            e.pre = self._pre_contact_frame(record, hands, e, k, None if detected is None else detected[e.side])
            if e.estimated and e.pre is not None and e.pre > 0:
                e.before = max(0, e.pre - max(2, int(round(self.config.rest_before_s * record.fps))))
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
        return [run[0] for run in runs_of(at_rest) if self._closed_before(hands, run[0], camera)]

    def _arrival_frames(self, hands: dict[int, Hand], camera: CameraPath, fps: float) -> list[int]:
        """Frames at which a travelling hand arrives: its fingertips' speed (camera motion out) has
        its lowest value within ``arrival_window_s`` either side, at most ``arrival_speed_frac`` of the
        fastest over the ``approach_s`` before, after the wrist covered ``approach_palms`` palm lengths
        in that time. A quick reach that closes on an object and takes it straight along (a cup slid
        away) never rests; it stops, for a frame or two, where it meets the object."""
        cfg = self.config
        frames = [f for f in sorted(hands) if f + 1 in hands]
        speed = {f: self._tip_motion(hands[f], hands[f + 1], camera) * fps for f in frames}
        half = max(1, int(round(cfg.arrival_window_s * fps)))
        back = max(2, int(round(cfg.approach_s * fps)))
        arrivals = []
        for f in frames:
            near = [speed[g] for g in range(f - half, f + half + 1) if g in speed]
            before = [g for g in range(f - back, f) if g in speed]
            if len(before) < back // 2 or speed[f] > min(near) or any(speed[g] == speed[f] for g in before[-1:]):
                continue
            peak = max(speed[g] for g in before)
            travel = sum(np.linalg.norm(camera.map(hands[g + 1].joints_uv[:1], g + 1, g)[0] - hands[g].joints_uv[0])
                         for g in before) / palm_px(hands[f])
            if speed[f] <= cfg.arrival_speed_frac * peak and travel >= cfg.approach_palms:
                arrivals.append(f)
        return arrivals

    def _rest_limits(self, hands: dict[int, Hand], camera: CameraPath) -> tuple[float, float]:
        """(tip motion in palms, mean shape change) a rest may show: the configured limits, or
        ``noise_factor`` times the joints' own noise floor when it is larger (the 10th percentile
        of the frame-to-frame changes: estimated or hand-labelled joints are never still)."""
        cfg = self.config
        changes = [(self._tip_motion(hands[f], hands[f + 1], camera),
                    float(np.mean(np.abs(shape_2d(hands[f + 1]) - shape_2d(hands[f])))))
                   for f in sorted(hands) if f + 1 in hands]
        return noise_raised_limits((cfg.rest_motion_frac, cfg.rest_shape_frac), changes, cfg.noise_factor, 5)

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
        frac = self.config.region_frac if frac is None else frac
        return tips_hull(hand_c.joints_uv[list(TIP_IDS)], shape, frac * palm_px(hand_c))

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
                           k: Intrinsics, detected: set[int] | None = None) -> int | None:
        """The latest frame before I_c with the contact region free of both hands and forearms;
        else, for a hand that starts at the part (a handle), the latest that leaves the contact
        patch (``patch_frac``) free, as the annotated path does. With estimated hands only frames in
        which the event's hand was found count (``detected``): where the estimator missed it, the
        hand may well cover the object."""
        cfg = self.config
        shape = (record.height, record.width)
        frames = [p for p in pre_contact_candidates(record, e.contact, cfg) if detected is None or p in detected]
        covers: dict[int, np.ndarray] = {}  # drawn once, as far back as a pass looks

        def covered(p: int, area: np.ndarray) -> bool:
            if p not in covers:
                covers[p] = self._silhouettes(hands, p, shape, k)
            return bool((covers[p] & area).any())

        if detected is not None:
            # an estimate's joints are off by a finger's width or two, and a hand an estimator found
            # only near the object may have touched it: the estimated hand must have been clearly
            # away, and a hand that starts at the part is not told apart from one holding it
            clear = self._region(hands[e.side][e.contact], shape, cfg.region_frac + cfg.estimated_clearance_frac)
            return next((p for p in frames if not covered(p, clear)), None)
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

    @staticmethod
    def _frames_needed(events: list[PixelEvent]) -> list[int]:
        frames = set()
        for e in events:
            if e.pre is not None:
                frames.update((e.pre, e.contact))
            if e.before is not None:
                frames.add(e.before)
            if e.verify_until is not None:
                frames.update((e.contact, e.verify_until))
                if e.pre is not None:
                    frames.add(e.pre)
        return sorted(frames)

    def _hand_seen(self, e: PixelEvent, detected: dict[str, set[int]] | None, step: int) -> str | None:
        """Estimated hands: the event's hand must have been found at I_c and in at least
        ``min_hand_seen_frac`` of the sampled frames from I_p to I_c (the rest were filled in); that
        share is its ``hand_evidence``. A hand seen in a few frames only is as likely a false
        detection (a face, a sleeve) as a hand."""
        if detected is None or e.pre is None:
            return None
        sampled = [f for f in range(e.pre, e.contact + 1) if f % step == 0]
        found = [f for f in sampled if f in detected[e.side]]
        e.hand_evidence = len(found) / max(1, len(sampled))
        if e.contact not in detected[e.side]:
            return f"the {e.side} hand was not found at contact (frame {e.contact}), only filled in between detections"
        if e.hand_evidence < self.config.min_hand_seen_frac:
            return (f"the {e.side} hand was found in only {e.hand_evidence:.0%} of the sampled frames between I_p "
                    f"(frame {e.pre}) and I_c (frame {e.contact}); at least {self.config.min_hand_seen_frac:.0%} needed")
        return None

    # --- checks on the pixels --------------------------------------------------------------
    def _check(self, record: ClipRecord, hands: dict[str, dict[int, Hand]], e: PixelEvent,
               rgb: dict[int, np.ndarray], k: Intrinsics) -> str | None:
        """Why the event is not a usable sample, or None."""
        cfg = self.config
        if e.pre is None:
            earliest = earliest_frame(record, e.contact, cfg.max_gap_s)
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
        # the person's own body sways and the objects move: the frame's border, where the scene
        # behind them shows, is measured first
        moved = camera_motion(grey[e.pre], grey[e.contact], background & border_band(shape, BORDER_FRAC), k.as_tuple())
        if not moved.points:
            moved = camera_motion(grey[e.pre], grey[e.contact], background, k.as_tuple())
        if moved.rotation_deg > cfg.max_camera_rotation_deg:
            return (f"the camera turned {moved.rotation_deg:.1f} deg between I_p (frame {e.pre}) and I_c "
                    f"(frame {e.contact}); at most {cfg.max_camera_rotation_deg:g} deg allowed")
        if moved.shift_px > cfg.max_camera_shift_frac * record.width:
            return (f"the camera moved: the background shifted {moved.shift_px:.0f} px between I_p (frame {e.pre}) "
                    f"and I_c (frame {e.contact}); at most {cfg.max_camera_shift_frac:.0%} of the width allowed")
        e.camera_evidence = 1.0 - 0.5 * max(moved.rotation_deg / cfg.max_camera_rotation_deg,
                                            moved.shift_px / (cfg.max_camera_shift_frac * record.width))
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
        bodies = self._bodies_at(hands, (p, c), shape, k, palm if e.estimated else None)
        ring = cv2.dilate(e.region.astype(np.uint8), np.ones((int(palm) | 1, int(palm) | 1), np.uint8)).astype(bool)
        ring &= ~e.region & ~bodies
        if ring.sum() < 50:
            return None
        before = rgb[p]
        if camera.homography is not None:
            before = cv2.warpPerspective(before, camera.homography, shape[::-1], borderMode=cv2.BORDER_REPLICATE)
        diff = max_channel_difference(rgb[c], before)
        inner = e.region & ~bodies
        if e.estimated and inner.sum() >= 20:
            arrived = float(np.mean(diff[inner] > cfg.change_tol))
            if arrived > cfg.max_arrived_frac:
                return (f"the object came with the hand: {arrived:.0%} of the contact region beside the hand looks "
                        f"different at I_c (frame {c}) than at I_p (frame {p}) (carried and set down, or held from "
                        "the start)")
        changed = float(np.mean(diff[ring] > cfg.change_tol))
        if changed > cfg.max_scene_change_frac:
            return (f"the object was not at rest before the grasp: around the fingertips {changed:.0%} of the scene "
                    f"changed between I_p (frame {p}) and I_c (frame {c}) (held or swung already?)")
        e.grasp_evidence *= 1.0 - 0.5 * changed / cfg.max_scene_change_frac  # a scene that changed is less sure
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
            if cfg.require_moved_with_hand:
                return (f"no grasp seen: after contact (frame {e.contact}) the {e.side} hand stays where it is to the "
                        "end of the clip, so the object is never seen to go with it")
            e.grasp_evidence = UNVERIFIED_GRASP
            return None  # at rest on the object to the end of the clip: the closed hand may hold it
        p, c, g = e.pre, e.contact, e.verify_until
        hand_c, hand_g = hands[e.side][c], hands[e.side].get(g)
        if hand_g is None:
            e.grasp_evidence = UNVERIFIED_GRASP
            return None
        shape = rgb[c].shape[:2]
        seen = e.region & ~self._bodies(hands, p, shape, k) & ~self._bodies(hands, g, shape, k)
        if seen.sum() >= 20:
            diff = max_channel_difference(rgb[g], rgb[p])
            changed = float(np.mean(diff[seen] > cfg.change_tol))
            if changed >= cfg.grasp_change_frac:
                e.grasp_evidence = min(1.0, changed / (CLEAR_EVIDENCE * cfg.grasp_change_frac))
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
                e.grasp_evidence = min(1.0, share / (CLEAR_EVIDENCE * cfg.grasp_follow_frac))
                return None
        if np.isnan(changed):
            e.grasp_evidence = UNVERIFIED_GRASP
            return None  # the region is hidden in I_p or in g: no evidence either way
        return (f"a touch, not a grasp: the hand left frame {c}'s contact and the object stayed ({changed:.0%} "
                f"of the contact region changed by frame {g}, nothing went along with the hand)")

    def _still_before(self, hands: dict[str, dict[int, Hand]], e: PixelEvent, rgb: dict[int, np.ndarray],
                      k: Intrinsics, camera: CameraPath) -> str | None:
        """Estimated hands: the object rested before the hand came. Around the contact (the
        clearance region, hands and forearms left out with some slack), I_p must look as the frame
        ``rest_before_s`` earlier did (at most ``max_before_change_frac`` of it changed), the camera's
        motion between them taken out: a thing already
        swung, squeezed or carried there (held from the start) changes."""
        if e.before is None:
            return None
        cfg = self.config
        p, q = e.pre, e.before
        shape = rgb[p].shape[:2]
        palm = palm_px(hands[e.side][e.contact])
        area = self._region(hands[e.side][e.contact], shape, cfg.region_frac + cfg.estimated_clearance_frac)
        bodies = self._bodies_at(hands, (p, q), shape, k, palm)
        seen = area & ~bodies
        if seen.sum() < 50:
            return None
        earlier = cv2.warpPerspective(rgb[q], camera.homography(q, p), shape[::-1], borderMode=cv2.BORDER_REPLICATE)
        changed = float(np.mean(max_channel_difference(rgb[p], earlier)[seen] > cfg.change_tol))
        if changed > cfg.max_before_change_frac:
            return (f"the object was moving before the hand reached it: {changed:.0%} of the scene around the contact "
                    f"changed between frames {q} and {p} (I_p) (held from the start, swung or carried?)")
        e.grasp_evidence *= 1.0 - 0.5 * changed / cfg.max_before_change_frac
        return None

    def _bodies_at(self, hands: dict[str, dict[int, Hand]], frames: tuple[int, ...], shape: tuple[int, int],
                   k: Intrinsics, estimate_palm: float | None = None) -> np.ndarray:
        """(H, W) bool: both hands with long forearms in any of ``frames``; for estimated hands
        (``estimate_palm``, their palm length in pixels) ``ESTIMATE_SLACK_FRAC`` palms wider, since an
        estimate's hand is drawn thinner than it is or off by a finger's width."""
        bodies = np.zeros(shape, bool)
        for f in frames:
            bodies |= self._bodies(hands, f, shape, k)
        if estimate_palm is not None:
            bodies = dilate_ellipse(bodies, max(1, int(round(ESTIMATE_SLACK_FRAC * estimate_palm))))
        return bodies

    def _bodies(self, hands: dict[str, dict[int, Hand]], f: int, shape: tuple[int, int], k: Intrinsics) -> np.ndarray:
        """Both hands with long forearms (to the image border, as arms are) at frame f."""
        return self._silhouettes(hands, f, shape, k, extra_margin_px=2, arm_length_frac=ARM_TO_BORDER_FRAC)

    @staticmethod
    def _record_hands(record: ClipRecord, hands: dict[str, dict[int, Hand]], events: list[PixelEvent]
                      ) -> list[HandAnnotation]:
        """Given hands as they came; estimated ones (gaps filled) for the frames the later stages
        look at: I_p to I_c, and on to where the hand moved away, at least a second on (the mask
        follows the object)."""
        if record.hands:
            return record.hands
        lo = min(e.pre for e in events)
        # and a second past contact: the mask compares I_c with where the hand has taken the object
        hi = max(max(e.verify_until or e.contact, e.contact + int(round(record.fps))) for e in events)
        out = [HandAnnotation(frame=f, side=side, joints_cam=h.joints_cam.ravel().tolist(),
                              joints_uv=h.joints_uv.ravel().tolist())
               for side, by_frame in hands.items() for f, h in by_frame.items() if lo <= f <= hi]
        return sorted(out, key=lambda a: (a.frame, a.side))
