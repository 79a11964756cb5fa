"""Helpers the stages share: intrinsics, sidecar hands by frame, frame and depth access."""
from __future__ import annotations

import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable, Iterator

import cv2
import numpy as np

from human2afford.geometry import Box, dilate_ellipse, hand_mask, hand_mask_box, median
from human2afford.frames import FrameSource, frame_source
from human2afford.media import MediaError
from schemas import ClipRecord, HandAnnotation
from stages.base import Reject, StageContext


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return self.fx, self.fy, self.cx, self.cy


def intrinsics(record: ClipRecord) -> Intrinsics:
    if record.fx is None or record.fy is None or record.cx is None or record.cy is None:
        raise Reject("no camera intrinsics (sidecar 'intrinsics' missing)")
    return Intrinsics(record.fx, record.fy, record.cx, record.cy)


@dataclass(frozen=True)
class Hand:
    """One hand in one frame: joints_cam (21, 3) metres, joints_uv (21, 2) pixels."""

    frame: int
    side: str
    joints_cam: np.ndarray
    joints_uv: np.ndarray


def hand_silhouette(hand: Hand | None, shape: tuple[int, int], fx: float, finger_radius_m: float,
                    clearance_m: float) -> np.ndarray:
    """(H, W) bool: the capsule hand drawn from its joints, widened by ``clearance_m`` (metres at the
    hand's depth) because a real hand is thicker than capsules along its bones. None -> empty."""
    if hand is None:
        return np.zeros(shape, bool)
    return hand_mask(hand.joints_uv, hand.joints_cam, shape, fx, finger_radius_m, _clearance_px(hand, fx, clearance_m))


def hand_silhouette_box(hand: Hand, shape: tuple[int, int], fx: float, finger_radius_m: float,
                        clearance_m: float, pad_px: int = 0) -> Box:
    """:func:`hand_silhouette` within a box around the hand, ``pad_px`` wider than it needs
    (``geometry.hand_mask_box``): (y0, x0, (h, w) bool)."""
    return hand_mask_box(hand.joints_uv, hand.joints_cam, shape, fx, finger_radius_m,
                         _clearance_px(hand, fx, clearance_m), pad_px)


def _clearance_px(hand: Hand, fx: float, clearance_m: float) -> int:
    """``clearance_m`` in pixels at the hand's (median) depth."""
    z = max(float(median(hand.joints_cam[:, 2])), 0.05)
    return int(np.ceil(fx * clearance_m / z))


def palm_px(hand: Hand) -> float:
    """Palm length in pixels (wrist to middle knuckle): the unit of the pixel path's thresholds. A
    palm that points at the camera is foreshortened to a fraction of its length in the image, so
    the larger of the drawn length and the metric one seen at the hand's depth (the pixels per
    metre of the joints' own projection) is taken."""
    drawn = float(np.linalg.norm(hand.joints_uv[0] - hand.joints_uv[9]))
    return max(drawn, _metric_palm_px(hand), 1.0)


def _metric_palm_px(hand: Hand) -> float:
    """|J0 - J9| metres at the hand's depth in pixels: the joints' pixel spread over the spread of
    their normalised image coordinates (x / z, y / z) is the focal length. 0 when unknown."""
    z = hand.joints_cam[:, 2]
    if not np.all(np.isfinite(hand.joints_cam)) or np.any(z <= 0):
        return 0.0
    norm = hand.joints_cam[:, :2] / z[:, None]
    spread = float(np.linalg.norm(norm - norm.mean(0)))
    if spread <= 0:
        return 0.0
    focal = float(np.linalg.norm(hand.joints_uv - hand.joints_uv.mean(0))) / spread
    return focal * float(np.linalg.norm(hand.joints_cam[0] - hand.joints_cam[9])) / float(z.mean())


FINGER_RADIUS_M = 0.008  # the fingertip radius the stages' configs assume by default (``finger_radius_m``)
ARM_TO_BORDER_FRAC = 6.0  # a forearm this many palm lengths long reaches the image border, as arms do


def tips_hull(tips_uv: np.ndarray, shape: tuple[int, int], widen_px: float) -> np.ndarray:
    """(H, W) bool: the region the thumb/index/middle tips close on, the convex hull of their
    pixels ``tips_uv`` (T, 2), ``widen_px`` (at least 2) pixels wider."""
    area = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(area, cv2.convexHull(np.rint(tips_uv).astype(np.int32)), 1)
    return dilate_ellipse(area, max(2, int(round(widen_px))))


