"""The oracle stand-ins' truth: a frame is found from what a model is shown (resized, its aspect
changed), and a scene point is followed through the true cameras."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from human2afford.media import iter_frames
from human2afford.oracles.truth import TruthIndex


@pytest.fixture(scope="module")
def index(tmp_path_factory):
    from human2afford.synth import generate

    root = tmp_path_factory.mktemp("oracle_truth")
    generate(root, 6, seed=3, size=(240, 180))
    return TruthIndex.of(root)


def test_a_frame_is_found_from_a_resized_copy(index):
    for stem, clip in index.clips.items():
        frames = dict(iter_frames(str(index.folder / f"{stem}.mp4"), range(0, clip.gt["frames"], 7)))
        for f, rgb in frames.items():
            shown = cv2.resize(rgb, (331, 97), interpolation=cv2.INTER_LINEAR).astype(np.float32)
            found, frame = index.find(shown)
            # the same clip, and a frame that looks the same (a resting hand repeats a frame)
            assert found.stem == stem
            again = dict(iter_frames(str(index.folder / f"{stem}.mp4"), [frame]))[frame]
            assert np.abs(again.astype(int) - rgb).mean() < 1.0


def test_scene_points_follow_the_true_cameras(index):
    jittered = [c for c in index.clips.values() if c.gt.get("camera_poses")]
    still = [c for c in index.clips.values() if not c.gt.get("camera_poses")]
    assert jittered and still, "seed 3 makes both kinds"
    for clip in jittered + still:
        ys, xs = np.nonzero(clip.masks[0])
        uv = np.c_[xs, ys][:: max(1, len(xs) // 50)].astype(float) + 0.5
        there, seen = clip.carry(uv, 0, 5)
        back, _ = clip.carry(there, 5, 0)
        moved = np.linalg.norm(there - uv, axis=1)
        if clip in still:
            assert moved.max() < 1e-6  # a still camera, a resting object: every point stays
        else:
            assert 0 < moved.mean() < 6  # the handheld wobble: a few pixels
            assert np.median(np.linalg.norm(back - uv, axis=1)) < 0.75  # and back again
        # before the hand comes, the target's points land on the target
        assert seen.mean() > 0.9 and clip.masks[5][there[:, 1].astype(int), there[:, 0].astype(int)].mean() > 0.85
