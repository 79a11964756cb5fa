"""Camera geometry, hand geometry and the gripper frame of the conventions.

Camera frame: OpenCV (+x right, +y down, +z forward), metres. Pixels (u, v) = (column, row).
Joints: 21 keypoints in MediaPipe order.
"""
from __future__ import annotations

import cv2
import numpy as np

WRIST, THUMB_TIP, INDEX_MCP, INDEX_TIP, MIDDLE_TIP, PINKY_MCP = 0, 4, 5, 8, 12, 17
TIPS = {"thumb": 4, "index": 8, "middle": 12}
FINGER_CHAINS = {
    "thumb": (1, 2, 3, 4), "index": (5, 6, 7, 8), "middle": (9, 10, 11, 12),
    "ring": (13, 14, 15, 16), "pinky": (17, 18, 19, 20),
}
PAIR_FINGERS = {"thumb-index": ("thumb", "index"), "thumb-middle": ("thumb", "middle"),
                "index-middle": ("index", "middle")}
BONES = [(0, c[0]) for c in FINGER_CHAINS.values()] + [
    (c[i], c[i + 1]) for c in FINGER_CHAINS.values() for i in range(3)]
PALM = (0, 1, 5, 9, 13, 17)


def backproject(u: np.ndarray, v: np.ndarray, z: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pixels and depth (metres) -> (..., 3) camera points (paper eq. 1)."""
    return np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1)


def project(points: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(..., 3) camera points -> (..., 2) pixels."""
    z = np.maximum(points[..., 2], 1e-6)
    return np.stack([points[..., 0] * fx / z + cx, points[..., 1] * fy / z + cy], axis=-1)


def depth_to_points(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) camera points (z = 0 where unknown)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return backproject(u, v, depth, fx, fy, cx, cy)


def sample_depth(depth: np.ndarray, u: float, v: float) -> float:
    """Depth (metres) at the nearest pixel, 0 when outside the image or unknown."""
    h, w = depth.shape
    iu, iv = int(round(u)), int(round(v))
    if not (0 <= iu < w and 0 <= iv < h):
        return 0.0
    return float(depth[iv, iu])


def normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("cannot normalise a zero vector")
    return v / n


def palm_normal(joints_cam: np.ndarray, side: str) -> np.ndarray:
    """(21, 3) joints -> unit vector out of the palm (conventions: right = cross(j5-j0, j17-j0))."""
    n = normalize(np.cross(joints_cam[INDEX_MCP] - joints_cam[WRIST], joints_cam[PINKY_MCP] - joints_cam[WRIST]))
    return n if side == "right" else -n


def gripper_rotation(tip_a: np.ndarray, tip_b: np.ndarray, n_palm: np.ndarray) -> np.ndarray:
    """R = F(v_fp, n_palm): columns are the gripper's x, y (closing line a->b), z (approach)."""
    y = normalize(tip_b - tip_a)
    z = normalize(n_palm - np.dot(n_palm, y) * y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (w, x, y, z) with w >= 0."""
    m = r
    t = np.trace(m)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    cos = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def symmetric_rotation_error_deg(r_pred: np.ndarray, r_gt: np.ndarray) -> float:
    """min(angle(R_pred, R_gt), angle(R_pred Rz(pi), R_gt)): a parallel jaw is symmetric about z."""
    rz_pi = np.diag([-1.0, -1.0, 1.0])
    return min(rotation_angle_deg(r_pred, r_gt), rotation_angle_deg(r_pred @ rz_pi, r_gt))


def median(values: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """``np.median(values, axis)`` (same values, same dtype), without its generic machinery: on
    the few dozen numbers of a hand or a point track its overhead was most of the cost, and it
    runs for every hand of every frame. NaN-free input only."""
    a = np.asarray(values)
    if axis is None:
        a, axis = a.ravel(), 0
    n = a.shape[axis]
    half = n // 2
    if n % 2:
        return np.take(np.partition(a, half, axis=axis), half, axis=axis)
    part = np.partition(a, [half - 1, half], axis=axis)
    return (np.take(part, half - 1, axis=axis) + np.take(part, half, axis=axis)) / 2


def hand_mask(joints_uv: np.ndarray, joints_cam: np.ndarray | None, shape: tuple[int, int], fx: float,
              finger_radius_m: float = 0.008, margin_px: int = 0, default_radius_px: float = 6.0) -> np.ndarray:
    """Silhouette of a capsule hand drawn along the 21-joint skeleton: (H, W) bool.

    Bone thickness follows the projected finger radius (``fx * r / z``) when 3-D joints are known.
    """
    canvas = np.zeros(shape, np.uint8)
    px, r = _hand_capsules(joints_uv, joints_cam, fx, finger_radius_m, margin_px, default_radius_px)
    _draw_capsules(canvas, px, r)
    return canvas.view(bool)


Box = tuple[int, int, np.ndarray]  # (y0, x0, (h, w) bool): a silhouette within its box of the image


def hand_mask_box(joints_uv: np.ndarray, joints_cam: np.ndarray | None, shape: tuple[int, int], fx: float,
                  finger_radius_m: float = 0.008, margin_px: int = 0, pad_px: int = 0,
                  default_radius_px: float = 6.0) -> Box:
    """:func:`hand_mask` drawn only within a box around the hand (its joints, their radius and
    ``pad_px`` more, clipped to the image): (y0, x0, patch) with ``hand_mask(...)[y0:y0 + h,
    x0:x0 + w] == patch`` and nothing drawn outside it. For the per-frame hand tests, which
    otherwise clear and scan whole frames for a hand that covers a few percent of them."""
    px, r = _hand_capsules(joints_uv, joints_cam, fx, finger_radius_m, margin_px, default_radius_px)
    reach = int(np.ceil(max(r))) + 2 + pad_px  # a circle of radius r, a line of half-width <= max r
    h, w = shape
    x0, y0 = max(0, int(px[:, 0].min()) - reach), max(0, int(px[:, 1].min()) - reach)
    x1, y1 = min(w, int(px[:, 0].max()) + reach + 1), min(h, int(px[:, 1].max()) + reach + 1)
    canvas = np.zeros((max(0, y1 - y0), max(0, x1 - x0)), np.uint8)
    if canvas.size:
        _draw_capsules(canvas, px - np.array([x0, y0], np.int32), r)
    return y0, x0, canvas.view(bool)


def _hand_capsules(joints_uv, joints_cam, fx, finger_radius_m, margin_px, default_radius_px):
    """(21, 2) int32 pixel joints and their 21 radii (pixels, as Python floats)."""
    uv = np.asarray(joints_uv, dtype=np.float64).reshape(21, 2)
    if joints_cam is not None:
        z = np.maximum(np.asarray(joints_cam, dtype=np.float64).reshape(21, 3)[:, 2], 0.05)
        radius = fx * finger_radius_m / z
    else:
        radius = np.full(21, default_radius_px)
    return np.rint(uv).astype(np.int32), (radius + margin_px).tolist()


def _draw_capsules(canvas: np.ndarray, px: np.ndarray, r: list[float]) -> None:
    cv2.fillConvexPoly(canvas, cv2.convexHull(px[list(PALM)]), 1)
    # rounded once, as Python numbers: this is drawn for every hand of every frame
    points = [tuple(p) for p in px.tolist()]
    for a, b in BONES:
        t = max(1, int(round(r[a] + r[b])))  # thickness = 2 * mean radius
        cv2.line(canvas, points[a], points[b], 1, t)
    for j in range(21):
        cv2.circle(canvas, points[j], int(round(r[j])), 1, -1)


def disc_mask(shape: tuple[int, int], centres_uv: np.ndarray, radius_px: float) -> np.ndarray:
    """Union of discs (or a capsule through consecutive centres): (H, W) bool."""
    canvas = np.zeros(shape, np.uint8)
    pts = np.rint(np.asarray(centres_uv, dtype=np.float64).reshape(-1, 2)).astype(int)
    r = max(1, int(round(radius_px)))
    for i, p in enumerate(pts):
        cv2.circle(canvas, tuple(p), r, 1, -1)
        if i:
            cv2.line(canvas, tuple(pts[i - 1]), tuple(p), 1, 2 * r)
    return canvas.astype(bool)


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> tuple[float, float, float, float]:
    """Pinhole intrinsics (fx, fy, cx, cy) of a ``width x height`` image whose horizontal field of
    view is ``hfov_deg`` degrees, for when a clip gives none.

    Square pixels (fy = fx); the principal point is the image centre in the conventions' pixel-centre
    convention, ((w - 1) / 2, (h - 1) / 2); the field of view spans the full width between the outer
    pixel edges: ``fx = (width / 2) / tan(hfov / 2)``.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not 0.0 < hfov_deg < 180.0:
        raise ValueError(f"horizontal field of view must be in (0, 180) degrees, got {hfov_deg}")
    fx = (width / 2.0) / float(np.tan(np.radians(hfov_deg) / 2.0))
    return fx, fx, (width - 1) / 2.0, (height - 1) / 2.0


# below this radius OpenCV's own dilation is as fast; above it its cost grows with the element's area
_RUNS_DILATE_MIN_PX = 16


def dilate_ellipse(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """(H, W) bool: ``mask`` dilated by OpenCV's elliptic element of size ``2 r + 1``, pixel for
    pixel as ``cv2.dilate`` gives it, at a cost that grows with the radius rather than its square:
    each run of set pixels in a row, widened by the element's half-width in each of the element's
    rows, sets an interval of the row it lands on."""
    r = int(radius_px)
    element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    m = np.asarray(mask).astype(bool)
    if r < _RUNS_DILATE_MIN_PX:
        return cv2.dilate(m.astype(np.uint8), element).astype(bool)
    h, w = m.shape
    rows = element.astype(bool)
    has = rows.any(axis=1)
    half = np.array([np.flatnonzero(row).max() - r for row in rows[has]])
    dys = np.arange(-r, r + 1)[has]
    edges = np.diff(np.pad(m.astype(np.int8), ((0, 0), (1, 1))), axis=1)
    ys, starts = np.nonzero(edges == 1)
    ends = np.nonzero(edges == -1)[1]  # exclusive, in the same row-major order as the starts
    y = ys[:, None] + dys[None, :]
    lo = np.clip(starts[:, None] - half[None, :], 0, w)
    hi = np.clip(ends[:, None] + half[None, :], 0, w)
    inside = (y >= 0) & (y < h)
    marks = np.zeros((h, w + 1), np.int32)
    np.add.at(marks, (y[inside], lo[inside]), 1)
    np.add.at(marks, (y[inside], hi[inside]), -1)
    return np.cumsum(marks[:, :w], axis=1) > 0
