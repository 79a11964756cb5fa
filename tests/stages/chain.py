"""Real records for the stage tests: synthetic clips (with ground truth) run through the real stages.

Nothing here mocks the code under test. :func:`build_chain` lists the clips, runs the real ingest
backend and then every later stage in DAG order, keeping each stage's outputs; a test takes the
records a stage consumes, mutates a copy (re-validated through the record model) so that one reject
path fires, and runs the stage on ``[bad, good]`` to check the reject and the failure isolation.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from human2afford.config import ConfigError, PipelineConfig
from human2afford.dag import STAGES
from human2afford.inputs import list_clips
from human2afford.scoring import clip_stem, load_ground_truth
from human2afford.storage import Storage
from schemas import RejectRecord
from schemas.arrow import Record
from stages.base import Stage, StageContext, StageResult

CLIPS, SEED, SIZE = 3, 7, (240, 180)
STAGE_NAMES = [s.name for s in STAGES]


@dataclass
class Chain:
    root: Path
    context: StageContext
    outputs: dict[str, list[Record]]  # stage name -> its outputs over all clips
    gt: dict[str, dict]               # clip stem -> ground truth (scoring.load_ground_truth)

    def input_of(self, stage: str) -> list[Record]:
        """The records ``stage`` consumes: the outputs of the stage before it."""
        return self.outputs[STAGE_NAMES[STAGE_NAMES.index(stage) - 1]]

    def record(self, stage: str, index: int = 0) -> Record:
        """The input record of ``stage`` for clip ``index`` (one contact event per synthetic clip)."""
        (rec,) = [r for r in self.input_of(stage) if clip_stem(r.clip_uri) == f"clip_{index:04d}"]
        return rec

    def gt_of(self, record: Record) -> dict:
        return self.gt[clip_stem(record.clip_uri)]


def build_chain(root: Path, depth: bool = True) -> Chain:
    """``depth=False``: the same clips without depth files (given hands, no depth: the pixel path)."""
    from human2afford.synth import generate

    generate(root, CLIPS, seed=SEED, size=SIZE, depth=depth, mix="simple")  # clips every stage handles
    storage = Storage()
    context = StageContext(storage=storage, input_root=str(root), chain_key="tests-chain")
    records: list[Record] = list_clips(str(root), storage)
    outputs: dict[str, list[Record]] = {}
    for stage_cls in STAGES:
        result = run_stage(stage_cls, context, records)
        # the chain must be clean, or every later test would silently run on fewer records
        assert result.rejects == [], f"{stage_cls.name} rejected a good synthetic clip: {result.rejects}"
        assert len(result.outputs) == CLIPS, f"{stage_cls.name}: {len(result.outputs)} outputs"
        outputs[stage_cls.name] = records = result.outputs
    return Chain(root, context, outputs, load_ground_truth(root))


def make_stage(stage_cls: type[Stage], context: StageContext, **config) -> Stage:
    cfg = PipelineConfig().stage_config(stage_cls.name).model_copy(update=config)
    stage = stage_cls(stage_cls.config_model.model_validate(cfg.model_dump()), context)
    stage.setup()
    return stage


def run_stage(stage_cls: type[Stage], context: StageContext, records: list[Record], **config) -> StageResult:
    return make_stage(stage_cls, context, **config).process_batch(records)


def mutate(record: Record, **changes) -> Record:
    """A validated copy of ``record`` with ``changes``, under a clip id of its own."""
    data = {**record.model_dump(), "clip_id": "bad-" + record.clip_id, **changes}
    return type(record).model_validate(data)


def hands_without(record: Record, frame: int) -> list[dict]:
    """The record's sidecar hands as dicts, without the entries of ``frame``."""
    return [h.model_dump() for h in record.hands if h.frame != frame]


def assert_rejected_in_isolation(result: StageResult, stage: str, bad: Record, good: Record,
                                 *words: str) -> RejectRecord:
    """``bad`` became the batch's only reject (this stage, reason holding ``words``); ``good``
    still produced its output(s)."""
    assert len(result.rejects) == 1, [r.reason for r in result.rejects]
    (rej,) = result.rejects
    assert rej.stage == stage
    assert (rej.clip_id, rej.clip_uri) == (bad.clip_id, bad.clip_uri)
    assert rej.event_id == getattr(bad, "event_id", None)
    for w in words:
        assert w in rej.reason, f"{w!r} not in reason {rej.reason!r}"
    assert result.outputs, "the good record of the batch produced nothing"
    assert {o.clip_id for o in result.outputs} == {good.clip_id}
    return rej


def assert_unknown_backend_lists_known(stage_cls: type[Stage], context: StageContext) -> None:
    known = ", ".join(["auto", *stage_cls.registry.names()])
    cfg = stage_cls.config_model(backend="no-such-backend")
    for call in (lambda: stage_cls.validate_config(cfg), lambda: stage_cls(cfg, context)):
        try:
            call()
        except ConfigError as e:
            assert str(e) == f"unknown {stage_cls.name} backend 'no-such-backend'; known: {known}"
        else:
            raise AssertionError(f"{stage_cls.name}: unknown backend accepted")


def write_depth_npz(path: Path, depth_m: np.ndarray) -> str:
    """A sidecar-style depth archive (``depth`` [T, H, W] float32 metres); returns its path."""
    np.savez_compressed(path, depth=np.asarray(depth_m, np.float32))
    return str(path)


def load_depth(uri: str) -> np.ndarray:
    with np.load(uri) as z:
        return z["depth"]
