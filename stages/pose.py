"""Gripper pose from the hand: pick the finger pair, then ``R = F(v_fp, n_palm)`` (conventions).

``finger-pair``: each of the thumb/index/middle tips at I_c is scored by its gap to the object,
measured against I_p's object points (depth inside the mask; the camera is taken as static between
I_p and I_c). A tip hidden behind the object's visible surface is on its far face when its depth
behind that surface is within the object's visible width there. The pair with the smallest total
gap wins; ties go to the pair whose midpoint lies over the object (opposition).

Without depth (``depth_source = "none"``) the gaps are measured in the image (each tip's distance
in pixels to I_p's object mask beyond the finger's projected radius), the pair's midpoint must lie
on the mask, and tips further apart than a pinch opens (``max_aperture_m``) are unlikely a pair.
"""
from __future__ import annotations


import cv2
import numpy as np

from human2afford.config import PoseConfig
from human2afford.geometry import (PAIR_FINGERS, TIPS, depth_to_points, gripper_rotation, palm_normal, project,
                                   quat_from_matrix)
from human2afford.media import decode_depth, decode_mask
from schemas import FINGER_PAIRS, HandRecord, PoseRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import Intrinsics, intrinsics

REGISTRY = Registry("pose")


class ObjectGeometry:
    """I_p's object: its (N, 3) visible points, mask (H, W) bool and depth (H, W) metres."""

    def __init__(self, depth: np.ndarray, mask: np.ndarray, k: Intrinsics):
        self.depth, self.mask, self.k = depth, mask, k
        pts = depth_to_points(depth, *k.as_tuple())[mask & (depth > 0)]
        if len(pts) < 10:
            raise Reject("pose: the object mask has too few pixels with depth")
        step = max(1, len(pts) // 6000)
        self.points = pts[::step]

    def visible_distance(self, p: np.ndarray) -> float:
        return float(np.min(np.linalg.norm(self.points - p, axis=1)))

    def behind_depth(self, p: np.ndarray) -> tuple[float, float] | None:
        """(how far ``p`` lies behind the visible object surface, the object's visible width there)
        in metres, or None when ``p`` is not over the object."""
        u, v = project(p, *self.k.as_tuple())
        h, w = self.mask.shape
        iu, iv = int(round(u)), int(round(v))
        if not (0 <= iu < w and 0 <= iv < h):
            return None
        r = 3
        win_m = self.mask[max(0, iv - r):iv + r + 1, max(0, iu - r):iu + r + 1]
        win_d = self.depth[max(0, iv - r):iv + r + 1, max(0, iu - r):iu + r + 1]
        sel = win_m & (win_d > 0)
        if not sel.any():
            return None
        front = float(np.median(win_d[sel]))
        row = np.nonzero(self.mask[iv])[0]
        width_m = (row.max() - row.min() + 1) * front / self.k.fx if len(row) else 0.0
        return p[2] - front, width_m


def tip_gap(tip: np.ndarray, obj: ObjectGeometry, radius_m: float, occluded_max_m: float) -> float:
    """Metres between a fingertip's surface and the object (0 = touching)."""
    gap = max(0.0, obj.visible_distance(tip) - radius_m)
    behind = obj.behind_depth(tip)
    if behind is not None:
        depth_behind, width = behind
        if radius_m < depth_behind <= occluded_max_m:
            gap = min(gap, max(0.0, depth_behind - radius_m - width))
    return gap


def select_pair(tips: dict[str, np.ndarray], obj: ObjectGeometry, radius_m: float, occluded_max_m: float) -> tuple[str, dict]:
    gaps = {f: tip_gap(t, obj, radius_m, occluded_max_m) for f, t in tips.items()}

    def cost(pair: str) -> tuple[float, int]:
        a, b = PAIR_FINGERS[pair]
        mid_over_object = obj.behind_depth((tips[a] + tips[b]) / 2) is not None
        return round(gaps[a] + gaps[b], 3), 0 if mid_over_object else 1

    best = min(FINGER_PAIRS, key=cost)
    return best, gaps


def select_pair_2d(tips_cam: dict[str, np.ndarray], mask: np.ndarray, k: Intrinsics, radius_m: float,
                   max_aperture_m: float) -> str:
    """The pair without depth: each tip's gap in pixels from its projection to the (H, W) bool
    ``mask``, in units of the finger's projected radius; a pair whose midpoint is off the mask
    pays one radius (the object lies between the two fingers that hold it); and a pair whose tips
    stand further apart than ``max_aperture_m`` beyond the fingers' thickness pays for every 2 cm
    more (a finger held away from the object is not half of the pinch)."""
    outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    h, w = mask.shape
    uv = {f: project(t, *k.as_tuple()) for f, t in tips_cam.items()}
    radius = {f: k.fx * radius_m / max(float(t[2]), 0.05) for f, t in tips_cam.items()}

    def pixel(p: np.ndarray) -> tuple[int, int, float]:
        u, v = p
        off_image = float(np.hypot(max(0, -u, u - w + 1), max(0, -v, v - h + 1)))
        return int(np.clip(round(v), 0, h - 1)), int(np.clip(round(u), 0, w - 1)), off_image

    def gap(f: str) -> float:
        iv, iu, off = pixel(uv[f])
        return max(0.0, float(outside[iv, iu]) + off - radius[f]) / radius[f]

    def cost(pair: str) -> float:
        a, b = PAIR_FINGERS[pair]
        iv, iu, off = pixel((uv[a] + uv[b]) / 2)
        off_mask = 0.0 if mask[iv, iu] and off == 0 else 1.0
        aperture = float(np.linalg.norm(tips_cam[a] - tips_cam[b])) - 2 * radius_m
        return gap(a) + gap(b) + off_mask + max(0.0, aperture - max_aperture_m) / 0.02

    return min(FINGER_PAIRS, key=cost)


@REGISTRY.register("finger-pair")
class FingerPairPose(Backend):
    config: PoseConfig

    def process(self, record: HandRecord) -> list[PoseRecord]:
        k = intrinsics(record)
        joints = np.asarray(record.joints_cam_c, np.float64).reshape(21, 3)
        tips = {f: joints[j] for f, j in TIPS.items()}
        pair = self._pair(record, tips, k)
        a, b = PAIR_FINGERS[pair]
        try:
            # a hand mesh (hand backend hamer) gives the palm normal of its palm region; joints alone, the joints'
            n_palm = np.asarray(record.palm_normal_cam_c, np.float64) if record.palm_normal_cam_c else palm_normal(joints, record.hand_side)
            rot = gripper_rotation(tips[a], tips[b], n_palm)
        except ValueError as e:
            raise Reject(f"pose: degenerate hand ({e})") from None
        return [PoseRecord.extend(record, finger_pair=pair, grasp_centre_cam=((tips[a] + tips[b]) / 2).tolist(),
            palm_normal_cam=n_palm.tolist(), quat_wxyz=quat_from_matrix(rot).tolist(), pose_source=self.name)]

    def _pair(self, record: HandRecord, tips: dict[str, np.ndarray], k: Intrinsics) -> str:
        mask = decode_mask(record.mask_p)
        if record.depth_p is None:
            return select_pair_2d(tips, mask, k, self.config.finger_radius_m, self.config.max_aperture_m)
        obj = ObjectGeometry(decode_depth(record.depth_p), mask, k)
        return select_pair(tips, obj, self.config.finger_radius_m, self.config.occluded_max_m)[0]


class PoseStage(Stage):
    name = "pose"
    config_model = PoseConfig
    input_model = HandRecord
    output_model = PoseRecord
    registry = REGISTRY


