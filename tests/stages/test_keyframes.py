"""keyframes: contact / pre-contact frames from sidecar hands and depth, and every reject path.

Reject paths (stages/keyframes/ and the stages/common.py helpers it calls):
- unsupported (backend sidecar): no sidecar hands; no sidecar depth (-> "no keyframes backend for this clip (...)")
- intrinsics(): no camera intrinsics
- no contact (two tips never touch with the hand at rest)
- no pre-contact frame within max_gap_s of contact (none, or the contact region hidden by an occluder)
- iter_depth_frames(): sidecar depth unreadable / too short ("sidecar depth: ...")
- read_rgb_frames(): video frames missing ("video: ...")
(iter_depth_frames' own "no depth" reject cannot fire here: unsupported() catches it first.)
"""
import cv2
import numpy as np
import pytest

from human2afford.media import decode_rgb, read_frames, to_metres
from stages.keyframes import KeyframesStage
from tests.helpers import write_video
from tests.stages.chain import (CLIPS, SIZE, assert_rejected_in_isolation, assert_unknown_backend_lists_known,
                                load_depth, mutate, run_stage, write_depth_npz)

STAGE = "keyframes"


def _run(chain, records, **config):
    return run_stage(KeyframesStage, chain.context, records, **config)


def test_contact_frame_matches_ground_truth(chain):
    clips = chain.input_of(STAGE)
    result = _run(chain, clips)
    assert result.rejects == []
    assert len(result.outputs) == CLIPS  # one contact event per synthetic clip
    for ev, clip in zip(result.outputs, clips):
        gt = chain.gt_of(ev)
        assert ev.clip_id == clip.clip_id
        assert ev.contact_frame == gt["contact_frame"]
        assert ev.hand_side == gt["hand_side"]
        # I_p precedes I_c, within max_gap_s (2 s), and before the object is lifted
        assert 0 < ev.contact_frame - ev.pre_contact_frame <= round(2.0 * clip.fps)
        assert ev.pre_contact_frame < gt["lift_start_frame"]
        assert (ev.event_index, ev.keyframe_source) == (0, "sidecar")
        # the PNGs are exactly the clip's decoded frames p and c
        frames = read_frames(clip.clip_uri, [ev.pre_contact_frame, ev.contact_frame])
        assert np.array_equal(decode_rgb(ev.rgb_p), frames[ev.pre_contact_frame])
        assert np.array_equal(decode_rgb(ev.rgb_c), frames[ev.contact_frame])
    # event ids are deterministic (resume relies on them) and distinct per clip
    again = _run(chain, clips[:1]).outputs[0]
    assert again.event_id == result.outputs[0].event_id
    assert len({ev.event_id for ev in result.outputs}) == CLIPS


def test_no_sidecar_hands_has_no_backend(chain):
    good = chain.record(STAGE, 0)
    bad = mutate(good, hands=[])
    rej = assert_rejected_in_isolation(_run(chain, [bad, good], backend="sidecar"), STAGE, bad, good,
                                       "no keyframes backend for this clip", "sidecar: needs sidecar hands")
    assert rej.event_id is None


def test_no_sidecar_depth_has_no_sidecar_backend(chain):
    """(``auto`` then takes the pixel path: see the pixel tests below.)"""
    good = chain.record(STAGE, 1)
    bad = mutate(good, depth_uri=None)
    assert_rejected_in_isolation(_run(chain, [bad, good], backend="sidecar"), STAGE, bad, good,
                                 "no keyframes backend for this clip", "sidecar: needs sidecar depth")


@pytest.mark.parametrize("missing", ["fx", "cy"])
def test_missing_intrinsics(chain, missing):
    good = chain.record(STAGE, 2)
    bad = mutate(good, **{missing: None})
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good, "no camera intrinsics")


def _approach_only(rec, gt):
    """The annotations stop before the hand reaches the object."""
    return [h.model_dump() for h in rec.hands if h.frame < gt["phases"]["approach"][1] - 4]