def arm_and_hand(hand: Hand | None, shape: tuple[int, int], fx: float, finger_radius_m: float, margin_px: int,
                 arm_length_frac: float) -> np.ndarray:
    """(H, W) bool: the hand drawn from its joints plus its forearm, a capsule from the wrist away
    from the fingers, ``arm_length_frac`` palm lengths long and a palm wide."""
    if hand is None:
        return np.zeros(shape, bool)
    out = hand_mask(hand.joints_uv, hand.joints_cam, shape, fx, finger_radius_m, margin_px).astype(np.uint8)
    wrist, knuckle = hand.joints_uv[0], hand.joints_uv[9]
    elbow = wrist + (wrist - knuckle) * arm_length_frac
    width = float(np.linalg.norm(hand.joints_uv[5] - hand.joints_uv[17])) + 2 * margin_px
    if arm_length_frac > 0:
        cv2.line(out, tuple(np.rint(wrist).astype(int)), tuple(np.rint(elbow).astype(int)), 1,
                 max(1, int(round(width))))
    return out.astype(bool)


def to_hand(a: HandAnnotation) -> Hand:
    """The annotation as arrays, read-only (:func:`hands_by_frame` shares them between callers)."""
    cam = np.asarray(a.joints_cam, np.float64).reshape(21, 3)
    uv = np.asarray(a.joints_uv, np.float64).reshape(21, 2)
    cam.setflags(write=False)
    uv.setflags(write=False)
    return Hand(a.frame, a.side, cam, uv)


def hands_by_frame(record: ClipRecord, side: str | None = None) -> dict[int, Hand]:
    """Sidecar hands keyed by frame (one side; the first listed when ``side`` is None): a new dict
    of shared, read-only :class:`Hand` s. A stage asks for them several times per record (mask:
    four), each a clip's worth of annotations to convert, so the answers are kept while their
    record lives (a weak reference: a 60 s clip's hands are a few MB, gone with the record)."""
    key = (id(record), side)
    hit = _RECENT_HANDS.get(key)
    if hit is None or hit[0]() is not record or hit[1] is not record.hands:
        out: dict[int, Hand] = {}
        for a in record.hands:
            if (side is None or a.side == side) and a.frame not in out:
                out[a.frame] = to_hand(a)
        gone = lambda _, key=key: _RECENT_HANDS.pop(key, None)  # noqa: E731
        hit = _RECENT_HANDS[key] = (weakref.ref(record, gone), record.hands, out)
        while len(_RECENT_HANDS) > 8:
            _RECENT_HANDS.pop(next(iter(_RECENT_HANDS)))
    return dict(hit[2])


_RECENT_HANDS: dict[tuple[int, str | None], tuple[weakref.ref, list, dict[int, Hand]]] = {}


