import pytest

from human2afford.config import ConfigError, StageConfig
from human2afford.storage import Storage
from schemas import RejectRecord
from stages.base import Backend, Registry, Reject, Stage, StageContext

REG = Registry("demo")


@REG.register("picky")
class Picky(Backend):
    def unsupported(self, record):
        return None if record.clip_id.startswith("p") else "only clips starting with p"

    def process(self, record):
        return [record]


@REG.register("broken")
class Broken(Backend):
    def process(self, record):
        if record.clip_id == "boom":
            raise ZeroDivisionError("hostile input")
        if record.clip_id == "nope":
            raise Reject("a clear reason")
        return [record]


class DemoStage(Stage):
    name = "demo"
    config_model = StageConfig
    input_model = RejectRecord
    output_model = RejectRecord
    registry = REG


def _rec(cid):
    return RejectRecord(clip_id=cid, clip_uri=f"/{cid}.mp4", stage="x", reason="r")


def _stage(backend="auto"):
    return DemoStage(StageConfig(backend=backend), StageContext(storage=Storage(), input_root="/"))


def test_unknown_backend_lists_known_names():
    with pytest.raises(ConfigError, match="known: auto, picky, broken"):
        _stage("nope")


def test_auto_picks_the_first_backend_that_can_and_isolates_failures():
    result = _stage().process_batch([_rec("p1"), _rec("boom"), _rec("nope"), _rec("ok")])
    assert [r.clip_id for r in result.outputs] == ["p1", "ok"]
    reasons = {r.clip_id: r.reason for r in result.rejects}
    assert reasons["boom"] == "internal error in demo: ZeroDivisionError"
    assert reasons["nope"] == "a clear reason"
    assert all(r.stage == "demo" for r in result.rejects)


def test_named_backend_that_cannot_handle_gives_its_reason():
    result = _stage("picky").process_batch([_rec("q")])
    assert result.rejects[0].reason == "no demo backend for this clip (picky: only clips starting with p)"
