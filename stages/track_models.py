"""Point trackers as ``track`` backends (model backends: served by an actor pool).

``cotracker3``: CoTracker3 (github.com/facebookresearch/co-tracker) from a local clone through
torch.hub (``track.cotracker``), with the user's checkpoint. Its predictor's interface:
``model(video, queries=q) -> (tracks, visibility)``, video (B, T, 3, H, W) float 0-255, queries
(B, N, 3) as (t, x, y) pixels, tracks (B, T, N, 2) pixels, visibility (B, T, N) bool. The points
are sampled on the object mask in I_p as the ``lk`` backend samples them and tracked over
[I_p, I_c] only.

Memory: the offline model holds every frame it is given, so a long span is cut into windows of
``window_frames`` that share ``window_overlap`` frames; each window re-queries every point at the
last frame of the overlap where the previous window saw it (where it saw it nowhere there, at the
window's first frame, from its predicted position). The online model (``cotracker3_online``)
slides its own window of 16 frames (``step`` = 8) and is fed chunks as its README shows. The
visibility at I_c becomes ``track_occluded``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from human2afford.config import CoTrackerConfig, SpaTrackerConfig, TrackConfig
from human2afford.media import decode_depth, decode_mask
from schemas import PoseRecord, TrackRecord
from stages.base import Reject
from stages.common import hands_by_frame, iter_depth_frames, iter_rgb_frames, sample_with_the_grasp
from stages.models import ModelBackend, hub_missing, load_hub_model, missing_packages, missing_path


def requery(tracks: np.ndarray, visible: np.ndarray, start: int, stop: int) -> np.ndarray:
    """(B, N) frame at which each point is queried for the next window: the last frame in
    [start, stop) where it was visible, else ``start``. ``tracks`` (B, T, N, 2), ``visible``
    (B, T, N) over the whole span."""
    seen = visible[:, start:stop]
    last = stop - 1 - np.argmax(seen[:, ::-1], axis=1)
    return np.where(seen.any(axis=1), last, start)


def track_in_windows(run, video: np.ndarray, start: np.ndarray, window: int, overlap: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Track ``start`` (B, N, 2) pixels of frame 0 through ``video`` (B, T, H, W, 3) uint8 with
    ``run(video_window, queries) -> (tracks (B, t, N, 2), visible (B, t, N))``, in windows of at
    most ``window`` frames sharing ``overlap``. Returns tracks (B, T, N, 2) and visible (B, T, N)."""
    b, t_total, n = video.shape[0], video.shape[1], start.shape[1]
    tracks = np.zeros((b, t_total, n, 2), np.float32)
    visible = np.zeros((b, t_total, n), bool)
    tracks[:, 0], visible[:, 0] = start, True
    query_t = np.zeros((b, n), np.int64)
    s = 0
    while True:
        e = min(t_total, s + window)
        xy = np.take_along_axis(tracks, query_t[:, None, :, None], axis=1)[:, 0]  # (B, N, 2)
        queries = np.concatenate([(query_t - s)[..., None].astype(np.float32), xy], axis=2)
        tr, vis = run(video[:, s:e], queries)
        frames = np.arange(s, e)[None, :, None]
        tracked = frames >= query_t[:, None, :]  # before its query frame a point keeps the last window's track
        tracks[:, s:e] = np.where(tracked[..., None], tr, tracks[:, s:e])
        visible[:, s:e] = np.where(tracked, vis, visible[:, s:e])
        if e == t_total:
            return tracks, visible
        s_next = e - overlap
        query_t = requery(tracks, visible, s_next, e)
        s = s_next