def _stream(context: StageContext, read, record: ClipRecord, frames, what: str) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``read(open_input, record, frames)``; media and I/O errors become rejects."""
    try:
        yield from read(context.storage.open_input, record, frames)
    except MediaError as e:
        raise Reject(f"{what}: {e}") from None
    except OSError as e:  # gone or unreadable since ingest
        raise Reject(f"{what} unreadable: {type(e).__name__}") from None


def _source(record: ClipRecord) -> FrameSource:
    try:
        return frame_source(record.container)
    except MediaError as e:
        raise Reject(str(e)) from None


class FrameCache:
    """Decoded frames kept for the later stages of the same clip, least recently used first out.

    Video and compressed depth decode sequentially from the first frame, so every stage that
    reads frames [p, c] pays for frames [0, c] again. The stage that first decodes through an
    event's frames (keyframes) keeps [p, c] here; depth and track find them without decoding.
    A miss (another process ran the stage, or the budget pushed a frame out) decodes as before:
    the cache changes cost, never results. Frames are stored read-only, since callers share them.
    """

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self._frames: OrderedDict[tuple[str, str, int], np.ndarray] = OrderedDict()
        self._bytes = 0

    def put(self, kind: str, uri: str, frame: int, image: np.ndarray, owned: bool = False) -> None:
        """Keep ``image`` read-only: a copy of a writeable one, unless the caller hands it over
        (``owned``: nothing writes to it afterwards, so it is made read-only as it is)."""
        image = image.copy() if image.flags.writeable and not owned else image
        image.setflags(write=False)
        self._add((kind, uri, int(frame)), image)

    def put_lazy(self, kind: str, uri: str, frame: int, make: Callable[[], np.ndarray], nbytes: int) -> None:
        """Keep a frame that is made (converted) only when asked for: ``make()`` gives the (read-only
        once stored) image of ``nbytes`` bytes. A video decoder's own frames convert to RGB this way
        when a later stage asks for them, not for every frame that was decoded."""
        self._add((kind, uri, int(frame)), _Lazy(make, nbytes))

    def _add(self, key: tuple[str, str, int], image) -> None:
        if key in self._frames or image.nbytes > self.max_bytes:
            return
        self._frames[key] = image
        self._bytes += image.nbytes
        while self._bytes > self.max_bytes:
            _, old = self._frames.popitem(last=False)
            self._bytes -= old.nbytes

    def has(self, kind: str, uri: str, frame: int) -> bool:
        return (kind, uri, int(frame)) in self._frames

    def touch(self, kind: str, uri: str, frames) -> None:
        """Mark ``frames`` as recently used (kept longest), without making a lazy one: a later
        stage will want them, and the frames of the clips that came after would push them out."""
        for f in frames:
            key = (kind, uri, int(f))
            if key in self._frames:
                self._frames.move_to_end(key)

    def keep_only(self, kind: str, uri: str, frames) -> None:
        """Forget this clip's frames of ``kind`` other than ``frames``: those no later stage reads,
        which would otherwise push out the frames of the next clips."""
        wanted = {int(f) for f in frames}
        for key in [key for key in self._frames if key[0] == kind and key[1] == uri and key[2] not in wanted]:
            self._bytes -= self._frames.pop(key).nbytes

    def get(self, kind: str, uri: str, frame: int) -> np.ndarray | None:
        key = (kind, uri, int(frame))
        image = self._frames.get(key)
        if image is None:
            return None
        if isinstance(image, _Lazy):
            made = image.make()
            made.setflags(write=False)
            self._bytes += made.nbytes - image.nbytes
            image = self._frames[key] = made
        self._frames.move_to_end(key)
        return image

    def clear(self) -> None:
        self._frames.clear()
        self._bytes = 0


@dataclass(frozen=True)
class _Lazy:
    make: Callable[[], np.ndarray]
    nbytes: int


# per process: a Ray worker keeps its cache across the stage jobs it runs (a few events of frames)
FRAME_CACHE = FrameCache(max_bytes=320 * 2 ** 20)


def _cached(kind: str, uri: str, decode, frames) -> Iterator[tuple[int, np.ndarray]]:
    """Yield the wanted frames in increasing order, from the cache where kept, else decoded
    (one sequential decode through the missing ones)."""
    kept = {f: FRAME_CACHE.get(kind, uri, f) for f in sorted(set(int(f) for f in frames))}
    missing = [f for f, image in kept.items() if image is None]
    decoded = decode(missing) if missing else iter(())
    for f, image in kept.items():
        if image is None:
            got, image = next(decoded, (None, None))
            if got != f:  # a reader that stops short without an error of its own
                raise Reject(f"frame {f} could not be read")
        yield f, image


def _frames_uri(kind: str, record: ClipRecord) -> str:
    """Where a clip's frames of ``kind`` ("rgb" or "depth") come from: the cache's key."""
    return record.clip_uri if kind == "rgb" else record.depth_uri


def keep_frames(kind: str, record: ClipRecord, frames: dict[int, np.ndarray], owned: bool = False) -> None:
    """Keep decoded ``frames`` ({index: image}) of ``kind`` "rgb" or "depth" for later stages;
    ``owned``: the caller hands the arrays over and never writes to them again (no copies)."""
    uri = _frames_uri(kind, record)
    for f, image in frames.items():
        FRAME_CACHE.put(kind, uri, f, image, owned=owned)


def all_kept(kind: str, record: ClipRecord, frames) -> bool:
    """Whether the frame cache holds every one of ``frames`` of ``kind`` "rgb" or "depth"."""
    uri = _frames_uri(kind, record)
    return all(FRAME_CACHE.has(kind, uri, f) for f in frames)


def hold_frames(kind: str, record: ClipRecord, frames) -> None:
    """The later stages of this clip read ``frames``: keep those the cache holds longest, and
    forget the clip's others."""
    uri = _frames_uri(kind, record)
    FRAME_CACHE.touch(kind, uri, sorted(frames))
    FRAME_CACHE.keep_only(kind, uri, frames)


