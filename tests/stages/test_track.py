"""track (lk): object points from I_p to I_c, and every reject path.

Reject paths (stages/track.py and the stages/common.py helpers it calls):
- no camera intrinsics
- more frames between I_p and I_c than max_frames_chained
- no object points to track (empty mask)
- iter_rgb_frames(): video frames missing ("video: ...")
- iter_depth_frames(): sidecar depth too short ("sidecar depth: ...")
The backend has no unsupported() reason; iter_depth_frames' "no depth" reject cannot fire (depth
is only read when the record has it).
"""
import numpy as np

from human2afford.config import TrackConfig
from human2afford.media import decode_mask, encode_mask, to_metres
from stages.track import TrackStage
from tests.helpers import write_video
from tests.stages.chain import (CLIPS, SIZE, assert_rejected_in_isolation, assert_unknown_backend_lists_known,
                                load_depth, mutate, run_stage, write_depth_npz)

STAGE = "track"


def _run(chain, records, **config):
    return run_stage(TrackStage, chain.context, records, **config)


def _points(out):
    return np.reshape(out.track_points_p, (-1, 2)), np.reshape(out.track_points_c, (-1, 2)), np.array(out.track_occluded)


def test_tracks_on_the_synthetic_clips(chain):
    records = chain.input_of(STAGE)
    result = _run(chain, records)
    assert result.rejects == [] and len(result.outputs) == CLIPS
    for out, rec in zip(result.outputs, records):
        start, end, occluded = _points(out)
        assert 8 <= len(start) <= 300 and len(end) == len(occluded) == len(start)
        assert out.track_source == "lk" and out.event_id == rec.event_id
        mask = decode_mask(rec.mask_p)  # every point starts on the object in I_p
        assert mask[np.rint(start[:, 1]).astype(int), np.rint(start[:, 0]).astype(int)].all()
        assert np.isfinite(end).all()
    # The target is static until the lift (after I_c); a jittering camera moves it by < 0.4 deg +
    # 2 mm (synth/clip.py), < 3 px here. clip_0001 (a drawer handle that the arm sweeps over)
    # drifted ~25 px while a few dragged points could bend the motion model.
    for i in range(len(records)):
        start, end, _ = _points(result.outputs[i])
        assert np.median(np.linalg.norm(end - start, axis=1)) < 3.0, records[i].clip_uri


def _moving_noise_record(chain, tmp_path, hands=()):
    """A pose record whose video is moving noise (content shifts 1 px left per frame; tests.helpers),
    with a rectangle as the object's mask and no depth: the true motion from I_p to I_c is known."""
    rec = chain.record(STAGE, 0)
    video = write_video(tmp_path / "noise.mp4", frames=20, size=SIZE)
    mask = np.zeros((SIZE[1], SIZE[0]), bool)
    mask[60:120, 90:160] = True
    return mutate(rec, clip_uri=str(video), num_frames=20, depth_uri=None, hands=list(hands),
                  pre_contact_frame=2, contact_frame=12, mask_p=encode_mask(mask))


def test_known_motion_is_tracked(chain, tmp_path):
    rec = _moving_noise_record(chain, tmp_path)
    (out,) = _run(chain, [rec]).outputs
    start, end, occluded = _points(out)
    assert not occluded.any()
    assert np.abs(end - (start + [-10.0, 0.0])).max() < 0.25  # 10 frames, 1 px each


def test_points_covered_by_the_hand_follow_the_object_motion(chain, tmp_path):
    """A hand passes over the left part of the object in frames 5-8: its points are marked lost
    and follow the motion fitted to the points still seen, so they still end where the object is."""
    hands = []
    for f in range(5, 9):
        uv = np.linspace([95.0, 65.0], [115.0, 115.0], 21)
        cam = np.column_stack([np.zeros((21, 2)), np.full(21, 0.5)])
        hands.append({"frame": f, "side": chain.record(STAGE, 0).hand_side,
                      "joints_cam": cam.ravel().tolist(), "joints_uv": uv.ravel().tolist()})
    rec = _moving_noise_record(chain, tmp_path, hands)
    (out,) = _run(chain, [rec]).outputs
    start, end, occluded = _points(out)
    assert 0 < occluded.sum() < len(occluded)
    assert np.abs(end - (start + [-10.0, 0.0])).max() < 0.5


def test_missing_intrinsics(chain):
    good = chain.record(STAGE, 0)
    bad = mutate(good, fy=None)
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good, "no camera intrinsics")


def test_too_many_frames_between_the_key_frames(chain):
    records = sorted(chain.input_of(STAGE), key=lambda r: r.contact_frame - r.pre_contact_frame)
    good, bad = records[0], records[-1]
    limit, gap = good.contact_frame - good.pre_contact_frame, bad.contact_frame - bad.pre_contact_frame
    assert gap > limit
    result = _run(chain, [bad, good], max_frames_chained=limit)
    assert_rejected_in_isolation(result, STAGE, bad, good,
                                 f"track: {gap} frames between I_p and I_c; at most {limit} tracked")


def test_empty_mask_has_no_points(chain):
    good = chain.record(STAGE, 1)
    bad = mutate(good, mask_p=encode_mask(np.zeros((good.height, good.width), bool)))
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "track: no object points to track (empty mask)")


def test_video_ends_before_the_contact_frame(chain, tmp_path):
    good = chain.record(STAGE, 0)
    n = good.pre_contact_frame + 3
    short = write_video(tmp_path / "short.mp4", frames=n, size=SIZE)
    bad = mutate(good, clip_uri=str(short))
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "video:", f"past the decodable end ({n} frames)")


def test_depth_ends_before_the_contact_frame(chain, tmp_path):
    good = chain.record(STAGE, 2)
    n = good.pre_contact_frame + 2 * TrackConfig().frame_step  # a frame the track steps through
    assert n < good.contact_frame
    short = write_depth_npz(tmp_path / "short.depth.npz", to_metres(load_depth(good.depth_uri)[:n]))
    bad = mutate(good, depth_uri=short)
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 "sidecar depth:", f"depth has {n} frames; frame {n} requested")


def test_unknown_backend(chain):
    assert_unknown_backend_lists_known(TrackStage, chain.context)