def _hovering(rec, gt):
    """The same hand motion 15 cm nearer the camera: the tips never reach any surface."""
    out = []
    for h in rec.hands:
        d = h.model_dump()
        cam = np.asarray(d["joints_cam"]).reshape(21, 3)
        cam[:, 2] -= 0.15
        d["joints_cam"] = cam.ravel().tolist()
        out.append(d)
    return out


@pytest.mark.parametrize("make_hands", [_approach_only, _hovering], ids=["approach-only", "hovering"])
def test_no_contact(chain, make_hands):
    good = chain.record(STAGE, 0)
    bad = mutate(good, hands=make_hands(good, chain.gt_of(good)))
    assert bad.hands  # still has hands: the sidecar backend takes it and finds no grasp
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "no contact", "two of the thumb/index/middle tips touch")


def test_no_pre_contact_frame_within_max_gap(chain):
    """Frame timing says 5 s per frame: no earlier frame lies within max_gap_s (2 s) of contact."""
    good = chain.record(STAGE, 1)
    c = chain.gt_of(good)["contact_frame"]
    bad = mutate(good, fps=0.2)
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "no pre-contact frame within 2 s of contact", f"(frame {c})")


def test_max_gap_config_bounds_the_pre_contact_search(chain):
    good = chain.record(STAGE, 0)
    result = _run(chain, [good], max_gap_s=0.01)
    assert result.outputs == []
    (rej,) = result.rejects
    assert rej.stage == STAGE and "no pre-contact frame within 0.01 s of contact" in rej.reason


def test_contact_region_hidden_by_an_occluder_before_contact(chain, tmp_path):
    """Something (an arm) stands 10 cm in front of the grasped part in every frame of the last
    second before contact: the hand leaves it free, but it is not in view, so no I_p."""
    good = chain.record(STAGE, 0)
    gt = chain.gt_of(good)
    c = gt["contact_frame"]
    depth = np.stack([to_metres(d) for d in load_depth(good.depth_uri)])
    tips = np.array(list(gt["fingertips_uv_contact"].values()))
    (u0, v0), (u1, v1) = np.maximum(tips.min(0) - 30, 0).astype(int), np.ceil(tips.max(0) + 30).astype(int)
    first = c - round(1.0 * good.fps)
    assert first > 0  # frames before that show the object, so the scene behind the occluder is known
    box = depth[first:c, v0:v1, u0:u1]
    box[box > 0] -= 0.10
    bad = mutate(good, depth_uri=write_depth_npz(tmp_path / "occluded.depth.npz", depth))
    result = _run(chain, [bad, good], max_gap_s=1.0)
    assert_rejected_in_isolation(result, STAGE, bad, good, "no pre-contact frame within 1 s", f"(frame {c})",
                                 "contact region in view")
    assert result.outputs[0].contact_frame == c


def test_depth_shorter_than_the_clip(chain, tmp_path):
    good = chain.record(STAGE, 0)
    short = write_depth_npz(tmp_path / "short.depth.npz", load_depth(good.depth_uri)[:10])
    bad = mutate(good, depth_uri=short)
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "sidecar depth:", "depth has 10 frames; frame 10 requested")


def test_depth_file_not_an_npz(chain, tmp_path):
    good = chain.record(STAGE, 0)
    junk = tmp_path / "junk.depth.npz"
    junk.write_bytes(b"not a zip archive" * 10)
    bad = mutate(good, depth_uri=str(junk))
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "sidecar depth:", "not an .npz archive")


def test_video_shorter_than_its_depth(chain, tmp_path):
    """The video lost frames after ingest (replaced by a 6-frame one): the key frames cannot be read."""
    good = chain.record(STAGE, 1)
    short = write_video(tmp_path / "short.mp4", frames=6, size=SIZE)
    bad = mutate(good, clip_uri=str(short))
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "video:", "past the decodable end (6 frames)")


