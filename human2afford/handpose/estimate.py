"""What a hand estimator returns, and the registry estimators join by name."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator, Protocol

import numpy as np

from human2afford.registry import Registry

Intrinsics = tuple[float, float, float, float]  # fx, fy, cx, cy (pixels)


@dataclass
class HandEstimate:
    """One hand in one image.

    side: "left"/"right", the person's own hand. score: the landmark model's presence score (0..1).
    joints_uv: (21, 2) float64 pixels, MediaPipe order. joints_cam: (21, 3) float64 metres, camera
    frame (OpenCV axes), or None without intrinsics (or when the PnP fit is implausible).
    track_id: the hand's identity across a video's frames (-1 for a single image).
    box_xyxy: (4,) the joints' bounding box in pixels. side_score: P(right hand) from the model.
    reprojection_px: median PnP reprojection error (None without intrinsics).
    """

    side: str
    score: float
    joints_uv: np.ndarray
    joints_cam: np.ndarray | None
    track_id: int = -1
    box_xyxy: np.ndarray | None = None
    side_score: float = 0.5
    reprojection_px: float | None = None

    def to_json(self) -> dict:
        """The conventions' `h2a hands` hand object."""
        return {"side": self.side, "score": round(float(self.score), 4),
                "joints_uv": np.round(self.joints_uv, 2).tolist(),
                "joints_cam": None if self.joints_cam is None else np.round(self.joints_cam, 5).tolist()}


class HandEstimator(Protocol):
    name: str

    def setup(self) -> None: ...

    def detect(self, rgb: np.ndarray, k: Intrinsics | None = None) -> list[HandEstimate]: ...

    def track(self, frames: Iterable[tuple[int, np.ndarray]], k: Intrinsics | None = None
              ) -> Iterator[tuple[int, list[HandEstimate]]]: ...


ESTIMATORS = Registry("hand", noun="estimator", auto=False)  # "unknown hand estimator ..."
