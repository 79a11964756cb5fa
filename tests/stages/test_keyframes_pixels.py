"""keyframes, pixel path with estimated hands: track sides, arrivals of a quick reach, and the
rules that keep a sample off a clip that shows no approach (stages/keyframes/pixels.py)."""
from types import SimpleNamespace

import numpy as np
import pytest

from human2afford.config import KeyframesConfig
from human2afford.handpose import HandEstimate
from human2afford.motion import CameraPath
from stages.common import Hand
from stages.keyframes.pixels import PixelEvent, PixelKeyframes, sides_by_track

PALM_PX = 40.0


def _hand(f: int, wrist_uv, side: str = "right") -> Hand:
    """A flat hand: wrist at ``wrist_uv``, fingers pointing up (-v), palm PALM_PX long."""
    wrist = np.asarray(wrist_uv, float)
    uv = np.array([wrist + [dx, -dy] for dx, dy in
                   [(0, 0)] + [(-20 + 2 * i, 10 + 8 * i) for i in range(4)]
                   + [(x, PALM_PX + 14 * i) for x in (-8, 0, 8, 16) for i in range(4)]], float)
    return Hand(f, side, np.c_[np.zeros((21, 2)), np.full(21, 0.5)], uv)


def _backend(**cfg) -> PixelKeyframes:
    backend = PixelKeyframes.__new__(PixelKeyframes)
    backend.config = KeyframesConfig(**cfg)
    return backend


def _estimate(track: int, p_right: float, score: float = 0.9) -> HandEstimate:
    return HandEstimate(side="right" if p_right >= 0.5 else "left", score=score, joints_uv=np.zeros((21, 2)),
                        joints_cam=np.zeros((21, 3)), track_id=track, side_score=p_right)


def test_a_track_keeps_one_side_its_whole_clip_vote():
    found = [(0, _estimate(0, 1.0)), (1, _estimate(0, 0.0)), (2, _estimate(0, 1.0)), (3, _estimate(0, 1.0))]
    assert [e.side for _, e in sides_by_track(found)] == ["right"] * 4


def test_two_hands_seen_together_with_one_side_split_the_weaker_voter_flips():
    found = [(f, _estimate(0, 0.0)) for f in range(4)]                       # sure: left
    found += [(f, _estimate(1, 0.0 if f < 3 else 1.0)) for f in range(1, 5)]  # 3 of 4 frames left
    sides = {(f, e.track_id): e.side for f, e in sides_by_track(found)}
    assert {s for (f, t), s in sides.items() if t == 0} == {"left"}
    assert {s for (f, t), s in sides.items() if t == 1} == {"right"}


def test_two_tracks_of_one_side_at_different_times_keep_it():
    found = [(f, _estimate(0, 0.0)) for f in range(3)] + [(f, _estimate(1, 0.0)) for f in range(5, 8)]
    assert {e.side for _, e in sides_by_track(found)} == {"left"}


def _path(speeds_px: list[float]) -> dict[int, Hand]:
    """A hand moving right at the given per-frame speeds (pixels)."""
    u, hands = 100.0, {}
    for f, step in enumerate(speeds_px + [0.0]):
        hands[f] = _hand(f, (u, 300.0))
        u += step
    return hands


def test_a_quick_reach_that_stops_for_a_frame_where_it_meets_the_object_is_an_arrival():
    still = CameraPath({})
    # 15 frames at 12 px (0.3 palms) a frame, one frame nearly still at 15, then on together
    hands = _path([12.0] * 15 + [0.5] + [10.0] * 10)
    assert _backend()._arrival_frames(hands, still, fps=30.0) == [15]


def test_a_hand_passing_at_constant_speed_or_drifting_slowly_does_not_arrive():
    still = CameraPath({})
    assert _backend()._arrival_frames(_path([12.0] * 30), still, fps=30.0) == []
    # a stop after creeping 2 px a frame: 0.75 palms of travel is no approach
    assert _backend()._arrival_frames(_path([2.0] * 15 + [0.0] + [2.0] * 10), still, fps=30.0) == []


def test_the_pre_contact_frame_is_one_in_which_the_estimator_found_the_hand():
    record = SimpleNamespace(height=480, width=640, fps=30.0)
    hands = {"right": {f: _hand(f, (100.0 + 20 * f, 300.0)) for f in range(16)}}
    backend = _backend()
    k = SimpleNamespace(fx=500.0)
    contact = hands["right"][15]
    e = PixelEvent("right", 15, backend._region(contact, (480, 640)), estimated=True)
    seen = backend._pre_contact_frame(record, hands, e, k, detected=set(range(16)))
    assert seen is not None and seen < 15
    # the same hand, found by the estimator only at the contact and in the first frames: I_p is
    # one of those, never a frame in which the hand was only filled in
    only = {0, 1, 15}
    assert backend._pre_contact_frame(record, hands, e, k, detected=only) in (0, 1)
    assert backend._pre_contact_frame(record, hands, e, k, detected={15}) is None


def test_a_hand_found_in_few_frames_between_i_p_and_i_c_is_no_sample():
    backend = _backend(min_hand_seen_frac=0.5)
    e = PixelEvent("right", 20, np.zeros((4, 4), bool), pre=10)
    assert backend._hand_seen(e, {"right": {10, 20}}, step=1) is not None and "found in only 18%" in \
        backend._hand_seen(e, {"right": {10, 20}}, step=1)
    assert e.hand_evidence == pytest.approx(2 / 11)
    assert "not found at contact" in backend._hand_seen(e, {"right": set(range(10, 20))}, step=1)
    assert backend._hand_seen(e, {"right": set(range(10, 21))}, step=1) is None and e.hand_evidence == 1.0
    assert backend._hand_seen(e, None, step=1) is None  # given hands: what the sidecar says is the truth


def test_a_hand_that_rests_on_the_object_to_the_end_of_the_clip_shows_no_grasp():
    e = PixelEvent("right", 20, np.zeros((4, 4), bool), pre=10, verify_until=None)
    why = _backend()._brush({}, e, {}, None)
    assert why is not None and "never seen to go with it" in why
    assert _backend(require_moved_with_hand=False)._brush({}, e, {}, None) is None and e.grasp_evidence < 0.5
