"""hand (sidecar): the given joints at I_c and I_p, and every reject path.

Reject paths (stages/hand.py):
- unsupported: no sidecar hands (-> "no hand backend for this clip (sidecar: needs sidecar hands)")
- no hand of the event's side annotated at the contact frame
"""
import numpy as np

from stages.hand import HandStage
from tests.stages.chain import (CLIPS, assert_rejected_in_isolation, assert_unknown_backend_lists_known,
                                hands_without, mutate, run_stage)

STAGE = "hand"
TIP = {"thumb": 4, "index": 8, "middle": 12}


def _run(chain, records, **config):
    return run_stage(HandStage, chain.context, records, **config)


def _annotation(record, frame):
    (a,) = [h for h in record.hands if h.frame == frame and h.side == record.hand_side]
    return a


def test_joints_are_the_annotated_hand_at_contact_and_pre_contact(chain):
    records = chain.input_of(STAGE)
    result = _run(chain, records)
    assert result.rejects == [] and len(result.outputs) == CLIPS
    for out, rec in zip(result.outputs, records):
        gt = chain.gt_of(rec)
        assert out.hand_source == "sidecar" and out.event_id == rec.event_id
        at_c, at_p = _annotation(rec, rec.contact_frame), _annotation(rec, rec.pre_contact_frame)
        assert out.joints_cam_c == at_c.joints_cam and out.joints_uv_c == at_c.joints_uv
        assert out.joints_cam_p == at_p.joints_cam and out.joints_uv_p == at_p.joints_uv
        uv_c = np.reshape(out.joints_uv_c, (21, 2))
        cam_c = np.reshape(out.joints_cam_c, (21, 3))
        for finger, j in TIP.items():  # the ground truth's fingertips at the contact frame
            assert np.allclose(uv_c[j], gt["fingertips_uv_contact"][finger], atol=1e-3)
            assert np.allclose(cam_c[j], gt["fingertips_cam_contact"][finger], atol=1e-5)
        assert not np.allclose(out.joints_cam_p, out.joints_cam_c)  # the hand moved between I_p and I_c


def test_no_hand_at_the_pre_contact_frame_leaves_its_joints_empty(chain):
    rec = chain.record(STAGE, 0)
    (out,) = _run(chain, [mutate(rec, hands=hands_without(rec, rec.pre_contact_frame))]).outputs
    assert out.joints_cam_p is None and out.joints_uv_p is None
    assert out.joints_cam_c == _annotation(rec, rec.contact_frame).joints_cam


def test_no_sidecar_hands_has_no_backend(chain):
    good = chain.record(STAGE, 1)
    bad = mutate(good, hands=[])
    assert_rejected_in_isolation(_run(chain, [bad, good], backend="sidecar"), STAGE, bad, good,
                                 "no hand backend for this clip", "sidecar: needs sidecar hands")


def test_no_hand_annotated_at_the_contact_frame(chain):
    good = chain.record(STAGE, 2)
    c = good.contact_frame
    bad = mutate(good, hands=hands_without(good, c))
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 f"no {good.hand_side} hand annotated at contact frame {c}")


def test_only_the_other_hand_at_the_contact_frame(chain):
    """The contact frame has a hand, but of the other side: the event's hand is not there."""
    good = chain.record(STAGE, 0)
    c, other = good.contact_frame, {"left": "right", "right": "left"}[good.hand_side]
    hands = [dict(h.model_dump(), side=other) if h.frame == c else h.model_dump() for h in good.hands]
    bad = mutate(good, hands=hands)
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                 f"no {good.hand_side} hand annotated at contact frame {c}")


def test_unknown_backend(chain):
    assert_unknown_backend_lists_known(HandStage, chain.context)


def test_noisy_given_joints_are_averaged_over_the_frames_the_hand_rests_from_contact():
    from human2afford.config import HandConfig
    from stages.common import Hand
    from stages.hand import SidecarHand

    rng = np.random.default_rng(0)
    true = rng.uniform(-0.05, 0.05, (21, 3)) + [0.0, 0.0, 0.5]
    noisy = {f: Hand(f, "right", true + rng.normal(0, 0.003, (21, 3)), np.zeros((21, 2))) for f in range(10)}
    backend = SidecarHand(HandConfig(), None)
    settled = backend._settled(noisy, 4)
    mean = np.mean([noisy[f].joints_cam for f in (4, 5, 6)], axis=0)
    assert settled.frame == 4 and np.allclose(settled.joints_cam, mean)
    assert np.abs(settled.joints_cam - true).mean() < np.abs(noisy[4].joints_cam - true).mean()
    clean = {f: Hand(f, "right", true.copy(), np.zeros((21, 2))) for f in range(10)}
    assert backend._settled(clean, 4) is clean[4]  # exact joints are taken as they are
    assert SidecarHand(HandConfig(settle_frames=1), None)._settled(noisy, 4) is noisy[4]
