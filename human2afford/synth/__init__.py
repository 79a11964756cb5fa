"""Synthetic hand-grasp clips with exact ground truth (see docs/format.md).

`generate(out_dir, clips, seed, size)` writes, per clip i, `clip_{i:04d}.mp4` with its sidecar
`.json`, sensor-like `.depth.npz`, `.gt.json` and `.mask0.png` (with `fmt="mcap"`, an RGB-D
recording `clip_{i:04d}.mcap` in place of the mp4 and the depth). Clip i depends only on
(seed, i, size): `np.random.default_rng([seed, i])` drives every choice.
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .clip import MIXES, Choice, Clip, make_clip
from .writer import write_clip

__all__ = ["generate", "make_clip", "Clip", "Choice"]


def generate(out_dir: str | Path, clips: int, seed: int, size: tuple[int, int] = (480, 360), *,
             frames: int | None = None, workers: int = 1,
             joint_noise: tuple[float, float] = (0.0, 0.0), fmt: str = "mp4", mcap_color: str = "jpeg",
             mcap_depth: str = "16UC1", depth: bool = True, mix: str = "kitchen") -> list[Path]:
    """Write `clips` clips into `out_dir`; returns their clip paths in index order.

    size: (W, H) pixels, both even (yuv420p). frames: fixed clip length (>= 34, for tests);
    default 52-70 per clip. workers: processes rendering clips in parallel (output identical).
    joint_noise: (metres, pixels) Gaussian noise on the sidecar joints only (drawn from its own
    generator, so the clips are otherwise the same as without it). fmt: "mp4" (video + depth .npz)
    or "mcap" (ROS 2 RGB-D recordings, colour `mcap_color` "jpeg" or "rgb8", depth `mcap_depth`
    "16UC1" or "32FC1"; see `writer.write_clip`). depth: False writes no depth (no .npz, no sidecar
    ``depth`` key, no depth topic): the hands and intrinsics stay, the ground truth is the same.
    mix: "kitchen" (hands from afar, from beside or behind the objects, or already next to the
    part; distractors on the hand's way; pans, mugs, drawers of 1-3 drawer cabinets, doors of
    1-2 door cabinets that swing open, lids lifted off their pots; objects of the target's own kind) or "simple" (hands from afar only, no pans, no objects of the target's
    kind, nothing on the way: the clips every stage handles)."""
    w, h = size
    if w % 2 or h % 2:
        raise ValueError("width and height must be even for yuv420p")
    out = Path(out_dir)
    if mix not in MIXES:
        raise ValueError(f"mix must be one of {', '.join(MIXES)}, not {mix!r}")
    jobs = [(out, i, seed, (w, h), frames, joint_noise, fmt, mcap_color, mcap_depth, depth, mix)
            for i in range(clips)]
    if workers <= 1:
        return [_one(*job) for job in jobs]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(_one, *zip(*jobs)))


def _one(out: Path, index: int, seed: int, size: tuple[int, int], frames: int | None,
         joint_noise: tuple[float, float] = (0.0, 0.0), fmt: str = "mp4", mcap_color: str = "jpeg",
         mcap_depth: str = "16UC1", depth: bool = True, mix: str = "kitchen") -> Path:
    noise_rng = np.random.default_rng([seed, index, 1])
    return write_clip(make_clip(seed, index, size, frames, mix=mix), out, f"clip_{index:04d}", joint_noise, noise_rng, fmt,
                      mcap_color, mcap_depth, depth)
