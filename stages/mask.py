"""The grasped object's mask in I_p.

``depth-grabcut`` (classical, offline): fit the support plane to I_p's depth by RANSAC, keep what
stands above it, cut at depth discontinuities, and take the connected region that two of the
fingertips at I_c reach (projected into I_p: the camera is taken as static between I_p and I_c,
as in the paper). A region larger than anything a hand grasps whole is a fixture (a cabinet): its
handle is what stands out of the face around the grasp (a plane the grasp is in front of), and the
mask is the rigid thing that moves with the grasp: the handle with the part of that face it is
mounted on (the drawer front, cut from the cabinet at the depth jumps around it). The
region then grows into its low rim, and GrabCut on colour decides only the pixels whose depth is
unknown. The hand, seen in I_p, is always excluded.

``motion-grabcut`` (no depth): GrabCut on I_p's colour, seeded where the fingertips close at I_c
and by the object's own motion after contact: points around the tips that move away with the hand
give the object's motion, and the pixels of I_c that this motion carries onto matching pixels of a
later frame while the background there changed are the object. The hand (and forearm) is excluded.
(GroundingDINO + SAM2 registers here as a further backend.)
"""
from __future__ import annotations

import cv2
import numpy as np

from human2afford.config import MaskConfig
from human2afford.geometry import TIPS, depth_to_points, hand_mask, project
from human2afford.media import decode_depth, decode_rgb, encode_mask
from human2afford.motion import hand_similarity, moved_with
from schemas import DepthRecord, MaskRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import (Hand, Intrinsics, arm_and_hand, hands_by_frame, intrinsics, palm_px, read_depth_frames,
                           read_rgb_frames)