def test_unknown_backend(chain):
    assert_unknown_backend_lists_known(KeyframesStage, chain.context)


# ---- the pixel path: given hands, no depth (backend "pixels") ----


def test_pixel_path_finds_the_grasp_without_depth(chain_no_depth):
    """Contact within a frame of the ground truth, I_p before it with the contact region free of
    the hand (and its forearm), the given hands passed on as they came."""
    clips = chain_no_depth.input_of(STAGE)
    result = _run(chain_no_depth, clips)
    assert result.rejects == [] and len(result.outputs) == CLIPS
    errors = []
    for ev in result.outputs:
        gt = chain_no_depth.gt_of(ev)
        assert ev.keyframe_source == "pixels" and ev.depth_uri is None
        errors.append(abs(ev.contact_frame - gt["contact_frame"]))
        assert 0 < ev.contact_frame - ev.pre_contact_frame <= round(2.0 * ev.fps)
        assert ev.hand_side == gt["hand_side"] and ev.hands_source == "sidecar"
    # at 240x180 the slowest closing (a drawer bar) reads as rest up to 3 frames early
    assert np.median(errors) <= 1 and max(errors) <= 3, errors


def test_pixel_path_without_a_grasp_says_so(chain_no_depth):
    """A hand that never rests with closed fingers (only the approach kept) is no grasp."""
    good = chain_no_depth.record(STAGE, 0)
    gt = chain_no_depth.gt_of(good)
    approach_end = gt["phases"]["approach"][1]
    bad = mutate(good, hands=[h.model_dump() for h in good.hands if h.frame < approach_end - 3])
    assert_rejected_in_isolation(_run(chain_no_depth, [bad, good]), STAGE, bad, good,
                                 "no grasp", "never closes its fingers and then holds still")


def test_pixel_path_hand_always_over_the_contact_region(chain_no_depth):
    """With the hand made to hover over the contact region from the first frame, there is no
    pre-contact view of the object: the reason says the hand never left it."""
    good = chain_no_depth.record(STAGE, 0)
    gt = chain_no_depth.gt_of(good)
    c = gt["contact_frame"]
    at_c = next(h for h in good.hands if h.frame == c).model_dump()
    hovering = [dict(at_c, frame=f) for f in range(0, gt["phases"]["close"][0] - 2)]
    rest = [h.model_dump() for h in good.hands if h.frame >= gt["phases"]["close"][0] - 2]
    bad = mutate(good, hands=hovering + rest)
    assert_rejected_in_isolation(_run(chain_no_depth, [bad, good]), STAGE, bad, good,
                                 "the hand never left the contact region")


def test_pixel_path_rejects_a_turning_camera(chain_no_depth, tmp_path):
    """The same clip filmed by a camera that pans 0.6 deg per frame (every frame warped by
    K R K^-1, the given joints rotated with it): I_p and I_c are too far apart in view."""
    import av

    from human2afford.geometry import project
    from human2afford.media import iter_frames
    from schemas import HandAnnotation

    good = chain_no_depth.record(STAGE, 0)
    kmat = np.array([[good.fx, 0, good.cx], [0, good.fy, good.cy], [0, 0, 1.0]])

    def turn(t):
        a = np.radians(0.6 * t)
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    path = tmp_path / "panning.mp4"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=int(round(good.fps)), options={"threads": "1"})
        stream.width, stream.height, stream.pix_fmt = good.width, good.height, "yuv420p"
        for t, rgb in iter_frames(good.clip_uri, range(good.num_frames)):
            h = kmat @ turn(t) @ np.linalg.inv(kmat)
            warped = cv2.warpPerspective(rgb, h, (good.width, good.height))
            out.mux(stream.encode(av.VideoFrame.from_ndarray(warped, format="rgb24")))
        out.mux(stream.encode(None))
    hands = []
    for a in good.hands:
        j = np.asarray(a.joints_cam).reshape(21, 3) @ turn(a.frame).T
        uv = project(j, good.fx, good.fy, good.cx, good.cy)
        hands.append(HandAnnotation(frame=a.frame, side=a.side, joints_cam=j.ravel().tolist(),
                                    joints_uv=uv.ravel().tolist()).model_dump())
    bad = mutate(good, clip_uri=str(path), hands=hands)
    rej = assert_rejected_in_isolation(_run(chain_no_depth, [bad, good]), STAGE, bad, good,
                                       "the camera turned", "between I_p")
    import re

    turned, p, c = (float(x) for x in re.search(r"turned ([0-9.]+) deg between I_p \(frame (\d+)\) and I_c "
                                                 r"\(frame (\d+)\)", rej.reason).groups())
    assert abs(turned - 0.6 * (c - p)) <= 0.6  # measured on the background, against the true pan


