"""The region operations the classical mask backends build on (DROID's mask reuses them): the
support plane, depth edges and components, mounts and faces, and what moved with the hand or
stayed after contact."""
from __future__ import annotations

import cv2
import numpy as np

from human2afford.config import MaskConfig
from human2afford.geometry import project
from human2afford.media import decode_depth, decode_rgb
from human2afford.motion import hand_similarity, moved_with
from schemas import DepthRecord
from stages.base import Reject
from stages.common import (ARM_TO_BORDER_FRAC, FINGER_RADIUS_M, Hand, Intrinsics, arm_and_hand, hands_by_frame,
                           palm_px, read_depth_frames, read_rgb_frames)

BODY_MARGIN_PX = 6  # pixels around the hand and forearm that the tests of what moved leave out


def body_mask(hand: Hand | None, shape: tuple[int, int], fx: float, margin_px: int = BODY_MARGIN_PX) -> np.ndarray:
    """(H, W) bool: the hand with a forearm to the image border (``stages.common.arm_and_hand``),
    ``margin_px`` wider."""
    return arm_and_hand(hand, shape, fx, FINGER_RADIUS_M, margin_px, ARM_TO_BORDER_FRAC)


def fit_support_plane(points: np.ndarray, inlier_m: float, iters: int, rng: np.random.Generator,
                      in_front: tuple[np.ndarray, float] | None = None) -> np.ndarray:
    """RANSAC plane over (N, 3) points -> (4,) [n, d] with n . x + d = height above the plane,
    oriented so that the camera (origin) is on the positive side. With ``in_front = (p, h)`` only
    planes that the point p (3,) stands at least h metres in front of are considered."""
    # the candidates' triples drawn at once; a triple that repeats a point is collinear, dropped below
    a, b, c = np.moveaxis(points[rng.integers(0, len(points), (iters, 3))], 1, 0)  # (iters, 3) each
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm >= 1e-9
    n = n[ok] / norm[ok, None]
    planes = np.concatenate([n, -np.einsum("ij,ij->i", n, a[ok])[:, None]], axis=1)
    planes[planes[:, 3] <= 0] *= -1  # :func:`_oriented`, for all of them
    if in_front is not None:
        planes = planes[planes[:, :3] @ in_front[0] + planes[:, 3] >= in_front[1]]
    if not len(planes):
        raise Reject("mask: no support plane found in the depth")
    # all candidates' inliers counted in one (N, 3) x (3, K) product; argmax takes the first best
    counts = np.count_nonzero(np.abs(points @ planes[:, :3].T + planes[:, 3]) < inlier_m, axis=0)
    best = planes[int(np.argmax(counts))]
    inliers = points[np.abs(points @ best[:3] + best[3]) < inlier_m]
    centroid = inliers.mean(axis=0)  # refine by least squares on the inliers
    centred = inliers - centroid
    n = np.linalg.eigh(centred.T @ centred)[1][:, 0]  # the 3x3 scatter, not an (N, N) SVD
    refined = _oriented(np.append(n, -float(n @ centroid)))
    if in_front is not None and in_front[0] @ refined[:3] + refined[3] < in_front[1]:
        return best
    return refined


def _oriented(plane: np.ndarray) -> np.ndarray:
    return plane if plane[3] > 0 else -plane


