"""Track object points from I_p to I_c.

``lk``: points sampled on the object in I_p (corners first, then a grid) are followed frame by frame
with pyramidal Lucas-Kanade and a forward-backward check. Points that fail the check, or that the
hand covers in the new frame, follow a motion model instead: the object's motion since I_p
(identity, a translation, a similarity or a homography, whichever the points still seen support).
(``cotracker3``, a model backend, is in stages/track_models.py.)
"""
from __future__ import annotations

import cv2
import numpy as np

from human2afford.config import TrackConfig
from human2afford.geometry import Box, median
from human2afford.media import decode_depth, decode_mask
from schemas import PoseRecord, TrackRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import (hand_silhouette_box, hands_by_frame, intrinsics, iter_depth_frames, iter_rgb_frames,
                           sample_with_the_grasp)
from stages.track_models import CoTracker3Track, SpaTrackerTrack

REGISTRY = Registry("track")


def fit_motion(src: np.ndarray, dst: np.ndarray, tol_px: float, previous: np.ndarray, min_points: int,
               extent: np.ndarray, min_points_rich: int) -> np.ndarray:
    """3x3 transform mapping src -> dst (N, 2 pixels) for the object's points.

    Candidates, simplest first: the previous frame's motion (identity at the start: a static object,
    the usual case before contact), identity, a translation, a similarity when the points still
    span half the object's major ``extent`` (2,) (standard deviations, pixels, of all its points:
    a cluster at one end extrapolates rotation and scale badly), and a homography when they span
    half of both axes (>= 12 points). A later candidate replaces the best so far only when it
    explains at least ``min_points`` points within ``tol_px`` (``min_points_rich`` for the
    similarity and the homography) and 10 % more than the best: a few points dragged along by a
    passing hand would otherwise bend the motion of the whole object."""
    candidates = [previous, np.eye(3)]
    if len(src) >= min_points:
        shift = median(dst - src, axis=0)
        candidates.append(np.array([[1, 0, shift[0]], [0, 1, shift[1]], [0, 0, 1]], np.float64))
        spread = point_extent(src)
        if spread[1] >= 0.5 * extent[1]:
            a, _ = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=tol_px)
            if a is not None:
                candidates.append(np.vstack([a, [0, 0, 1]]))
        if len(src) >= 12 and spread[0] >= max(10.0, 0.5 * extent[0]) and spread[1] >= 0.5 * extent[1]:
            h, _ = cv2.findHomography(src, dst, cv2.RANSAC, tol_px)
            if h is not None:
                candidates.append(h)
    best, best_support = previous, _support(previous, src, dst, tol_px)
    for i, m in enumerate(candidates[1:], start=1):
        support = _support(m, src, dst, tol_px)
        needed = min_points if i <= 2 else max(min_points, min_points_rich)
        if support >= needed and support > 1.1 * best_support:
            best, best_support = m, support
    return best


def point_extent(pts: np.ndarray) -> np.ndarray:
    """(2,) standard deviations (minor, major) of (N, 2) points, pixels."""
    if len(pts) < 2:
        return np.zeros(2)
    centred = pts.T.astype(np.float64)  # np.cov's own steps, without its argument handling (once a frame)
    centred -= centred.mean(axis=1)[:, None]
    cov = centred @ centred.T
    cov *= np.true_divide(1, len(pts) - 1)
    return np.sqrt(np.maximum(np.linalg.eigvalsh(cov), 0))


def _support(m: np.ndarray, src: np.ndarray, dst: np.ndarray, tol_px: float) -> int:
    if not len(src):
        return 0
    return int(np.count_nonzero(np.linalg.norm(apply_motion(m, src) - dst, axis=1) < tol_px))