def test_pixel_path_unknown_verifier_is_a_config_error(chain_no_depth):
    from human2afford.config import ConfigError

    with pytest.raises(ConfigError, match="unknown keyframes verifier 'gemini'; known: none"):
        _run(chain_no_depth, [], verifier="gemini")


def test_a_hand_that_never_leaves_the_region_still_gives_i_p_where_the_patch_shows(chain):
    """A grasp that starts close to the part (a handle): with the strict region never free of the
    hand, I_p is the latest frame that shows the contact patch, no earlier than the strict one."""
    clips = chain.input_of(STAGE)
    strict = {ev.clip_id: ev for ev in _run(chain, clips).outputs}
    near = _run(chain, clips, contact_region_m=0.5)  # 50 cm: the hand is always that close
    assert near.rejects == [] and len(near.outputs) == len(strict)
    for ev in near.outputs:
        base = strict[ev.clip_id]
        assert ev.contact_frame == base.contact_frame
        assert base.pre_contact_frame <= ev.pre_contact_frame < ev.contact_frame
    # a patch the hand covers in every candidate frame is still a reject
    covered = _run(chain, clips[:1], contact_region_m=0.5, contact_patch_m=0.5, occluded_fraction_max=0.0)
    assert covered.outputs == [] and "contact region in view" in covered.rejects[0].reason


def _sidecar_backend(chain, **config):
    from human2afford.config import PipelineConfig
    from stages.keyframes import SidecarKeyframes
    cfg = PipelineConfig().stage_config(STAGE).model_copy(update=config)
    return SidecarKeyframes(KeyframesStage.config_model.model_validate(cfg.model_dump()), chain.context)


def test_a_touch_is_a_brush_when_the_patch_stays_as_it_was_after_the_hand_left(chain):
    kf = _sidecar_backend(chain)
    at_c = np.full(40, 0.60, np.float32)
    free = np.zeros(40, bool)
    assert kf._brushed(at_c, (at_c + 0.001, free), True)  # the surface is still there: a brush
    assert not kf._brushed(at_c, (at_c + 0.05, free), True)  # the object went with the hand: a grasp
    half = at_c.copy()
    half[:20] += 0.05
    assert not kf._brushed(at_c, (half, free), True)  # half of it changed (>= moved_fraction_min)
    assert not kf._brushed(at_c, None, True)  # never in sight again after the hand left: no evidence, kept
    assert kf._brushed(at_c, None, False)  # the hand never left before touching again: superseded
    assert kf._visible(at_c, at_c, free) and not kf._visible(at_c, at_c, np.ones(40, bool))


def test_left_frames_only_for_touches_the_same_hand_follows(chain):
    from stages.common import Hand
    kf = _sidecar_backend(chain)

    def hand(f, x):
        cam = np.zeros((21, 3))
        cam[:, 0], cam[:, 2] = x, 0.6
        return Hand(frame=f, side="right", joints_cam=cam, joints_uv=np.zeros((21, 2)))

    track = {f: hand(f, 0.0 if f <= 12 else 0.01 * (f - 12)) for f in range(40)}
    hands = {"right": track, "left": {f: hand(f, 0.0) for f in range(40)}}
    events = [(10, "right"), (12, "left"), (30, "right"), (35, "right")]
    left = kf._left_frames(hands, events)
    # right at 10 leaves at 17 (5 cm); left at 12 and right at 35 have no later touch of their hand;
    # right at 30 is followed by 35 and the hand (moving 1 cm a frame) is 5 cm away by frame 35 only
    assert left == {0: 17, 2: None}


