import math

import pyarrow as pa
import pytest
from pydantic import ValidationError

from schemas import ClipRecord, HandAnnotation, RejectRecord, TrainingSample
from schemas.sidecar import Sidecar


def _sample(**over):
    base = dict(
        sample_id="s", source="human", clip_uri="/x/a.mp4", pre_contact_frame=1, contact_frame=5,
        instruction="pick up the mug", action="pick up", object_category="mug", width=4, height=3,
        rgb=b"r", depth=b"d", mask=b"m", fx=1.0, fy=1.0, cx=1.0, cy=1.0, contact_uv=[1.0, 2.0],
        contact_xyz=[0.125, 0.25, 0.5], contact_quat_wxyz=[1.0, 0.0, 0.0, 0.0], finger_pair="thumb-index",
        hand_side="right", depth_source="sidecar", mask_source="depth-grabcut", hand_source="sidecar",
        track_source="lk", keyframe_source="sidecar", intrinsics_source="sidecar", contact_xyz_source="depth",
        clip_id="c", event_index=0,
        grasp_centre_cam=[0.0, 0.0, 0.5], gmm_components=1, contact_support=10,
        confidence=0.75)
    base.update(over)
    return TrainingSample(**base)


def test_training_sample_schema_has_the_conventions_columns_and_types():
    schema = TrainingSample.arrow_schema()
    expect = {
        "sample_id": pa.string(), "source": pa.string(), "clip_uri": pa.string(),
        "pre_contact_frame": pa.int32(), "contact_frame": pa.int32(), "instruction": pa.string(),
        "action": pa.string(), "object_category": pa.string(), "width": pa.int32(), "height": pa.int32(),
        "rgb": pa.binary(), "depth": pa.binary(), "mask": pa.binary(), "fx": pa.float32(), "fy": pa.float32(),
        "cx": pa.float32(), "cy": pa.float32(), "contact_uv": pa.list_(pa.float32(), 2),
        "contact_xyz": pa.list_(pa.float32(), 3), "contact_quat_wxyz": pa.list_(pa.float32(), 4),
        "finger_pair": pa.string(), "hand_side": pa.string(), "depth_source": pa.string(),
        "mask_source": pa.string(), "hand_source": pa.string(), "track_source": pa.string(),
        "intrinsics_source": pa.string(), "contact_xyz_source": pa.string(), "confidence": pa.float32(),
    }
    for name, typ in expect.items():
        assert schema.field(name).type == typ, name
    assert schema.field("action").nullable and schema.field("object_category").nullable
    assert not schema.field("sample_id").nullable


def test_round_trip_through_arrow_keeps_values():
    rec = _sample()
    table = TrainingSample.to_table([rec, _sample(sample_id="t", action=None)])
    assert table.schema == TrainingSample.arrow_schema()
    back = TrainingSample.from_table(table)
    assert back[0] == TrainingSample.model_validate(rec.model_dump())
    assert back[1].action is None


@pytest.mark.parametrize("bad", [
    dict(contact_quat_wxyz=[0.0, 0.0, 0.0, 2.0]),       # not unit
    dict(contact_quat_wxyz=[-1.0, 0.0, 0.0, 0.0]),      # w < 0
    dict(contact_uv=[1.0]),                              # wrong length
    dict(contact_xyz=[0.0, math.nan, 0.5]),              # NaN
    dict(finger_pair="thumb-ring"),
    dict(hand_side="both"),
    dict(unknown_column=1),
    dict(confidence=1.5),                                # outside [0, 1]
    dict(confidence=-0.1),
])
def test_invalid_samples_are_refused(bad):
    with pytest.raises(ValidationError):
        _sample(**bad)


def test_nested_hand_annotations_become_structs():
    field = ClipRecord.arrow_schema().field("hands")
    assert pa.types.is_list(field.type) and pa.types.is_struct(field.type.value_type)
    with pytest.raises(ValidationError):
        HandAnnotation(frame=0, side="right", joints_cam=[0.0] * 60, joints_uv=[0.0] * 42)


def test_reject_record_empty_table_has_schema():
    t = RejectRecord.to_table([])
    assert t.num_rows == 0 and t.schema == RejectRecord.arrow_schema()


@pytest.mark.parametrize("payload, fragment", [
    ({"intrinsics": {"fx": 0, "fy": 500, "cx": 1, "cy": 1}}, "greater than 0"),
    ({"intrinsics": {"fx": -3, "fy": 500, "cx": 1, "cy": 1}}, "greater than 0"),
    ({"hands": [{"frame": 0, "side": "right", "joints_cam": [[0, 0, 1]] * 20, "joints_uv": [[0, 0]] * 21}]}, "21 joints"),
    ({"hands": [{"frame": 0, "side": "right", "joints_cam": [[0, 0, float("nan")]] * 21, "joints_uv": [[0, 0]] * 21}]}, "NaN"),
    ({"hands": [{"frame": 0, "side": "middle", "joints_cam": [[0, 0, 1]] * 21, "joints_uv": [[0, 0]] * 21}]}, "side"),
    # finite as float64, inf in the float32 columns records keep them in (found by fuzzing)
    ({"hands": [{"frame": 0, "side": "right", "joints_cam": [[0, 0, 1e308]] * 21, "joints_uv": [[0, 0]] * 21}]}, "float32"),
    ({"intrinsics": {"fx": 1e308, "fy": 500, "cx": 1, "cy": 1}}, "under 3.4e\\+38"),
    ({"intrinsics": {"fx": 500, "fy": 500, "cx": -1e39, "cy": 1}}, "under 3.4e\\+38"),
])
def test_sidecar_validation(payload, fragment):
    with pytest.raises(ValidationError, match=fragment):
        Sidecar.model_validate(payload)