REGISTRY = Registry("mask")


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
    body = arm_and_hand(hand_c, (h, w), k.fx, 0.008, 6, 6.0) | arm_and_hand(hand_g, (h, w), k.fx, 0.008, 6, 6.0)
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
    it hides the door beside it. None when the hand does not move."""
    later = _hand_motion_after(cfg, record, hand_c)
    if later is None or record.depth_c is None:
        return None
    g, _, hand_g = later
    depth_c = decode_depth(record.depth_c)
    h, w = depth_c.shape
    depth_g = read_depth_frames(context, record, [g])[g]
    body = arm_and_hand(hand_c, (h, w), k.fx, 0.008, 6, 6.0) | arm_and_hand(hand_g, (h, w), k.fx, 0.008, 6, 6.0)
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


@REGISTRY.register("depth-grabcut")
class DepthGrabCutMask(Backend):
    config: MaskConfig
    _after_key: tuple | None = None  # the record whose motion after contact _after_value holds
    _after_value: tuple = (None, None)

    def unsupported(self, record: DepthRecord) -> str | None:
        return None if record.depth_p is not None else "needs depth"

    def process(self, record: DepthRecord) -> list[MaskRecord]:
        cfg = self.config
        k = intrinsics(record)
        depth = decode_depth(record.depth_p)
        hand_p = self._hand_pixels(record, k, record.pre_contact_frame, depth.shape)
        points = depth_to_points(depth, *k.as_tuple())
        height = self._height_above_support(points, depth, hand_p)
        free = (depth > 0) & ~hand_p & ~depth_edges(depth, cfg.edge_jump_m)
        tips = self._tips_at_contact(record)
        grasp = self._grasp_area(tips, k, depth.shape)
        candidate = free & (height > cfg.min_height_m)
        region = touched_component(candidate, grasp, points, tips, cfg.reach_m,
                                   project(tips, *k.as_tuple()), cfg.behind_m)
        if region is None:
            raise Reject("mask: no object above the support surface where the fingertips close (hidden or absent in I_p)")
        region, height = self._with_what_it_is_part_of(region, candidate, points, free, grasp, tips, height, k, record)
        region = grow_into(region, free & (height > cfg.grow_height_m), cfg.grow_px)
        region = self._refine(region, depth, height, hand_p, decode_rgb(record.rgb_p))
        return [MaskRecord.extend(record, mask_p=encode_mask(region), mask_source=self.name)]

    def _hand_pixels(self, record: DepthRecord, k: Intrinsics, frame: int, shape) -> np.ndarray:
        hand = hands_by_frame(record, record.hand_side).get(frame)
        if hand is None:
            return np.zeros(shape, bool)
        return hand_mask(hand.joints_uv, hand.joints_cam, shape, k.fx, margin_px=3)

    def _height_above_support(self, points: np.ndarray, depth: np.ndarray, hand_p: np.ndarray) -> np.ndarray:
        """(H, W) metres above the dominant plane (the table), 0 where depth is unknown."""
        usable = (depth > 0) & ~hand_p
        if usable.sum() < 100:
            raise Reject("mask: too little valid depth in the pre-contact frame")
        plane = self._fit_plane(points[usable])
        height = points @ plane[:3] + plane[3]
        height[depth <= 0] = 0.0
        return height

    def _fit_plane(self, pts: np.ndarray, in_front: tuple[np.ndarray, float] | None = None) -> np.ndarray:
        rng = np.random.default_rng(self.config.seed)
        sample = pts[rng.choice(len(pts), min(len(pts), 4000), replace=False)]
        return fit_support_plane(sample, self.config.plane_inlier_m, self.config.ransac_iters, rng, in_front)

    def _tips_at_contact(self, record: DepthRecord) -> np.ndarray:
        hand_c = hands_by_frame(record, record.hand_side).get(record.contact_frame)
        if hand_c is None:
            raise Reject("mask: no hand at the contact frame to locate the grasped object")
        return hand_c.joints_cam[list(TIPS.values())]

    def _grasp_area(self, tips: np.ndarray, k: Intrinsics, shape) -> np.ndarray:
        """(H, W) bool: the image area the thumb/index/middle tips enclose, slightly dilated."""
        tips_uv = project(tips, *k.as_tuple())
        area = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(area, cv2.convexHull(np.rint(tips_uv).astype(np.int32)), 1)
        r = max(2, int(round(k.fx * self.config.seed_radius_m / max(float(tips[:, 2].mean()), 0.05))))
        return cv2.dilate(area, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))).astype(bool)

    def _with_what_it_is_part_of(self, region: np.ndarray, candidate: np.ndarray, points: np.ndarray,
                                 free: np.ndarray, grasp: np.ndarray, tips: np.ndarray, height: np.ndarray,
                                 k: Intrinsics, record: DepthRecord) -> tuple[np.ndarray, np.ndarray]:
        """The rigid thing that moves with the grasp, from the region the fingertips touch. A region
        that floats above the support (a handle whose mounts the hand or the object itself hides) is
        part of what stands within ``mount_m`` of it: a fixture, whose handle and front are peeled
        off (:meth:`_peel_supporting_face`), or the object it belongs to (a mug's body). A region
        that stands on the support takes the floating parts within ``attach_m`` of it (its handle,
        cut off by depth jumps). Either may be mounted on the support surface itself, when that is a
        drawer front filling the view (:meth:`_moving_mount`). What the grasp lifts off the rest of
        the region (:meth:`_lifted_off`: a lid off its pot) is the part, before any of that. The
        forearm in I_p is never a part."""
        cfg = self.config
        others = candidate & ~region & ~self._arm_pixels(record, k, region.shape)
        floats = _floats(height[region], cfg.float_m)
        if floats:
            region = region | near_components(others, points, region, cfg.mount_m, k.fx)
        lifted, lifted_height = self._lifted_off(region, height, record, k)
        if lifted is not region:  # what the grasp lifts off the rest (a lid off its pot) is no fixture
            return lifted, lifted_height
        peeled, peeled_height = self._peel_supporting_face(region, points, free, grasp, tips, height, k)
        if peeled is not region:
            return self._fixture_part_that_moves(peeled, peeled_height, grasp, record, k)
        if not floats:
            region = region | near_components(others, points, region, cfg.attach_m, k.fx,
                                              lambda part: _floats(height[part], cfg.float_m))
        mount = self._moving_mount(region, free, height, record, k)
        if mount is None:
            return region, height
        return region | mount, np.where(mount, np.maximum(height, cfg.min_height_m), height)

    def _fixture_part_that_moves(self, peeled: np.ndarray, height: np.ndarray, grasp: np.ndarray,
                                 record: DepthRecord, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """A fixture's handle with the face it is mounted on, less what stays while the hand pulls
        (:meth:`_cut_where_it_stayed`: the shut door beside the one that swings open); the height
        of what is cut away is 0 (it supports the part, like the table), so the mask does not grow
        back into it."""
        hand_c = hands_by_frame(record, record.hand_side).get(record.contact_frame)
        part = self._cut_where_it_stayed(peeled, peeled & grasp, record, hand_c, k)
        if part is None:
            return peeled, height
        return part, np.where(peeled & ~part, 0.0, height)

    def _moving_mount(self, region: np.ndarray, free: np.ndarray, height: np.ndarray, record: DepthRecord,
                      k: Intrinsics) -> np.ndarray | None:
        """(H, W) bool: the part of the support surface the region is mounted on, when it moves with
        the hand after contact (a handle on a drawer front that fills the view, so that the front is
        the dominant plane): the support pixels next to the region, cut at the depth jumps around
        them, at least ``mount_moving_frac`` of them moving with the hand. None otherwise (a table)."""
        cfg = self.config
        face = free & (np.abs(height) < cfg.plane_inlier_m)
        mount = mounting_face(face, region, cfg.mount_px)
        hand_c = hands_by_frame(record, record.hand_side).get(record.contact_frame)
        if mount.sum() < 50 or hand_c is None:
            return None
        moving = self._moving_in_depth(face, region, record, hand_c, k)
        if moving is not None:
            return moving
        went = self._after_contact(record, hand_c, k)[0]
        if went is None:
            return None
        seen = mount & ~arm_and_hand(hand_c, mount.shape, k.fx, 0.008, 6, 6.0)
        return mount if (went & seen).sum() >= cfg.mount_moving_frac * max(1, seen.sum()) else None

    def _moving_in_depth(self, face: np.ndarray, region: np.ndarray, record: DepthRecord, hand_c: Hand,
                         k: Intrinsics) -> np.ndarray | None:
        """(H, W) bool: the part of the support ``face`` (its pixels on the plane) that the region
        is mounted on and that moves (:meth:`_cut_where_it_stayed`); None when it stays (a table)."""
        return self._cut_where_it_stayed(without_thin_strips(face, self.config.mount_open_px), region, record,
                                         hand_c, k, whole=True)

    def _cut_where_it_stayed(self, area: np.ndarray, touched: np.ndarray, record: DepthRecord, hand_c: Hand | None,
                             k: Intrinsics, whole: bool = False) -> np.ndarray | None:
        """(H, W) bool: the parts of ``area`` next to ``touched`` once the large pieces whose depth
        stayed in the second after contact are cut away (:func:`stayed_after_contact`; pieces of a
        tenth of the area or more; a pixel neither frame shows goes with the nearer of what moved
        and what stayed), when at least ``mount_moved_depth_frac`` of what is seen of those parts
        changed depth; None otherwise (it stays, like a table; or, unless ``whole``, nothing large
        stayed: nothing to cut). A door that swings open, not the shut door beside it (a gap
        narrower than the sensor resolves parts the two) or the counter's strip along its foot; its
        hinge, which stays too, is a thin strip of the door. The arm in I_p does not cut the
        surface it hides (its pixels join ``area``, then leave the mask). For faces and fixtures
        only: a wall that slides along itself (a can lifted) keeps its depth."""
        cfg = self.config
        stayed = None if hand_c is None else self._after_contact(record, hand_c, k)[1]
        if stayed is None:
            return None
        still, changed, body = stayed
        arm = self._arm_pixels(record, k, area.shape)
        area = area | arm
        seen = mounting_face(area, touched, cfg.mount_px) & ~body & ~arm
        if changed[seen].sum() < cfg.mount_moved_depth_frac * max(1, seen.sum()):
            return None
        stays = _large_parts(area & still & ~arm, 0.1 * area.sum())  # the arm's pixels only join
        if not whole and not stays.any():
            return None
        moves = area & changed & ~stays
        # what neither frame shows (the hand was there) goes with the nearer of the two
        nearer_moves = _distance_to(moves) <= _distance_to(stays)
        part = mounting_face(moves | (area & ~stays & nearer_moves), touched, cfg.mount_px) & ~arm
        return part if part.sum() >= 50 else None

    def _after_contact(self, record: DepthRecord, hand_c: Hand, k: Intrinsics):
        """(:func:`moved_with_hand`, :func:`stayed_after_contact`) of the record, each computed once
        per record (several steps ask; each reads a later frame of the clip)."""
        key = (record.clip_id, record.contact_frame, record.hand_side)
        if self._after_key != key:
            self._after_key, self._after_value = key, (
                moved_with_hand(self.context, self.config, record, hand_c, k),
                stayed_after_contact(self.context, self.config, record, hand_c, k))
        return self._after_value

    def _lifted_off(self, region: np.ndarray, height: np.ndarray, record: DepthRecord,
                    k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """The region and (H, W) height map, metres, with the part that stays behind taken out when
        the grasp lifts its part off the rest (a lid off its pot: one region in depth, the lid's
        rim flush with the pot's wall): :func:`lifted_part` on the pixels that move with the hand
        after contact. What stays gets height 0: it supports the grasped part, like the table."""
        hand_c = hands_by_frame(record, record.hand_side).get(record.contact_frame)
        went, stayed = (None, None) if hand_c is None else self._after_contact(record, hand_c, k)
        if went is None or stayed is None:
            return region, height
        still, _, body = stayed
        part = lifted_part(region & ~body, height, went, still, self.config.lift_margin_m)
        if part is None:
            return region, height
        part = region & part
        return part, np.where(region & ~part, 0.0, height)

    def _arm_pixels(self, record: DepthRecord, k: Intrinsics, shape) -> np.ndarray:
        hand = hands_by_frame(record, record.hand_side).get(record.pre_contact_frame)
        return arm_and_hand(hand, shape, k.fx, 0.008, 3, 6.0)  # the hand's own margin: a handle may be right there

    def _peel_supporting_face(self, region: np.ndarray, points: np.ndarray, free: np.ndarray, grasp: np.ndarray,
                              tips: np.ndarray, height: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """When the region is larger than anything a hand grasps whole (a cabinet), the region
        around the grasp is mostly one plane (a drawer front, a door) and the grasp sits in front of
        that plane, the handle is what stands out of it (without a depth jump at its mounts) and
        the rigid thing that moves with the grasp is the handle with the face it is mounted on
        (:func:`mounting_face`: a drawer front, not the cabinet around it). Returns that region
        and the (H, W) height map, metres, with the rest of the fixture at 0 (it supports the
        grasped part, like the table)."""
        cfg = self.config
        pts = points[region]
        seen_area_m2 = float(np.sum(pts[:, 2] ** 2)) / k.fx ** 2  # each pixel covers (z / fx)^2
        if len(pts) < 50 or seen_area_m2 < cfg.fixture_area_m2 or np.percentile(height[region], 98) < cfg.fixture_height_m:
            return region, height  # small or low enough to be grasped whole (a pan)
        touching = tips[[np.min(np.linalg.norm(pts[::4] - t, axis=1)) <= cfg.touch_m for t in tips]]
        if len(touching) < 2:
            return region, height
        centre = touching.mean(axis=0)
        local = pts[np.linalg.norm(pts - centre, axis=1) <= cfg.face_radius_m]
        if len(local) < 50:
            return region, height
        try:  # the face around the grasp, in front of which the grasp sits
            face = self._fit_plane(local, in_front=(centre, cfg.min_height_m))
        except Reject:
            return region, height
        on_face = np.abs(local @ face[:3] + face[3]) < cfg.plane_inlier_m
        if on_face.mean() < 0.4:
            return region, height
        above_face = points @ face[:3] + face[3]
        handle = touched_component(region & free & (above_face > cfg.min_height_m), grasp, points, tips, cfg.reach_m)
        if handle is None:
            return region, height
        moving = handle | mounting_face(region & free & (np.abs(above_face) < cfg.plane_inlier_m), handle,
                                        cfg.mount_px, points, face, k.as_tuple())
        return moving, np.where(region & ~moving, 0.0, height)

    def _refine(self, region: np.ndarray, depth: np.ndarray, height: np.ndarray, hand_p: np.ndarray,
                rgb: np.ndarray) -> np.ndarray:
        """Close small gaps, then let colour (GrabCut) decide the pixels without depth."""
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        region = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool)
        region = fill_holes(region) & ~hand_p
        support = (depth > 0) & (height <= self.config.grow_height_m)
        if self.config.grabcut_iters > 0:
            region = region | (self._grabcut(region, support, hand_p, rgb, depth) & (depth <= 0))
        return region & ~hand_p & ~support

    def _grabcut(self, region: np.ndarray, support: np.ndarray, hand_p: np.ndarray, rgb: np.ndarray,
                 depth: np.ndarray) -> np.ndarray:
        ys, xs = np.nonzero(region)
        if len(ys) < 20:
            return region
        m = 20
        y0, y1 = max(0, ys.min() - m), min(region.shape[0], ys.max() + m + 1)
        x0, x1 = max(0, xs.min() - m), min(region.shape[1], xs.max() + m + 1)
        roi = region[y0:y1, x0:x1]
        band = cv2.dilate(roi.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
        undecided = band & ~roi & (depth[y0:y1, x0:x1] <= 0) & ~hand_p[y0:y1, x0:x1]
        if np.count_nonzero(undecided) < self.config.grabcut_min_px:
            # the pixels GrabCut decides are those without depth along the region's edge: with
            # this few of them it would add a handful of pixels, at the cost of the whole window
            return region
        gc = np.full(roi.shape, cv2.GC_PR_BGD, np.uint8)
        gc[band] = cv2.GC_PR_FGD
        gc[cv2.erode(roi.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)] = cv2.GC_FGD
        gc[support[y0:y1, x0:x1] | hand_p[y0:y1, x0:x1]] = cv2.GC_BGD
        bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
        bgr = np.ascontiguousarray(rgb[y0:y1, x0:x1, ::-1])
        cv2.setRNGSeed(self.config.seed)  # GrabCut's k-means draws from OpenCV's global RNG: same input, same mask
        try:
            cv2.grabCut(bgr, gc, None, bgd, fgd, self.config.grabcut_iters, cv2.GC_INIT_WITH_MASK)
        except cv2.error:
            return region  # degenerate colour model (e.g. a flat patch): keep the depth region
        out = np.zeros(region.shape, bool)
        out[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        return out


@REGISTRY.register("motion-grabcut")
class MotionGrabCutMask(Backend):
    """The object mask from colour and the object's motion after contact; no depth needed."""

    config: MaskConfig

    def process(self, record: DepthRecord) -> list[MaskRecord]:
        k = intrinsics(record)
        hand_c = hands_by_frame(record, record.hand_side).get(record.contact_frame)
        if hand_c is None:
            raise Reject("mask: no hand at the contact frame to locate the grasped object")
        rgb_p = decode_rgb(record.rgb_p)
        shape = rgb_p.shape[:2]
        palm = palm_px(hand_c)
        tips = self._tips_area(hand_c, shape, palm)
        hand_p = self._hands_at(record, record.pre_contact_frame, shape, k)
        moving = self._moved_with_hand(record, hand_c, k) if self.config.motion_seeds else None
        region = self._grabcut(rgb_p, tips, moving, hand_p, palm)
        if region is None:
            raise Reject("mask: no object region where the fingertips close (colour model failed)")
        return [MaskRecord.extend(record, mask_p=encode_mask(region), mask_source=self.name)]

    def _tips_area(self, hand: Hand, shape, palm: float) -> np.ndarray:
        """(H, W) bool: the hull of the thumb/index/middle tips, a fifth of the palm wider."""
        area = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(area, cv2.convexHull(np.rint(hand.joints_uv[list(TIPS.values())]).astype(np.int32)), 1)
        r = max(2, int(round(0.2 * palm)))
        return cv2.dilate(area, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))).astype(bool)

    def _hands_at(self, record: DepthRecord, frame: int, shape, k: Intrinsics) -> np.ndarray:
        """(H, W) bool: every hand of ``frame`` drawn from its joints, a few pixels wider."""
        out = np.zeros(shape, bool)
        for a in record.hands:
            if a.frame == frame:
                uv = np.asarray(a.joints_uv).reshape(21, 2)
                out |= hand_mask(uv, np.asarray(a.joints_cam).reshape(21, 3), shape, k.fx, margin_px=4)
        return out

    def _moved_with_hand(self, record: DepthRecord, hand_c: Hand, k: Intrinsics) -> np.ndarray | None:
        """What moved with the hand, where the image it lands on changed too. The pixels just
        ahead of the lifted object pass the plain test on a smooth background (wood, a
        low-contrast checker) and seeded it: GrabCut then took that background (a mug on a
        checker floor: IoU 0.58 with them, 0.98 without them). The depth path keeps the plain
        test: there it decides what moved with a fixture, and it was tuned with it."""
        return moved_with_hand(self.context, self.config, record, hand_c, k, arrived=True)

    def _grabcut(self, rgb: np.ndarray, tips: np.ndarray, moving: np.ndarray | None, hand_p: np.ndarray,
                 palm: float) -> np.ndarray | None:
        """GrabCut around the tips: the zone within a palm length of them may be object, the ring
        beyond it (to two palm lengths) is background, and so is the hand. Inside the zone, the
        colours far from every colour of the ring (and the pixels that moved with the hand) seed
        the object. Returns the component at the tips, or None."""
        zone = _dilate(tips, palm) & ~hand_p
        ring = _dilate(tips, 2 * palm) & ~zone
        distinct = zone & _far_from_colours(rgb, zone, ring & ~hand_p, self.config.colour_distinct)
        seeds = distinct | (moving & zone if moving is not None else False)
        if seeds.sum() < 10:
            return None
        ys, xs = np.nonzero(zone | ring)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        gc = np.full((y1 - y0, x1 - x0), cv2.GC_BGD, np.uint8)
        crop = (slice(y0, y1), slice(x0, x1))
        gc[zone[crop]] = cv2.GC_PR_BGD
        gc[seeds[crop]] = cv2.GC_PR_FGD
        gc[cv2.erode(seeds.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)[crop]] = cv2.GC_FGD
        gc[hand_p[crop]] = cv2.GC_BGD
        bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
        cv2.setRNGSeed(self.config.seed)  # GrabCut's k-means draws from OpenCV's global RNG
        try:
            cv2.grabCut(np.ascontiguousarray(rgb[crop][..., ::-1]), gc, None, bgd, fgd,
                        max(1, self.config.grabcut_iters), cv2.GC_INIT_WITH_MASK)
        except cv2.error:
            return None
        fg = np.zeros(tips.shape, bool)
        fg[crop] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
        count, labels = cv2.connectedComponents(fill_holes(fg).astype(np.uint8), connectivity=4)
        touched = np.bincount(labels[_dilate(tips, 0.1 * palm) & fg], minlength=count)
        touched[0] = 0
        if not touched.any():
            return None
        return (labels == int(np.argmax(touched))) & ~hand_p