def test_joint_noise_is_estimated_from_accelerations_not_motion():
    from stages.common import Hand
    from stages.keyframes import joint_noise_m
    rng = np.random.default_rng(0)
    t = np.arange(60)[:, None, None]
    path = np.zeros((60, 21, 3)) + 0.004 * t + 0.00005 * t ** 2 / 2  # 4 mm/frame, accelerating
    clean = {f: Hand(f, "right", path[f], np.zeros((21, 2))) for f in range(60)}
    noisy = {f: Hand(f, "right", path[f] + rng.normal(0, 0.001, (21, 3)), np.zeros((21, 2))) for f in range(60)}
    assert joint_noise_m(clean) < 0.0001  # a fast, smooth path is not noise
    assert 0.0008 < joint_noise_m(noisy) < 0.0012  # 1 mm of white noise
    assert joint_noise_m({0: clean[0], 5: clean[5]}) == 0.0  # no consecutive frames


def test_depth_replay_decodes_once_when_the_clip_fits_and_twice_when_not():
    from types import SimpleNamespace

    from stages.keyframes import DepthReplay

    frames = [np.full((2, 3), f, np.float32) for f in range(5)]
    decodes = []

    def decode(wanted):
        decodes.append(list(wanted))
        return ((f, frames[f]) for f in wanted)

    record = SimpleNamespace(num_frames=5, height=2, width=3)
    fits = DepthReplay(decode, record, max_bytes=5 * 2 * 3 * 4)
    first = [f for f, _ in fits(5)]
    second = [(f, d) for f, d in fits(3)]
    assert first == [0, 1, 2, 3, 4] and [f for f, _ in second] == [0, 1, 2]
    assert all(d is frames[f] for f, d in second) and len(decodes) == 1
    decodes.clear()
    too_long = DepthReplay(decode, record, max_bytes=5 * 2 * 3 * 4 - 1)
    list(too_long(5)), list(too_long(3))
    assert decodes == [[0, 1, 2, 3, 4], [0, 1, 2]]


def test_a_noisy_grasp_settles_where_its_closing_has_added_up():
    """Noisy joints: each step of a slow closing is within the rest limits, the closing as a whole
    is not; the contact frame is the first one with the grasp's final shape and place."""
    from stages.common import Hand
    from stages.keyframes import SidecarKeyframes

    base = np.random.default_rng(5).normal(0, 0.03, (21, 3)) + [0, 0, 0.5]
    hands = {}
    for f in range(10, 19):
        j = base.copy()
        j[8] += [0.001 * min(f - 10, 4), 0, 0]  # the index tip closes 1 mm a frame until frame 14
        hands[f] = Hand(f, "right", j, j[:, :2] * 500)
    run = list(range(10, 19))
    assert SidecarKeyframes._settled(hands, run, speed_m=0.0015, motion_m=0.002) == 13
    assert SidecarKeyframes._settled(hands, run, speed_m=0.01, motion_m=0.01) == 10  # all within: the run's start


