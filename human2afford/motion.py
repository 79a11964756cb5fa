"""Image motion that the pixel-only path needs: the camera's motion between two frames, measured on
the background, and whether an image region moves with the hand or stays put.

Pixels (u, v) as in the conventions; images (H, W) uint8 grey.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_LK = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


def track_points(a: np.ndarray, b: np.ndarray, pts: np.ndarray, fb_max_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal LK from grey ``a`` to grey ``b`` for (N, 2) points with a forward-backward check:
    ((N, 2) float32 positions in ``b``, (N,) bool reliable)."""
    if not len(pts):
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p = pts.reshape(-1, 1, 2).astype(np.float32)
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p, None, **_LK)
    back, st_b, _ = cv2.calcOpticalFlowPyrLK(b, a, nxt, None, **_LK)
    ok = (st.ravel() == 1) & (st_b.ravel() == 1) & (np.linalg.norm(back - p, axis=2).ravel() < fb_max_px)
    return nxt.reshape(-1, 2), ok


def corners(grey: np.ndarray, allowed: np.ndarray, n: int, min_distance: int = 7) -> np.ndarray:
    """Up to ``n`` (N, 2) float32 Shi-Tomasi corners inside the (H, W) bool ``allowed``."""
    found = cv2.goodFeaturesToTrack(grey, maxCorners=n, qualityLevel=0.01, minDistance=min_distance,
                                    mask=allowed.astype(np.uint8))
    return found.reshape(-1, 2).astype(np.float32) if found is not None else np.zeros((0, 2), np.float32)


def spread_corners(grey: np.ndarray, allowed: np.ndarray, n: int, grid: int = 4) -> np.ndarray:
    """Up to ``n`` corners as :func:`corners` finds them, at most ``n / grid**2`` in each cell of a
    ``grid`` x ``grid`` split of the frame: a textured sweater must not outvote the room behind it."""
    h, w = grey.shape
    per_cell = max(1, n // (grid * grid))
    found = []
    for i in range(grid):
        for j in range(grid):
            cell = np.zeros_like(allowed, dtype=bool)
            ys, xs = slice(i * h // grid, (i + 1) * h // grid), slice(j * w // grid, (j + 1) * w // grid)
            cell[ys, xs] = allowed[ys, xs]
            if cell.any():
                found.append(corners(grey, cell, per_cell))
    return np.concatenate(found) if found else np.zeros((0, 2), np.float32)


@dataclass(frozen=True)
class CameraMotion:
    """How the view changed from frame a to frame b, measured on the background.

    ``rotation_deg``: angle of the rotation ``K^-1 H K`` (H the background homography), the turn
    of a camera that only rotates; ``shift_px``: median displacement of the background points;
    ``points``: how many background points supported the fit (0: not measurable)."""

    rotation_deg: float
    shift_px: float
    points: int
    homography: np.ndarray | None = None  # 3x3, frame a -> frame b, where measurable


STILL_PX = 1.0  # a background point that moved this little stayed put
STILL_SHARE = 0.25  # the camera stood still when at least this share of the background points stayed put


def camera_motion(a: np.ndarray, b: np.ndarray, background: np.ndarray, k: tuple[float, float, float, float],
                  max_points: int = 300, min_points: int = 12) -> CameraMotion:
    """The camera's motion between grey frames ``a`` and ``b`` from points in ``background`` (H, W)
    bool (everything but the hands, in both frames). Too little texture gives ``points = 0``."""
    src = spread_corners(a, background, max_points)
    dst, ok = track_points(a, b, src)
    src, dst = src[ok], dst[ok]
    if len(src) < min_points:
        return CameraMotion(0.0, 0.0, 0)
    moved = np.linalg.norm(dst - src, axis=1)
    if float(np.mean(moved <= STILL_PX)) >= STILL_SHARE:
        # a good part of the background stayed put: a still camera, whatever a homography fitted to
        # the rest (a swaying body behind the hands, things being moved) would say; a camera that
        # moves leaves nothing still
        return CameraMotion(0.0, float(np.median(moved)), len(src), np.eye(3))
    h, inliers = cv2.findHomography(src, dst, cv2.RANSAC, 2.0)
    if h is None:
        return CameraMotion(0.0, float(np.median(np.linalg.norm(dst - src, axis=1))), 0)
    fx, fy, cx, cy = k
    kmat = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    r = np.linalg.inv(kmat) @ h @ kmat
    u, _, vt = np.linalg.svd(r)
    r = u @ vt
    if np.linalg.det(r) < 0:
        r = -r
    angle = float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))
    keep = inliers.ravel().astype(bool)
    shift = float(np.median(np.linalg.norm(dst[keep] - src[keep], axis=1)))
    return CameraMotion(angle, shift, int(keep.sum()), h)