class ObjectMotion:
    """The object's motion since I_p (3x3, pixels), refitted each frame from the points still seen.

    ``start`` (N, 2) are the points in I_p; their spread and the support the richer models need are
    fixed for the whole track, so they are worked out once here."""

    def __init__(self, start: np.ndarray, cfg: TrackConfig):
        self.start = start
        self.cfg = cfg
        self.extent = point_extent(start)
        self.min_points_rich = int(np.ceil(cfg.rich_motion_fraction * len(start)))
        self.matrix = np.eye(3)

    def update(self, seen: np.ndarray, now: np.ndarray) -> np.ndarray:
        """Refit from the seen (N,) bool points' positions ``now`` (N, 2); returns where the motion
        puts every start point, (N, 2)."""
        self.matrix = fit_motion(self.start[seen], now[seen], self.cfg.motion_tol_px, self.matrix,
                                 self.cfg.min_motion_points, self.extent, self.min_points_rich)
        return apply_motion(self.matrix, self.start)


def apply_motion(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), h).reshape(-1, 2).astype(np.float32)


def sample_at(image: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Values of a (H, W) image at the nearest pixels of (N, 2) points (clipped to the image)."""
    iu, iv = _nearest_pixels(pts, image.shape[:2])
    return image[iv, iu]


def sample_box(box: Box | None, pts: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(N,) bool: :func:`sample_at` of the (H, W) image that is ``box``'s patch, False elsewhere."""
    if box is None:
        return np.zeros(len(pts), bool)
    y0, x0, patch = box
    iu, iv = _nearest_pixels(pts, shape)
    iu, iv = iu - x0, iv - y0
    inside = (iu >= 0) & (iu < patch.shape[1]) & (iv >= 0) & (iv < patch.shape[0])
    out = np.zeros(len(pts), bool)
    out[inside] = patch[iv[inside], iu[inside]]
    return out


def _nearest_pixels(pts: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) int pixel columns and rows nearest to (N, 2) points, clipped to a (H, W) image."""
    h, w = shape
    return np.clip(np.rint(pts[:, 0]).astype(int), 0, w - 1), np.clip(np.rint(pts[:, 1]).astype(int), 0, h - 1)


@REGISTRY.register("lk")
class LucasKanadeTrack(Backend):
    """Occlusion evidence per frame: the hand drawn from its joints (where annotated) and, with
    per-frame sensor depth, anything that comes in front of a point (an arm, a sleeve)."""

    config: TrackConfig

    def process(self, record: PoseRecord) -> list[TrackRecord]:
        cfg = self.config
        k = intrinsics(record)
        p, c = record.pre_contact_frame, record.contact_frame
        if c - p > cfg.max_frames_chained:
            raise Reject(f"track: {c - p} frames between I_p and I_c; at most {cfg.max_frames_chained} tracked")
        cv2.setRNGSeed(cfg.seed)  # OpenCV's RANSAC draws from its global RNG: same input, same tracks
        hands = hands_by_frame(record, record.hand_side)
        steps = sorted({*range(p, c + 1, cfg.frame_step), c})
        frames = iter_rgb_frames(self.context, record, steps)
        depths = iter_depth_frames(self.context, record, steps) if record.depth_uri and record.depth_p else None
        _, first = next(frames)
        if depths is not None:
            next(depths)
        prev = cv2.cvtColor(first, cv2.COLOR_RGB2GRAY)
        start = sample_with_the_grasp(prev, decode_mask(record.mask_p), hands.get(c), cfg.num_points, cfg.seed)
        if len(start) == 0:
            raise Reject("track: no object points to track (empty mask)")
        z_start = sample_at(decode_depth(record.depth_p), start) if record.depth_p is not None else None
        pts, lost, motion = start.copy(), np.zeros(len(start), bool), ObjectMotion(start, cfg)
        for f, rgb in frames:
            gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            covered = self._near_hand(hands.get(f), gray.shape, k.fx)
            depth = next(depths)[1] if depths is not None else None
            pts, lost = self._step(prev, gray, pts, lost, motion, covered, depth, z_start)
            prev = gray
        return [TrackRecord.extend(record, track_points_p=start.ravel().tolist(),
                            track_points_c=pts.ravel().tolist(), track_occluded=lost.tolist(),
                            track_source=self.name)]

    def _near_hand(self, hand, shape: tuple[int, int], fx: float) -> Box | None:
        """Where LK cannot be trusted for the hand's sake, as a box of the image (``sample_box``):
        the hand (widened by ``hand_clearance_m``) and half an LK window around it. A window that
        sees part of a moving hand follows the hand: on a thin handle next to the fingers every
        point would be dragged. None: no hand."""
        if hand is None:
            return None
        half = self.config.win_px // 2
        y0, x0, patch = hand_silhouette_box(hand, shape, fx, self.config.finger_radius_m,
                                            self.config.hand_clearance_m, pad_px=max(half, 0))
        if half >= 1:  # the box has room for the widening: the same pixels as a whole frame's
            patch = cv2.dilate(patch.view(np.uint8), np.ones((2 * half + 1, 2 * half + 1), np.uint8)).view(bool)
        return y0, x0, patch

    def _step(self, prev: np.ndarray, gray: np.ndarray, pts: np.ndarray, lost: np.ndarray,
              motion: ObjectMotion, covered: Box | None, depth: np.ndarray | None, z_start: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """One frame. LK moves each point on where the forward-backward check passes and nothing
        covers it; the object's ``motion`` since I_p, refitted to those points, moves the others,
        and the LK points that disagree with it (dragged along by an occluder). A point once
        ``lost`` (N,) follows the motion from then on: LK restarted from a guessed position behind
        a hand locks onto the hand. Returns new (N, 2) points and (N,) lost."""
        cfg = self.config
        lk = dict(winSize=(cfg.win_px, cfg.win_px), maxLevel=cfg.pyramid_levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        # LK only for the points still followed (a lost point's flow would be thrown away), and
        # the backward check only where the forward flow converged: the same result, less work
        nxt, good = pts.copy(), np.zeros(len(pts), bool)
        live = np.flatnonzero(~lost)
        if len(live):
            fwd, st, _ = cv2.calcOpticalFlowPyrLK(prev, gray, pts[live].reshape(-1, 1, 2), None, **lk)
            fwd, ok = fwd.reshape(-1, 2), st.ravel() == 1
            nxt[live] = fwd
            if ok.any():
                back, st_b, _ = cv2.calcOpticalFlowPyrLK(gray, prev, fwd[ok].reshape(-1, 1, 2), None, **lk)
                fb_ok = (st_b.ravel() == 1) & (np.linalg.norm(back.reshape(-1, 2) - pts[live][ok], axis=1) < cfg.fb_max_px)
                good[live[ok]] = fb_ok
        occluded = sample_box(covered, nxt, gray.shape) | sample_box(covered, pts, gray.shape)
        if depth is not None:  # something in front of the point now, where it was or where LK took it
            for where in (pts, nxt):  # (LK drags points along the edge of a hand that comes in front)
                z_now = sample_at(depth, where)
                occluded |= (z_start > 0) & (z_now > 0) & (z_now < z_start - cfg.occlusion_depth_m)
        seen = good & ~occluded & ~lost
        predicted = motion.update(seen, nxt)
        seen &= np.linalg.norm(nxt - predicted, axis=1) < cfg.motion_tol_px
        out = np.where(seen[:, None], nxt, predicted)
        return out.astype(np.float32), ~seen


class TrackStage(Stage):
    name = "track"
    config_model = TrackConfig
    input_model = PoseRecord
    output_model = TrackRecord
    registry = REGISTRY

# model backends (after the offline one: ``auto`` never reaches them; name them in the config)
REGISTRY.register("cotracker3")(CoTracker3Track)
REGISTRY.register("spatracker")(SpaTrackerTrack)