def iter_depth_frames(context: StageContext, record: ClipRecord, frames) -> Iterator[tuple[int, np.ndarray]]:
    """Sensor depth frames (the sidecar's, or a recording's depth topic), (H, W) float32 metres,
    streamed; read-only where they come from the frame cache."""
    if record.depth_uri is None:
        raise Reject("no depth (sidecar 'depth' missing)")
    source = _source(record)
    decode = lambda wanted: _stream(context, source.depth, record, wanted, source.depth_what)  # noqa: E731
    yield from _cached("depth", record.depth_uri, decode, frames)


def read_depth_frames(context: StageContext, record: ClipRecord, frames) -> dict[int, np.ndarray]:
    return dict(iter_depth_frames(context, record, frames))


def iter_rgb_frames(context: StageContext, record: ClipRecord, frames) -> Iterator[tuple[int, np.ndarray]]:
    """Video (or recording colour) frames (H, W, 3) uint8 RGB, decoded streaming; read-only where
    they come from the frame cache."""
    source = _source(record)
    decode = lambda wanted: _stream(context, source.rgb, record, wanted, source.rgb_what)  # noqa: E731
    yield from _cached("rgb", record.clip_uri, decode, frames)


def read_rgb_frames(context: StageContext, record: ClipRecord, frames) -> dict[int, np.ndarray]:
    return dict(iter_rgb_frames(context, record, frames))


# --- object points to track (the track backends share them) ---------------------------------
def sample_object_points(gray: np.ndarray, mask: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``n`` (N, 2) float32 pixels inside ``mask``: good corners, topped up with a grid."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8))
    if inner.sum() < 4:
        inner = mask.astype(np.uint8)
    corners = cv2.goodFeaturesToTrack(gray, maxCorners=n // 2, qualityLevel=0.01, minDistance=3, mask=inner)
    pts = corners.reshape(-1, 2) if corners is not None else np.zeros((0, 2), np.float32)
    ys, xs = np.nonzero(inner)
    need = n - len(pts)
    if need > 0 and len(xs):
        pick = rng.choice(len(xs), min(need, len(xs)), replace=False)
        pts = np.vstack([pts, np.stack([xs[pick], ys[pick]], axis=1)])
    return pts.astype(np.float32)


def sample_with_the_grasp(gray: np.ndarray, mask: np.ndarray, hand_c, n: int, seed: int) -> np.ndarray:
    """Up to ``n`` (N, 2) object points (:func:`sample_object_points`); when the part of ``mask``
    where the fingers close at I_c (the hull of the thumb/index/middle tips, a fifth of a palm wider)
    is under a fifth of it, half of them there: a large moving part (a drawer front with its handle)
    would otherwise leave few points between the fingertips."""
    rng = np.random.default_rng(seed)
    if hand_c is None:
        return sample_object_points(gray, mask, n, rng)
    near = mask & tips_hull(hand_c.joints_uv[[4, 8, 12]], mask.shape, 0.2 * palm_px(hand_c))
    if near.sum() < 4 or near.sum() >= 0.2 * mask.sum():
        return sample_object_points(gray, mask, n, rng)
    return np.vstack([sample_object_points(gray, mask, n - n // 2, rng),
                      sample_object_points(gray, near, n // 2, np.random.default_rng(seed + 1))]).astype(np.float32)


# --- the hand stage's record (its backends share it) ------------------------------------------
def hand_record(record, hand: "Hand", at_p: "Hand | None", source: str):
    """The HandRecord of ``record`` (a MaskRecord) with ``hand`` at I_c and ``at_p`` at I_p."""
    from schemas import HandRecord

    return HandRecord.extend(record, joints_cam_c=hand.joints_cam.ravel().tolist(),
        joints_uv_c=hand.joints_uv.ravel().tolist(),
        joints_cam_p=at_p.joints_cam.ravel().tolist() if at_p else None,
        joints_uv_p=at_p.joints_uv.ravel().tolist() if at_p else None,
        hand_source=source)
