"""The contact point (paper eq. 3-4).

``gmm``: the tracked object points that end inside the finger region at I_c (the band the selected
pair's fingertips close across, plus discs around those tips) are taken back to their I_p
positions; a Gaussian mixture (K <= ``max_components``, chosen by BIC) is fitted to them and the
contact point is the mean of its K means. ``contact_xyz`` back-projects it with I_p's depth
(``contact_xyz_source = "depth"``); without depth it is placed at the metric scale of the hand
(``"hand-scale"``): on the viewing ray through ``contact_uv``, where the ray enters the ball
between the pair's fingertips at I_c (the object fills the gap the closed fingers leave).
"""
from __future__ import annotations

import warnings

import numpy as np

from human2afford.config import ContactConfig
from human2afford.geometry import PAIR_FINGERS, TIPS, backproject, disc_mask
from human2afford.media import decode_depth, decode_mask
from schemas import ContactRecord, TrackRecord
from stages.base import Backend, Registry, Reject, Stage
from stages.common import intrinsics

REGISTRY = Registry("contact")


def gmm_centre(points: np.ndarray, max_k: int, seed: int) -> tuple[np.ndarray, int]:
    """(N, 2) points -> (mean of the K Gaussian means (2,), K), K chosen by BIC."""
    if len(points) < 2:  # a mixture needs two samples; one point is its own centre
        return points.mean(axis=0), 1
    # imported here: sklearn takes ~1.3 s to import, which a resume with nothing to do must not pay
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    best, best_bic = None, np.inf
    for k in range(1, min(max_k, len(points)) + 1):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            # k-means++ seeds, not a full k-means run: 4x cheaper, the same centres on these blobs
            gmm = GaussianMixture(n_components=k, covariance_type="full", random_state=seed, reg_covar=1e-3,
                                  init_params="k-means++")
            gmm.fit(points)
        bic = gmm.bic(points)
        if bic < best_bic:
            best, best_bic = gmm, bic
    return best.means_.mean(axis=0), best.n_components


def hand_scale_point(uv: tuple[float, float], tip_a: np.ndarray, tip_b: np.ndarray, finger_radius_m: float,
                     fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3,) metres: where the ray through pixel ``uv`` first meets the ball centred between the
    fingertips (3,) with the radius of the gap between their surfaces, i.e. the object's near
    surface if the object is about as thick as it is wide; the ray's closest approach to the
    centre when it misses the ball."""
    ray = np.array([(uv[0] - cx) / fx, (uv[1] - cy) / fy, 1.0])
    ray /= np.linalg.norm(ray)
    centre = (tip_a + tip_b) / 2
    radius = max(0.0, float(np.linalg.norm(tip_b - tip_a)) / 2 - finger_radius_m)
    along = float(ray @ centre)
    miss2 = float(centre @ centre) - along ** 2
    t = along - np.sqrt(radius ** 2 - miss2) if miss2 < radius ** 2 else along
    return ray * max(t, 1e-3)


def depth_near(depth: np.ndarray, mask: np.ndarray, u: float, v: float, radius: int = 6) -> float:
    """Depth at (u, v); where unknown, the median of known object depth around it (metres)."""
    h, w = depth.shape
    iu, iv = int(np.clip(round(u), 0, w - 1)), int(np.clip(round(v), 0, h - 1))
    if depth[iv, iu] > 0:
        return float(depth[iv, iu])
    win = depth[max(0, iv - radius):iv + radius + 1, max(0, iu - radius):iu + radius + 1]
    sel = mask[max(0, iv - radius):iv + radius + 1, max(0, iu - radius):iu + radius + 1] & (win > 0)
    if not sel.any():
        sel = win > 0
    if not sel.any():
        raise Reject("contact: no depth at or near the contact point")
    return float(np.median(win[sel]))


@REGISTRY.register("gmm")
class GmmContact(Backend):
    config: ContactConfig

    def finger_region(self, record: TrackRecord, shape) -> np.ndarray:
        """(H, W) bool at I_c: the capsule between the pair's tips, ``finger_width_m`` wide."""
        k = intrinsics(record)
        joints_cam = np.asarray(record.joints_cam_c).reshape(21, 3)
        joints_uv = np.asarray(record.joints_uv_c).reshape(21, 2)
        a, b = (TIPS[f] for f in PAIR_FINGERS[record.finger_pair])
        z = max(float(np.mean(joints_cam[[a, b], 2])), 0.05)
        return disc_mask(shape, joints_uv[[a, b]], k.fx * self.config.finger_width_m / z)

    def process(self, record: TrackRecord) -> list[ContactRecord]:
        mask = decode_mask(record.mask_p)
        region = self.finger_region(record, mask.shape)
        start = np.asarray(record.track_points_p, np.float64).reshape(-1, 2)
        end = np.asarray(record.track_points_c, np.float64).reshape(-1, 2)
        h, w = mask.shape
        iu, iv = np.rint(end[:, 0]).astype(int), np.rint(end[:, 1]).astype(int)
        inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        inside[inside] = region[iv[inside], iu[inside]]
        if inside.sum() < self.config.min_points:
            raise Reject(f"contact: {int(inside.sum())} tracked object points inside the finger region at I_c "
                         f"(need {self.config.min_points})")
        (u, v), n_comp = gmm_centre(start[inside], self.config.max_components, self.config.seed)
        xyz, source = self._point(record, mask, u, v)
        return [ContactRecord.extend(record, contact_uv=[float(u), float(v)], contact_xyz=xyz.tolist(),
                              contact_xyz_source=source, gmm_components=n_comp, contact_support=int(inside.sum()))]

    def _point(self, record: TrackRecord, mask: np.ndarray, u: float, v: float) -> tuple[np.ndarray, str]:
        """contact_xyz (3,) metres and how it was found."""
        k = intrinsics(record)
        if record.depth_p is None:
            joints = np.asarray(record.joints_cam_c, np.float64).reshape(21, 3)
            a, b = (TIPS[f] for f in PAIR_FINGERS[record.finger_pair])
            return hand_scale_point((u, v), joints[a], joints[b], self.config.finger_radius_m, *k.as_tuple()), "hand-scale"
        z = depth_near(decode_depth(record.depth_p), mask, u, v)
        return backproject(np.float64(u), np.float64(v), np.float64(z), *k.as_tuple()), "depth"


class ContactStage(Stage):
    name = "contact"
    config_model = ContactConfig
    input_model = TrackRecord
    output_model = ContactRecord
    registry = REGISTRY
