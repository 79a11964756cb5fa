"""workers/runner.py: a stored input row that no longer validates is its record's reject row."""
import math

from human2afford.config import load_config
from schemas import ClipRecord, HandAnnotation
from stages.base import StageContext
from stages.keyframes import KeyframesStage
from workers.runner import _validated


def _clip(name: str, joint: float) -> ClipRecord:
    cam = [0.0, 0.0, 0.5] * 21
    cam[2] = joint
    return ClipRecord(clip_id=name, clip_uri=f"/v/{name}.mp4", num_frames=10, width=64, height=48, fps=30.0,
                      hands=[HandAnnotation(frame=0, side="right", joints_cam=cam, joints_uv=[1.0, 1.0] * 21)])


def test_a_row_that_does_not_validate_is_a_reject_not_a_crash():
    # 1e308 is a finite float64 but inf once its float32 column holds it: the row reads back invalid
    table = ClipRecord.to_table([_clip("good", 0.5), _clip("bad", 1e308), _clip("also_good", 0.7)])
    assert math.isinf(table.column("hands").to_pylist()[1][0]["joints_cam"][2])
    stage = KeyframesStage(load_config(None, []).keyframes, StageContext(storage=None, input_root="/v", chain_key="k"))
    records, rejects = _validated(stage, table)
    assert [r.clip_id for r in records] == ["good", "also_good"]
    (reject,) = rejects
    assert (reject.clip_id, reject.clip_uri, reject.stage) == ("bad", "/v/bad.mp4", "keyframes")
    assert "internal error" in reject.reason and "non-finite" in reject.detail
    assert _validated(stage, ClipRecord.to_table([_clip("good", 0.5)]))[1] == []