def hand_similarity(uv_a: np.ndarray, uv_b: np.ndarray) -> np.ndarray | None:
    """2x3 similarity taking the hand's (21, 2) joints in one frame to another (robust to a few
    badly placed joints), or None."""
    m, _ = cv2.estimateAffinePartial2D(uv_a.astype(np.float32), uv_b.astype(np.float32), method=cv2.LMEDS)
    return m


def moved_with(rgb_a: np.ndarray, rgb_b: np.ndarray, m: np.ndarray, match_tol: int, change_tol: int,
               arrived: bool = False) -> np.ndarray:
    """(H, W) bool over frame a: pixels that the 2x3 motion ``m`` carries onto matching colour in
    frame b (max channel difference under ``match_tol``) while frame b differs there (over
    ``change_tol``), i.e. pixels that went along with the motion rather than staying as background.
    ``arrived``: also where they land, frame b must differ from frame a (something came there).
    Without it, background just ahead of a moving object passes on a smooth background: the
    object covers it in b, and where the motion carries it, b shows more of the same background,
    which matches. Frames (H, W, 3) uint8."""
    h, w = rgb_a.shape[:2]

    def carried(img):
        return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE)

    back = carried(rgb_b)
    went = (max_channel_difference(back, rgb_a) < match_tol) & (max_channel_difference(rgb_b, rgb_a) > change_tol)
    if arrived:
        went &= max_channel_difference(back, carried(rgb_a)) > change_tol
    return went


def max_channel_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(H, W) uint8: the largest |a - b| over the channels of two (H, W, 3) uint8 images (exact in
    uint8, in OpenCV passes: a tenth of the time of an int16 numpy difference)."""
    c0, c1, c2 = cv2.split(cv2.absdiff(np.ascontiguousarray(a), np.ascontiguousarray(b)))
    return cv2.max(cv2.max(c0, c1), c2)


class CameraPath:
    """The camera's motion through a clip as seen on the background: for each frame the 3x3
    homography taking its pixels to the previous frame's (exact for a camera that turns; the
    dominant plane's motion otherwise). ``map`` carries pixels between nearby frames."""

    def __init__(self, steps: dict[int, np.ndarray]):
        self.steps = steps  # frame f -> H(f -> f - 1)

    def map(self, uv: np.ndarray, src: int, dst: int) -> np.ndarray:
        """(N, 2) pixels of frame ``src`` where they are in frame ``dst``."""
        return apply_homography(self.homography(src, dst), uv)

    def homography(self, src: int, dst: int) -> np.ndarray:
        """3x3: frame ``src``'s pixels to frame ``dst``'s."""
        h = np.eye(3)
        if src > dst:
            for f in range(src, dst, -1):
                h = self.steps.get(f, np.eye(3)) @ h
        else:
            for f in range(src + 1, dst + 1):
                h = np.linalg.inv(self.steps.get(f, np.eye(3))) @ h
        return h

    @classmethod
    def measure(cls, frames, covered, max_side: int = 320, max_points: int = 150) -> "CameraPath":
        """From ``frames`` ((index, rgb), increasing) with corners outside ``covered(frame, shape)
        -> (H, W) bool`` (the hands) tracked by LK between consecutive frames, worked at most
        ``max_side`` pixels wide. Too little background between two frames: no motion assumed."""
        steps: dict[int, np.ndarray] = {}
        prev, prev_index = None, None
        for f, rgb in frames:
            scale = min(1.0, max_side / max(rgb.shape[:2]))
            grey = cv2.cvtColor(cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                                if scale < 1 else rgb, cv2.COLOR_RGB2GRAY)
            if prev is not None:
                free = ~cv2.resize(covered(prev_index, rgb.shape[:2]).astype(np.uint8), grey.shape[::-1],
                                   interpolation=cv2.INTER_NEAREST).astype(bool)
                src = corners(prev, free, max_points)
                dst, ok = track_points(prev, grey, src)
                if ok.sum() >= 12:
                    h, _ = cv2.findHomography(dst[ok] / scale, src[ok] / scale, cv2.RANSAC, 1.5)
                    if h is not None:
                        steps[f] = h
            prev, prev_index = grey, f
        return cls(steps)


def apply_homography(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, 2) pixels mapped by the 3x3 ``h``."""
    return cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), h).reshape(-1, 2)