class CoTracker3Track(ModelBackend):
    """Object points of I_p followed to I_c by CoTracker3; one model item per record (its frames
    and points), items of one shape run as one batch."""

    config: TrackConfig
    needs = ("a clone of github.com/facebookresearch/co-tracker in track.cotracker.repo_dir and scaled_offline.pth "
             "(or scaled_online.pth with track.cotracker.model=cotracker3_online) from huggingface.co/facebook/"
             "cotracker3 in track.cotracker.checkpoint")

    @property
    def co(self) -> CoTrackerConfig:
        return self.config.cotracker

    @property
    def online(self) -> bool:
        return "online" in self.co.model

    @property
    def source(self) -> str:
        return f"{self.name}:{self.co.model}"

    def requirements(self) -> list[str]:
        problems = hub_missing(self.co.repo_dir, self.co.model, "CoTracker clone (github.com/facebookresearch/co-tracker)",
                               "track.cotracker")
        if self.co.window_overlap >= self.co.window_frames:
            problems.append(f"track.cotracker.window_overlap ({self.co.window_overlap}) must be below window_frames "
                            f"({self.co.window_frames})")
        return problems + missing_path(self.co.checkpoint, "CoTracker3 checkpoint", "track.cotracker.checkpoint")

    def load(self, device: str) -> None:
        import torch

        self.torch, self.device = torch, device
        predictor = load_hub_model(self.co.repo_dir, self.co.model, pretrained=False)  # the weights: the user's checkpoint
        state = torch.load(str(Path(self.co.checkpoint).expanduser()), map_location="cpu", weights_only=False)
        predictor.model.load_state_dict(state)  # hubconf.py loads its checkpoints into .model, strictly
        self.predictor = predictor.to(device).eval()

    # --- the three steps ----------------------------------------------------------------------
    def prepare(self, record: PoseRecord) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(frames I_p..I_c (T, H, W, 3) uint8, object points of I_p (N, 2) float32 pixels)]."""
        cfg = self.config
        p, c = record.pre_contact_frame, record.contact_frame
        if c - p > cfg.max_frames_chained:
            raise Reject(f"track: {c - p} frames between I_p and I_c; at most {cfg.max_frames_chained} tracked")
        video = np.stack([rgb for _, rgb in iter_rgb_frames(self.context, record, range(p, c + 1))])
        gray = cv2.cvtColor(video[0], cv2.COLOR_RGB2GRAY)
        hand_c = hands_by_frame(record, record.hand_side).get(c)
        start = sample_with_the_grasp(gray, decode_mask(record.mask_p), hand_c, cfg.num_points, cfg.seed)  # as lk
        if len(start) == 0:
            raise Reject("track: no object points to track (empty mask)")
        return [(video, start)]

    def batch_infer(self, items: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, ...]]:
        """-> [(points at I_p (N, 2), points at I_c (N, 2) float32, visible at I_c (N,) bool)] per item."""
        out: list[Any] = [None] * len(items)
        groups: dict[tuple, list[int]] = {}
        for i, (video, start) in enumerate(items):
            groups.setdefault((video.shape, start.shape), []).append(i)
        for indices in groups.values():
            video = np.stack([items[i][0] for i in indices])
            start = np.stack([items[i][1] for i in indices])
            with self.torch.inference_mode():
                tracks, visible = (self._online(video, start) if self.online else
                                   track_in_windows(self._run_offline, video, start, self.co.window_frames,
                                                    self.co.window_overlap))
            for k, i in enumerate(indices):
                out[i] = (start[k], tracks[k, -1].astype(np.float32), visible[k, -1].astype(bool))
        return out

    def finish(self, record: PoseRecord, outputs: list[tuple[np.ndarray, ...]]) -> list[TrackRecord]:
        (start, points_c, visible_c), = outputs
        return [TrackRecord(**record.model_dump(), track_points_p=start.ravel().tolist(),
                            track_points_c=points_c.ravel().tolist(), track_occluded=(~visible_c).tolist(),
                            track_source=self.source)]

    # --- the model ------------------------------------------------------------------------------
    def _video_tensor(self, video: np.ndarray):
        """(B, T, H, W, 3) uint8 -> (B, T, 3, H, W) float 0-255 on the device."""
        return self.torch.from_numpy(np.ascontiguousarray(video)).to(self.device).permute(0, 1, 4, 2, 3).float()

    def _run_offline(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tracks, visible = self.predictor(self._video_tensor(video), queries=self.torch.from_numpy(queries).to(self.device))
        return self._numpy(tracks, visible, video.shape[1])

    def _online(self, video: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The online predictor fed as its README shows: initialised with the queries, then chunks
        of 2 x ``step`` frames every ``step`` frames; its last answer covers the whole span."""
        b, t = video.shape[:2]
        queries = np.concatenate([np.zeros((*start.shape[:2], 1), np.float32), start], axis=2)
        self.predictor(video_chunk=self._video_tensor(video[:, :1]), is_first_step=True,
                       queries=self.torch.from_numpy(queries).to(self.device))
        step = int(self.predictor.step)
        tracks = visible = None
        for at in range(0, max(1, t - step), step):
            tracks, visible = self.predictor(video_chunk=self._video_tensor(video[:, at:at + 2 * step]))
        return self._numpy(tracks, visible, t)

    @staticmethod
    def _numpy(tracks, visible, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(B, t', N, 2) and (B, t', N[, 1]) tensors -> numpy, the first ``t`` frames."""
        tr = tracks.float().cpu().numpy()[:, :t]
        vis = visible.cpu().numpy().reshape(tr.shape[:3])
        return tr, vis.astype(bool)


SPATRACKER_PREDICTOR = "models/spatracker/predictor.py"
# requirements.txt names whose import name differs
IMPORT_NAMES = {"opencv-python": "cv2", "opencv-python-headless": "cv2", "scikit-image": "skimage",
                "scikit-learn": "sklearn", "flow-vis": "flow_vis", "pillow": "PIL"}


def clone_requirements_missing(repo_dir: str | None) -> list[str]:
    """The packages the clone's requirements.txt names that are not installed (by import name)."""
    if not repo_dir:
        return []
    path = Path(repo_dir).expanduser() / "requirements.txt"
    if not path.exists():
        return []
    names = []
    for line in path.read_text().splitlines():
        name = line.split("#")[0].strip().split(";")[0]
        for sep in ("==", ">=", "<=", "~=", ">", "<", "["):
            name = name.split(sep)[0]
        if name:
            names.append(IMPORT_NAMES.get(name.lower(), name.lower().replace("-", "_")))
    return missing_packages(*dict.fromkeys(names))


class SpaTrackerTrack(CoTracker3Track):
    """Object points of I_p followed to I_c by SpaTracker (3-D tracking with the frames' depth);
    one model item per record, run one at a time (its predictor takes a batch of one)."""

    needs = ("a clone of github.com/henry123-boy/SpaTracker with its requirements.txt installed, in "
             "track.spatracker.repo_dir, and its checkpoint spaT_final.pth (the Google Drive folder its README links) in "
             "track.spatracker.checkpoint")

    @property
    def spa(self) -> SpaTrackerConfig:
        return self.config.spatracker

    @property
    def source(self) -> str:
        return f"{self.name}:{Path(self.spa.checkpoint).stem}" if self.spa.checkpoint else self.name

    def requirements(self) -> list[str]:
        return (clone_requirements_missing(self.spa.repo_dir)
                + missing_path(self.spa.repo_dir, "SpaTracker clone (github.com/henry123-boy/SpaTracker)",
                               "track.spatracker.repo_dir", SPATRACKER_PREDICTOR)
                + missing_path(self.spa.checkpoint, "SpaTracker checkpoint", "track.spatracker.checkpoint"))

    def load(self, device: str) -> None:
        import sys

        import torch

        clone = str(Path(self.spa.repo_dir).expanduser().resolve())
        if clone not in sys.path:
            sys.path.insert(0, clone)  # its code imports itself as the top-level package ``models``
        from models.spatracker.predictor import SpaTrackerPredictor

        self.torch, self.device = torch, device
        self.predictor = SpaTrackerPredictor(checkpoint=str(Path(self.spa.checkpoint).expanduser()),
                                             interp_shape=tuple(self.spa.interp_shape),
                                             seq_length=self.spa.seq_length).to(device).eval()

    def prepare(self, record: PoseRecord) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """[(frames I_p..I_c (T, H, W, 3) uint8, object points of I_p (N, 2), depth (T, H, W) metres)]."""
        ((video, start),) = super().prepare(record)
        return [(video, start, self._depths(record, len(video)))]

    def _depths(self, record: PoseRecord, frames: int) -> np.ndarray:
        p = record.pre_contact_frame
        if record.depth_uri:
            return np.stack([d for _, d in iter_depth_frames(self.context, record, range(p, p + frames))])
        if record.depth_p is None or record.depth_c is None:
            raise Reject("spatracker: no depth of I_p and I_c (it tracks in 3-D; set a depth backend)")
        at_p, at_c = decode_depth(record.depth_p), decode_depth(record.depth_c)
        return np.stack([at_p if t < frames / 2 else at_c for t in range(frames)])

    def batch_infer(self, items: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, ...]]:
        torch, out = self.torch, []
        for video, start, depth in items:
            queries = np.concatenate([np.zeros((len(start), 1), np.float32), start], axis=1)[None]
            with torch.inference_mode():
                tracks, visible, _first = self.predictor(
                    self._video_tensor(video[None]), video_depth=torch.from_numpy(depth[:, None]).float().to(self.device),
                    queries=torch.from_numpy(queries).to(self.device), wind_length=self.spa.seq_length)
            tr, vis = self._numpy(tracks[..., :2], visible, len(video))
            out.append((start, tr[0, -1].astype(np.float32), vis[0, -1]))
        return out
