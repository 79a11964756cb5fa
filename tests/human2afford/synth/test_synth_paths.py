"""The harder clips of the synthetic generator: where the hand starts (near the part, beside it,
behind the objects), a distractor on the hand's way, pans, stacked drawers, objects of the
target's own kind, and the mask ground truth (the rigid thing that moves with the grasp).

Clips are small (160x120, 34 frames) and made with fixed discrete choices, so each test builds
only the geometry it checks (no video is encoded).
"""
from __future__ import annotations

import numpy as np
import pytest

from human2afford.synth import Choice, make_clip
from human2afford.synth import scene as sc
from human2afford.synth.clip import PATHS, draw_choice
from human2afford.synth.hand import PAIRS, TIP
from human2afford.synth.rigid import UP
from human2afford.synth.writer import ground_truth

SIZE, FRAMES = (160, 120), 34


def clip_of(shape: str, path: str = "far", over: bool = False, index: int = 0, pair: str = "thumb-index"):
    return make_clip(5, index, SIZE, FRAMES, Choice(pair, shape, "right", False, False, path, over))


def start_centre(clip) -> np.ndarray:
    """(3,) world: the midpoint of the pair's fingertips in frame 0."""
    fa, fb = PAIRS[clip.pair]
    return clip.joints[0][[TIP[fa], TIP[fb]]].mean(axis=0)


def test_drawer_mask0_is_the_front_with_its_handle():
    clip = clip_of("drawer")
    ids = clip.id_layer(0, hand=False).ids
    mask = clip.mask0()
    bar, front = ids == sc.TARGET, ids == sc.MOVER
    assert bar.any() and mask[bar].all() and mask[front].all()
    assert front.sum() > 2 * bar.sum()  # the front is most of the mask
    assert not mask[ids == sc.SUPPORT].any()  # the cabinet (and its other drawers) stays out
    gt = ground_truth(clip, "c", {})
    assert gt["object_kind"] == "drawer" and gt["functional_part"] is True
    lift = clip.timeline.lift_start
    moved = clip.object_prims(clip.frames - 1)
    assert all(np.linalg.norm(p.c - q.c) > 0.05 for p, q in zip(moved, clip.object_prims(lift - 1)))


def test_stacked_drawers_are_other_objects_of_the_kind():
    rng = np.random.default_rng(0)
    hues = np.array(sc.textures.OBJECT_HUES)
    targets = [sc.make_drawer(rng, "thumb-index", 0.008, hues, 0.0) for _ in range(12)]
    assert {t.siblings for t in targets} == {0, 1, 2}  # 1-3 drawers
    for t in targets:
        # the cabinet, then per closed drawer its front and a 3-part bar, all fixed
        assert len(t.fixed) == 1 + 4 * t.siblings and all(p.obj == sc.SUPPORT for p in t.fixed)
        assert [p.obj for p in t.movers] == [sc.MOVER, sc.MOVER] and all(p.obj == sc.TARGET for p in t.prims)


def test_pan_is_grasped_by_its_handle_and_masked_whole():
    clip = clip_of("pan", index=1)
    gt = ground_truth(clip, "c", {})
    assert gt["object_kind"] == "pan" and gt["grasp_part"] == "handle" and gt["functional_part"] is True
    assert clip.grasp.approach == "top"
    body, handle = clip.scene.target.prims
    assert np.hypot(*(clip.grasp.centre[:2] - body.c[:2])) > body.r + 0.03  # on the handle, off the body
    assert np.array_equal(clip.mask0(), clip.id_layer(0, hand=False).ids == sc.TARGET)


def test_near_start_is_next_to_the_part_far_start_is_not():
    near, far = clip_of("mug", "near"), clip_of("mug", "far")
    assert np.linalg.norm(start_centre(near) - near.grasp.centre) < 0.1
    assert np.linalg.norm(start_centre(far) - far.grasp.centre) > 0.12
    assert ground_truth(near, "c", {})["hand_path"] == "near"
    # frame 0 still shows the part whole: the hand is next to it, not over it
    hand = near.id_layer(0, scene=False).ids > 0
    assert not np.any(hand & (near.id_layer(0, hand=False).ids == sc.TARGET))


def test_behind_comes_from_the_far_side_of_the_object():
    clip = clip_of("box", "behind")
    away = clip.grasp.centre[:2] - clip.cameras[0].C[:2]  # horizontal, from the camera past the object
    away /= np.linalg.norm(away)
    assert (start_centre(clip) - clip.grasp.centre)[:2] @ away > 0.03
    assert clip.scene.hand_pref[:2] @ away > 0.3  # the person stands across the table


def test_beside_comes_in_from_the_side_of_the_part():
    clip = clip_of("cylinder", "beside")
    lateral = np.cross(UP, clip.grasp.z)
    lateral /= np.linalg.norm(lateral)
    assert abs((start_centre(clip) - clip.grasp.centre) @ lateral) > 0.07


@pytest.mark.parametrize("shape", ["box", "mug"])
def test_a_distractor_stands_on_the_hands_way(shape):
    clip = clip_of(shape, "far", over=True)
    (obstacle,) = [p for p in clip.scene.distractors if p.obj == sc.ON_THE_WAY]
    clearance = clip.clearance(sc.ON_THE_WAY)
    assert -0.0011 <= clearance <= 0.0125  # passed just over it, maybe brushing its top
    top = 2 * (obstacle.h[2] if isinstance(obstacle, sc.Box) else obstacle.hz)
    palms = clip.joints[: clip.timeline.approach][:, [0, 5, 9, 13, 17]].mean(axis=1)
    above = np.hypot(palms[:, 0] - obstacle.c[0], palms[:, 1] - obstacle.c[1]) < 0.05
    assert above.any() and np.all(palms[above, 2] > top)  # the palm travels over it
    assert np.hypot(*(obstacle.c[:2] - clip.scene.target.centre_xy)) > clip.scene.target.radius
    assert ground_truth(clip, "c", {})["passes_over"] is True


def test_objects_of_the_targets_kind():
    rng = np.random.default_rng(0)
    target = sc.make_mug(rng, "thumb-index", 0.008, np.array(sc.textures.OBJECT_HUES), 0.0)
    found = []
    for _ in range(20):
        prims, twins = sc.place_distractors(rng, target, np.array([1.0, 0, 0]), np.array(sc.textures.OBJECT_HUES),
                                            "thumb-index", 0.008)
        if twins:
            found.append(prims)
    assert found  # about a third of the scenes
    twin_id = max(p.obj for p in found[0])
    assert sum(p.obj == twin_id for p in found[0]) == len(target.prims)  # a whole mug: body and handle


def test_default_mix():
    rng = np.random.default_rng(0)
    choices = [draw_choice(rng) for _ in range(600)]
    assert {c.path for c in choices} == set(PATHS)
    assert not any(c.shape == "drawer" and c.path == "behind" for c in choices)
    assert not any(c.over and c.path == "near" for c in choices)
    assert np.mean([c.shape in ("drawer", "pan") for c in choices]) > 0.34  # always at a functional part
    assert np.mean([c.over for c in choices]) > 0.25
    assert {c.shape for c in choices} == set(sc.SHAPES)