def depth_edges(depth: np.ndarray, jump_m: float) -> np.ndarray:
    """(H, W) bool: the far side of every jump between neighbours larger than ``jump_m`` (or 3 % of
    the depth). The near side keeps its pixels: at an occluding boundary they are the object's."""
    edges = np.zeros(depth.shape, bool)
    for axis in (0, 1):
        a = np.take(depth, range(depth.shape[axis] - 1), axis)
        b = np.take(depth, range(1, depth.shape[axis]), axis)
        jump = np.abs(a - b) > np.maximum(jump_m, 0.03 * np.minimum(a, b))
        a_far, b_far = jump & (a > b), jump & (b > a)
        if axis == 0:
            edges[:-1] |= a_far
            edges[1:] |= b_far
        else:
            edges[:, :-1] |= a_far
            edges[:, 1:] |= b_far
    return edges


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill enclosed holes of a (H, W) bool mask."""
    m = mask.astype(np.uint8)
    padded = np.pad(m, 1)
    flood = padded.copy()
    cv2.floodFill(flood, None, (0, 0), 1)
    holes = flood[1:-1, 1:-1] == 0
    return mask | holes


def touched_component(candidate: np.ndarray, area: np.ndarray, points: np.ndarray, tips: np.ndarray,
                      reach_m: float, tips_px: np.ndarray | None = None, behind_m: float = 0.0) -> np.ndarray | None:
    """Of the 4-connected components of ``candidate`` seen inside ``area``, the one the fingertips
    (T, 3) touch: smallest sum of the two nearest tips' 3-D distances to its (H, W, 3) points, both
    within ``reach_m``. With ``tips_px`` (T, 2) pixels, a tip that the component hides (its pixel on
    the component, the tip up to ``behind_m`` behind the surface there: a grasp on the far side)
    counts as just within reach. None when no component is that close (the object is hidden)."""
    count, labels = cv2.connectedComponents(candidate.astype(np.uint8), connectivity=4)
    hidden_by = np.zeros(len(tips), int)
    if tips_px is not None:
        h, w = candidate.shape
        for i, ((u, v), t) in enumerate(zip(np.rint(tips_px).astype(int), tips)):
            if 0 <= u < w and 0 <= v < h and 0 < t[2] - points[v, u, 2] <= behind_m:
                hidden_by[i] = labels[v, u]
    best, best_cost = None, np.inf
    for label in np.unique(labels[area & candidate]):
        if label == 0:
            continue
        pts = points[labels == label]
        pts = pts[:: max(1, len(pts) // 3000)]
        dists = sorted(min(float(np.min(np.linalg.norm(pts - t, axis=1))),
                           0.95 * reach_m if hidden_by[i] == label else np.inf) for i, t in enumerate(tips))
        cost = dists[0] + dists[1]
        if dists[1] <= reach_m and cost < best_cost:
            best, best_cost = labels == label, cost
    return best


def _floats(heights: np.ndarray, above_m: float) -> bool:
    """Whether a region whose points stand ``heights`` (N,) metres above the support does not reach
    down to it (its lowest points, the 2nd percentile, are ``above_m`` up): a part held by something."""
    return len(heights) > 0 and float(np.percentile(heights, 2)) >= above_m


def near_components(candidate: np.ndarray, points: np.ndarray, region: np.ndarray, within_m: float, fx: float,
                    accept=None) -> np.ndarray:
    """(H, W) bool: the 4-connected components of ``candidate`` with a 3-D point (``points`` (H, W, 3))
    within ``within_m`` of one of ``region``'s, and that ``accept(component mask)`` (when given);
    ``fx`` pixels bounds how far in the image such a component can be."""
    from scipy.spatial import cKDTree

    ref = points[region]
    if len(ref) == 0 or not candidate.any():
        return np.zeros(region.shape, bool)
    tree = cKDTree(ref[:: max(1, len(ref) // 4000)])
    count, labels, stats, _ = cv2.connectedComponentsWithStats(candidate.astype(np.uint8), connectivity=4)
    # a component within_m away in 3-D comes within this many pixels of the region in the image
    reach = int(np.ceil(fx * within_m / max(float(ref[:, 2].min()), 0.05))) + 2
    zone = cv2.dilate(region.astype(np.uint8), np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)).astype(bool)
    out = np.zeros(region.shape, bool)
    for label in np.unique(labels[zone & candidate]):
        x, y, w, h, area = stats[label]
        if label == 0 or area < 5:
            continue
        window = (slice(y, y + h), slice(x, x + w))
        part = labels[window] == label
        pts = points[window][part]
        if float(tree.query(pts[:: max(1, len(pts) // 2000)], k=1)[0].min()) > within_m:
            continue
        full = np.zeros(region.shape, bool)
        full[window] = part
        if accept is None or accept(full):
            out |= full
    return out

def mounting_face(face: np.ndarray, handle: np.ndarray, px: int, points: np.ndarray | None = None,
                  plane: np.ndarray | None = None, k: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """(H, W) bool: the 4-connected components of ``face`` (the pixels on the plane a handle stands
    out of) that the handle is mounted on: with the handle's (H, W, 3) ``points``, the ``plane``
    [n, d] and intrinsics ``k`` given, those that hold the feet of the handle's points on the plane
    (seen from above, a bar standing out of a drawer front overlaps the front below it in the image);
    else those within ``px`` pixels of ``handle``. Its edges are depth jumps (a front stands proud of
    the cabinet, a gap runs around it), so the cabinet face and the other drawers' fronts are other
    components."""
    count, labels = cv2.connectedComponents(face.astype(np.uint8), connectivity=4)
    if points is not None and plane is not None and k is not None:
        pts = points[handle]
        feet = pts - (pts @ plane[:3] + plane[3])[:, None] * plane[:3]
        uv = np.rint(project(feet, *k)).astype(int)
        h, w = face.shape
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        votes = np.bincount(labels[uv[ok, 1], uv[ok, 0]], minlength=count)
        votes[0] = 0
        if votes.sum() >= 10:
            return np.isin(labels, np.nonzero(votes >= 0.25 * votes.max())[0])
    near = cv2.dilate(handle.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)
    keep = np.unique(labels[near & face])
    return np.isin(labels, keep[keep > 0])


def without_thin_strips(face: np.ndarray, px: int) -> np.ndarray:
    """(H, W) bool: ``face`` opened by a (2 px + 1)-square, so that strips narrower than that no
    longer join its parts: where another surface crosses the face's plane (the counter in front
    of a cabinet, along its foot) a thin band of it lies on that plane too and would join two
    doors or drawer fronts that only a gap separates otherwise. The result lies within ``face``."""
    if px <= 0:
        return face
    kernel = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.morphologyEx(face.astype(np.uint8), cv2.MORPH_OPEN, kernel).astype(bool)


def _distance_to(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32: pixels to the nearest pixel of ``mask`` (large everywhere when it is empty)."""
    if not mask.any():
        return np.full(mask.shape, np.inf, np.float32)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)