def test_a_pause_in_a_noisy_closing_is_not_the_grasp():
    """Rests joined by a few frames of shape change are a slow closing's pauses: the last of them
    is the grasp. A rest followed by motion (the hand moved on, or let go) stays, and so does
    one followed by a change longer than the gap."""
    from stages.keyframes import SidecarKeyframes

    drop = SidecarKeyframes._closing_pauses_dropped
    closing = [[38, 39, 40], [43, 44, 45, 46, 47, 48]]
    assert drop(closing, changing={37, 41, 42}, gap=6) == [[43, 44, 45, 46, 47, 48]]
    # frames 41-42 not all changing (one moved): the hand went on, the first rest is a grasp
    assert drop(closing, changing={37, 41}, gap=6) == closing
    # a change longer than the gap: a regrasp, not one closing
    assert drop([[10, 11, 12], [20, 21, 22]], changing=set(range(13, 20)), gap=6) == [[10, 11, 12], [20, 21, 22]]
    # three pauses of one closing
    assert drop([[1, 2, 3], [5, 6, 7], [9, 10, 11]], changing={4, 8}, gap=6) == [[9, 10, 11]]
    assert drop([[1, 2, 3]], changing={4}, gap=6) == [[1, 2, 3]]


def test_pixel_path_takes_the_contact_patch_when_the_hand_starts_at_the_part():
    """A hand that starts next to the part (a handle) covers the contact region in every frame
    before contact but leaves the smaller contact patch free: I_p is the latest frame that shows
    the patch. A hand that covers the patch too gives none."""
    from types import SimpleNamespace

    from human2afford.config import KeyframesConfig
    from stages.common import Hand
    from stages.keyframes import PixelEvent, PixelKeyframes

    shape = (120, 160)
    joints = np.zeros((21, 2))
    joints[:, 0], joints[:, 1] = 80, 60
    joints[9] = (80, 100)  # the middle knuckle: a palm of 40 px from the wrist at (80, 60)
    hand_c = Hand(20, "right", np.zeros((21, 3)), joints)
    backend = PixelKeyframes(KeyframesConfig(), None)
    region = backend._region(hand_c, shape)  # 10 px around the tips
    patch = backend._region(hand_c, shape, backend.config.patch_frac)  # 4 px around them
    ring = region & ~patch
    assert ring.any() and patch.any()
    record = SimpleNamespace(height=shape[0], width=shape[1], fps=30.0)
    event = PixelEvent("right", 20, region)
    hands = {"right": {20: hand_c}}

    def silhouettes(covers):
        return lambda hands, f, shape, k: covers.get(f, np.zeros(shape, bool))

    backend._silhouettes = silhouettes({f: ring for f in range(20)})  # beside the tips all along
    assert backend._pre_contact_frame(record, hands, event, None) == 19
    backend._silhouettes = silhouettes({**{f: ring for f in range(20)}, 19: region, 18: patch})
    assert backend._pre_contact_frame(record, hands, event, None) == 17
    backend._silhouettes = silhouettes({f: region for f in range(20)})  # over the tips all along
    assert backend._pre_contact_frame(record, hands, event, None) is None
    backend._silhouettes = silhouettes({f: region for f in range(20) if f != 12})  # region free at 12
    assert backend._pre_contact_frame(record, hands, event, None) == 12


def test_a_touching_spell_that_flickers_for_a_frame_stays_one_spell():
    from stages.keyframes.annotated import bridged

    assert bridged([[1, 2], [4, 5], [9]], 1) == [[1, 2, 3, 4, 5], [9]]
    assert bridged([[1, 2], [4, 5]], 0) == [[1, 2], [4, 5]]


def test_a_noisy_grasp_held_briefly_before_a_slow_lift_settles_at_the_hold():
    """The rest test passes a slow lift with noisy joints; the run's last frame is then one the
    object rises in. The grasp settled where the hand took its final shape, not its final place."""
    from stages.common import Hand
    from stages.keyframes.annotated import SidecarKeyframes

    shape = np.random.default_rng(1).uniform(-0.04, 0.04, (21, 3))
    hands = {f: Hand(f, "right", shape + [0.0, -0.003 * max(0, f - 13), 0.5], np.zeros((21, 2)))
             for f in range(10, 20)}  # held 10-13, then rising 3 mm a frame
    assert SidecarKeyframes._settled(hands, list(range(10, 20)), 0.002, 0.004) == 10
