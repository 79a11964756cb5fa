"""dataset: the final training-sample rows (conventions' column table), and every reject path.

Reject paths (stages/dataset.py, stages/common.py's intrinsics):
- no camera intrinsics
The backend has no unsupported() reason. A contact record that breaks the sample schema (a
non-finite contact point, a non-unit quaternion) is an unforeseen error: it becomes an
"internal error in dataset" reject, the batch goes on.
"""
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from human2afford.media import decode_rgb
from schemas import TrainingSample
from stages.base import StageContext
from stages.dataset import DatasetStage
from tests.stages.chain import (CLIPS, assert_rejected_in_isolation, assert_unknown_backend_lists_known, mutate,
                                run_stage)

STAGE = "dataset"

# conventions.md, "Output: the training sample record": required columns and their Arrow types
REQUIRED = {
    "sample_id": pa.string(), "source": pa.string(), "clip_uri": pa.string(),
    "pre_contact_frame": pa.int32(), "contact_frame": pa.int32(), "instruction": pa.string(),
    "action": pa.string(), "object_category": pa.string(), "width": pa.int32(), "height": pa.int32(),
    "rgb": pa.binary(), "depth": pa.binary(), "mask": pa.binary(),
    "fx": pa.float32(), "fy": pa.float32(), "cx": pa.float32(), "cy": pa.float32(),
    "contact_uv": pa.list_(pa.float32(), 2), "contact_xyz": pa.list_(pa.float32(), 3),
    "contact_quat_wxyz": pa.list_(pa.float32(), 4), "finger_pair": pa.string(), "hand_side": pa.string(),
    "depth_source": pa.string(), "mask_source": pa.string(), "hand_source": pa.string(),
    "track_source": pa.string(),
}


def _run(chain, records, context=None, **config):
    return run_stage(DatasetStage, context or chain.context, records, **config)


def test_samples_carry_the_contact_records_fields(chain):
    records = chain.input_of(STAGE)
    result = _run(chain, records)
    assert result.rejects == [] and len(result.outputs) == CLIPS
    for s, r in zip(result.outputs, records):
        gt = chain.gt_of(r)
        assert (s.clip_uri, s.clip_id, s.source) == (r.clip_uri, r.clip_id, "human")
        assert (s.pre_contact_frame, s.contact_frame, s.event_index) == (r.pre_contact_frame, r.contact_frame, 0)
        assert s.contact_frame == gt["contact_frame"] and s.finger_pair == gt["finger_pair"]
        assert (s.rgb, s.depth, s.mask) == (r.rgb_p, r.depth_p, r.mask_p)  # all of I_p
        assert decode_rgb(s.rgb).shape == (s.height, s.width, 3) == (r.height, r.width, 3)
        assert (s.fx, s.fy, s.cx, s.cy) == (r.fx, r.fy, r.cx, r.cy)
        assert (s.contact_uv, s.contact_xyz, s.contact_quat_wxyz) == (r.contact_uv, r.contact_xyz, r.quat_wxyz)
        sidecar = json.loads(Path(r.clip_uri).with_suffix(".json").read_text())
        assert (s.hand_side, s.instruction, s.action, s.object_category) == (
            gt["hand_side"], sidecar["instruction"], sidecar["action"], sidecar["object"])
        assert (s.depth_source, s.mask_source, s.hand_source, s.track_source, s.keyframe_source) == (
            "sidecar", "depth-grabcut", "sidecar", "lk", "sidecar")
    # the rows form a table with the conventions' columns and types, and survive the round trip
    table = TrainingSample.to_table(result.outputs)
    for name, typ in REQUIRED.items():
        assert table.schema.field(name).type == typ, name
    back = TrainingSample.from_table(table)  # float32 columns: equal up to float32 rounding
    assert [b.sample_id for b in back] == [o.sample_id for o in result.outputs]
    assert all(np.allclose(b.contact_uv, o.contact_uv, atol=1e-4) and b.rgb == o.rgb for b, o in zip(back, result.outputs))
    assert TrainingSample.to_table(back).equals(table)


def test_sample_id_is_deterministic_and_keyed_by_the_config_chain(chain):
    records = chain.input_of(STAGE)
    ids = [s.sample_id for s in _run(chain, records).outputs]
    assert ids == [s.sample_id for s in _run(chain, records).outputs]
    assert len(set(ids)) == CLIPS and all(len(i) == 24 for i in ids)
    other = StageContext(storage=chain.context.storage, input_root=chain.context.input_root, chain_key="other-config")
    assert not set(ids) & {s.sample_id for s in _run(chain, records, context=other).outputs}
    moved = mutate(records[0], clip_id=records[0].clip_id, contact_frame=records[0].contact_frame + 1)
    assert _run(chain, [moved]).outputs[0].sample_id != ids[0]


def test_jpeg_rgb(chain):
    rec = chain.record(STAGE, 0)
    (s,) = _run(chain, [rec], rgb_format="jpeg", jpeg_quality=90).outputs
    assert s.rgb[:2] == b"\xff\xd8" and s.rgb != rec.rgb_p
    diff = np.abs(decode_rgb(s.rgb).astype(int) - decode_rgb(rec.rgb_p).astype(int))
    assert diff.mean() < 6
    assert s.depth == rec.depth_p  # depth and mask stay lossless PNG


def test_missing_intrinsics(chain):
    good = chain.record(STAGE, 1)
    bad = mutate(good, fy=None)
    assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good, "no camera intrinsics")


@pytest.mark.parametrize("field, value, where", [
    ("contact_uv", [float("nan"), 10.0], "contact_uv"),
    ("contact_xyz", [0.0, 0.0, float("inf")], "contact_xyz"),
    ("quat_wxyz", [0.5, 0.5, 0.5, 0.0], "contact_quat_wxyz"),
], ids=["nan-uv", "inf-xyz", "non-unit-quat"])
def test_a_record_that_breaks_the_sample_schema_is_rejected_alone(chain, field, value, where):
    good = chain.record(STAGE, 2)
    bad = mutate(good, **{field: value})
    rej = assert_rejected_in_isolation(_run(chain, [bad, good]), STAGE, bad, good,
                                       "internal error in dataset: ValidationError")
    assert where in rej.detail


def test_unknown_backend(chain):
    assert_unknown_backend_lists_known(DatasetStage, chain.context)


def test_confidence_is_the_product_of_the_stages_evidence_and_a_weak_link_lowers_it():
    from types import SimpleNamespace

    from stages.dataset import confidence

    clear = SimpleNamespace(hand_evidence=1.0, grasp_evidence=1.0, camera_evidence=1.0, mask_evidence=1.0,
                            track_occluded=[False] * 10, gmm_components=2, contact_support=20)
    assert confidence(clear) == 1.0
    weak_grasp = SimpleNamespace(**{**vars(clear), "grasp_evidence": 0.4})
    assert confidence(weak_grasp) == pytest.approx(0.4)
    hidden = SimpleNamespace(**{**vars(clear), "track_occluded": [True] * 10})  # the hand covers the grasp
    assert confidence(hidden) == 1.0
    product = SimpleNamespace(**{**vars(clear), "hand_evidence": 0.5, "camera_evidence": 0.8})
    assert confidence(product) == pytest.approx(0.4)
    thin_support = SimpleNamespace(**{**vars(clear), "contact_support": 2})
    assert confidence(thin_support) == pytest.approx(2 / 8)
    converted = SimpleNamespace(gmm_components=0, contact_support=0)  # a converter's record: no evidence fields
    assert confidence(converted) == 1.0