def _large_parts(mask: np.ndarray, min_px: float) -> np.ndarray:
    """(H, W) bool: the 4-connected components of ``mask`` with at least ``min_px`` pixels."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=4)
    big = np.nonzero(stats[:, cv2.CC_STAT_AREA] >= min_px)[0]
    return np.isin(labels, big[big > 0])


def lifted_part(seen: np.ndarray, height: np.ndarray, went: np.ndarray, still: np.ndarray,
                margin_m: float, still_frac: float = 0.2, below_frac: float = 0.9) -> np.ndarray | None:
    """(H, W) bool: the part of the region that the grasp lifts off the rest, or None when the
    region does not come apart so. ``seen`` (H, W) bool is the region where the hand hides it in
    neither frame, ``went`` / ``still`` the pixels that moved with the hand after contact / stayed
    (:func:`moved_with_hand`, :func:`stayed_after_contact`), ``height`` (H, W) metres above the
    support. A lifted part rests on top of what stays (a lid on its pot), so it is what stands at
    least as high as nearly all the moved pixels (their 5th percentile, less ``margin_m``), and the cut counts only when at
    least ``still_frac`` of the seen region stayed and ``below_frac`` of that lies below the cut.
    A door that swings stays still along its hinge, at every height; a mug lifted by its handle
    moves at every height; neither comes apart."""
    moved, stayed = went & seen, still & seen
    if moved.sum() < 30 or stayed.sum() < still_frac * seen.sum():
        return None
    cut = float(np.percentile(height[moved], 5)) - margin_m
    if np.count_nonzero(height[stayed] < cut) < below_frac * stayed.sum():
        return None
    return height >= cut


def grow_into(region: np.ndarray, allowed: np.ndarray, px: int) -> np.ndarray:
    """Extend ``region`` into ``allowed`` pixels connected to it within ``px`` pixels (hysteresis:
    the object's lowest rim stands less than ``min_height`` above the table)."""
    near = cv2.dilate(region.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)
    grown = region | (allowed & near)
    count, labels = cv2.connectedComponents(grown.astype(np.uint8), connectivity=4)
    keep = np.unique(labels[region])
    return np.isin(labels, keep[keep > 0])


def moved_with_hand(context, cfg: MaskConfig, record: DepthRecord, hand_c: Hand, k: Intrinsics,
                    arrived: bool = False) -> np.ndarray | None:
    """(H, W) bool at I_c: the pixels that move with the hand after contact (the hand's own
    similarity motion carries them onto matching colour in a later frame g, and the image
    there changed, so they are not static background), hand and forearm left out. None when
    the hand does not move far enough within a second. ``arrived``: also the image where they
    land changed (``motion.moved_with``): without it the background just ahead of the lifted
    object passes too (see ``MotionGrabCutMask``)."""
    later = _hand_motion_after(cfg, record, hand_c)
    if later is None:
        return None
    g, m, hand_g = later
    rgb_c = decode_rgb(record.rgb_c)
    h, w = rgb_c.shape[:2]
    went = moved_with(rgb_c, read_rgb_frames(context, record, [g])[g], m, cfg.motion_match_tol, cfg.motion_change_tol,
                      arrived)
    body = body_mask(hand_c, (h, w), k.fx) | body_mask(hand_g, (h, w), k.fx)
    out = cv2.morphologyEx((went & ~body).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return out.astype(bool) if out.sum() >= 20 else None


def _hand_motion_after(cfg: MaskConfig, record: DepthRecord, hand_c: Hand):
    """(frame g, 2x3 similarity I_c -> g of the hand, the hand at g): g is the first frame within a
    second after contact by which the hand has moved ``motion_shift_frac`` palm lengths (else the
    last one, where it moved half that). None when the hand moves less."""
    c = record.contact_frame
    hands = hands_by_frame(record, record.hand_side)
    palm = palm_px(hand_c)
    later = [f for f in sorted(hands) if c < f <= c + int(round(record.fps))]
    shifts = {f: float(np.median(np.linalg.norm(hands[f].joints_uv - hand_c.joints_uv, axis=1))) for f in later}
    far = [f for f in later if shifts[f] >= cfg.motion_shift_frac * palm]
    g = far[0] if far else (later[-1] if later and shifts[later[-1]] >= 0.5 * cfg.motion_shift_frac * palm else None)
    if g is None:
        return None
    m = hand_similarity(hand_c.joints_uv, hands[g].joints_uv)
    return None if m is None else (g, m, hands[g])


STILL_SHIFT_PX = 2  # a surface that stayed may look shifted by this much (a hand-held camera's shake)


def stayed_after_contact(context, cfg: MaskConfig, record: DepthRecord, hand_c: Hand,
                         k: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(still, changed, body), (H, W) bool at I_c: the pixels whose depth stayed (within
    ``still_depth_m`` or 1 %, anywhere within ``STILL_SHIFT_PX``) by the frame g in which the hand
    has moved on (:func:`moved_with_hand`'s), those whose depth changed, and the hand and forearm
    in I_c or in g (neither). Depth, not colour: a plain surface that moves keeps its colour. By
    g a door has swung open enough that only a strip along its hinge stays, and not so far that
    it hides the door beside it. None when the hand does not move, or when the clip has no sensor
    depth (a depth model gave I_p's and I_c's only: no later frame's depth to compare)."""
    later = _hand_motion_after(cfg, record, hand_c)
    if later is None or record.depth_c is None or record.depth_uri is None:
        return None
    g, _, hand_g = later
    depth_c = decode_depth(record.depth_c)
    h, w = depth_c.shape
    depth_g = read_depth_frames(context, record, [g])[g]
    body = body_mask(hand_c, (h, w), k.fx) | body_mask(hand_g, (h, w), k.fx)
    same = _same_depth(depth_c, depth_g, cfg.still_depth_m, STILL_SHIFT_PX) & ~body
    return same, (depth_c > 0) & (depth_g > 0) & ~same & ~body, body


def _same_depth(depth_a: np.ndarray, depth_b: np.ndarray, tol_m: float, px: int) -> np.ndarray:
    """(H, W) bool: known pixels of ``depth_a`` (metres) that ``depth_b`` matches within ``px``
    pixels (within ``tol_m`` or 1 % of the depth)."""
    b = np.pad(depth_b, px, mode="edge")
    tol = np.maximum(tol_m, 0.01 * depth_a)
    h, w = depth_a.shape
    out = np.zeros((h, w), bool)
    for dy in range(2 * px + 1):
        for dx in range(2 * px + 1):
            shifted = b[dy:dy + h, dx:dx + w]
            out |= (shifted > 0) & (np.abs(shifted - depth_a) < tol)
    return out & (depth_a > 0)