def _dilate(mask: np.ndarray, px: float) -> np.ndarray:
    r = max(1, int(round(px)))
    return cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))).astype(bool)


def _far_from_colours(rgb: np.ndarray, where: np.ndarray, reference: np.ndarray, tol: float) -> np.ndarray:
    """(H, W) bool: pixels of ``where`` whose Lab colour is farther than ``tol`` from every one of
    the 12 k-means colours of the ``reference`` pixels (the background around the grasp)."""
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    ref = lab[reference]
    if len(ref) < 24:
        return np.zeros(where.shape, bool)
    ref = ref[:: max(1, len(ref) // 4000)]
    cv2.setRNGSeed(0)
    _, _, centres = cv2.kmeans(ref, 12, None, (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5), 2,
                               cv2.KMEANS_PP_CENTERS)
    pix = lab[where]
    nearest = np.min(np.linalg.norm(pix[:, None, :] - centres[None], axis=2), axis=1)
    out = np.zeros(where.shape, bool)
    out[where] = nearest > tol
    return out


class MaskStage(Stage):
    name = "mask"
    config_model = MaskConfig
    input_model = DepthRecord
    output_model = MaskRecord
    registry = REGISTRY

# model backends (after the offline ones: ``auto`` never reaches them; name them in the config)
from stages import mask_models  # noqa: E402,F401
