"""The stage contract.

A stage has a name, its resources, a typed config, a ``setup()`` that loads models once, and a batch
function from input records to output records or reject records. The work itself is done by a
backend chosen by name from the stage's registry (``auto`` picks, per record, the first registered
backend that can handle it). Stages never import Ray: ``workers/`` maps them onto Ray tasks.
"""
from __future__ import annotations

import traceback
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar, Generic, TypeVar

from human2afford.config import StageConfig
from human2afford.registry import Registry  # noqa: F401 -- the stages take it from here
from human2afford.storage import Storage
from schemas import RejectRecord
from schemas.arrow import Record

In = TypeVar("In", bound=Record)
Out = TypeVar("Out", bound=Record)


class Reject(Exception):
    """Raised by a backend for an input it cannot turn into output; ``reason`` is user-facing."""

    def __init__(self, reason: str, detail: str | None = None):
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class EventReject:
    """Returned among a backend's outputs when one event of a record fails and the others do not
    (raise :class:`Reject` when the whole record fails): it becomes that event's reject row."""

    reason: str
    event_id: str | None = None
    detail: str | None = None


@dataclass(frozen=True)
class Resources:
    """What one task or actor of the stage needs (Ray scheduling hints)."""

    num_cpus: float = 1.0
    num_gpus: float = 0.0


@dataclass
class StageContext:
    """What a stage may reach: storage (with its options) and the input root for confinement."""

    storage: Storage
    input_root: str
    chain_key: str = ""  # hash of this stage's config and every upstream stage's


class Backend(ABC, Generic[In, Out]):
    """One way of doing a stage's work. Subclasses register with ``@REGISTRY.register(name)``."""

    name: ClassVar[str] = ""
    batches: ClassVar[bool] = False  # True: prefetch(records) runs its model over a stage's records at once

    def __init__(self, config: StageConfig, context: StageContext):
        self.config = config
        self.context = context

    def prefetch(self, records: list[In]) -> None:
        """Batching backends (``batches``): the work of all ``records`` at once, before process."""

    def setup(self) -> None:
        """Load models or other heavy state; called once per process before any record."""

    def unsupported(self, record: In) -> str | None:
        """Why this backend cannot handle ``record`` (``None``: it can). ``auto`` picks the first
        backend that can; the reasons of all others make the reject message."""
        return None

    @abstractmethod
    def process(self, record: In) -> list[Out]:
        """Output records for one input record; raise :class:`Reject` to reject it."""


@dataclass
class StageResult:
    outputs: list[Record] = field(default_factory=list)
    rejects: list[RejectRecord] = field(default_factory=list)


class Stage(ABC):
    """A DAG node. Subclasses set the class attributes; most need no methods of their own."""

    name: ClassVar[str]
    version: ClassVar[str] = "1"  # bump when a change alters results, so resume recomputes
    config_model: ClassVar[type[StageConfig]]
    input_model: ClassVar[type[Record]]
    output_model: ClassVar[type[Record]]
    registry: ClassVar[Registry]
    resources: ClassVar[Resources] = Resources()

    def __init__(self, config: StageConfig, context: StageContext):
        self.config = config
        self.context = context
        # ``auto`` never picks a model backend (stages/models.py: ``pooled``): those run only when named
        names = ([n for n in self.registry.names() if not getattr(self.registry.get(n), "pooled", False)]
                 if config.backend == "auto" else [config.backend])
        self.backends = [self.registry.get(n)(config, context) for n in names]

    @classmethod
    def validate_config(cls, config: StageConfig) -> None:
        """Fail early (exit 2) on an unknown backend name."""
        if config.backend != "auto":
            cls.registry.get(config.backend)

    def setup(self) -> None:
        for backend in self.backends:
            backend.setup()

    def pick_backend(self, record: Record) -> Backend:
        reasons = []
        for backend in self.backends:
            why = backend.unsupported(record)
            if why is None:
                return backend
            reasons.append(f"{backend.name}: {why}")
        raise Reject(f"no {self.name} backend for this clip ({'; '.join(reasons)})")

    def process_batch(self, records: list[Record]) -> StageResult:
        """Run every record; one record's failure becomes its reject row, never the shard's."""
        result = StageResult()
        self.prefetch(records)
        for record in records:
            try:
                for out in self.pick_backend(record).process(record):
                    if isinstance(out, EventReject):
                        result.rejects.append(self.reject(record, out.reason, out.detail, out.event_id))
                    else:
                        result.outputs.append(out)
            except Reject as r:
                result.rejects.append(self.reject(record, r.reason, r.detail))
            except Exception as e:  # a bug or a hostile input nobody foresaw: keep going, keep the evidence
                detail = "".join(traceback.format_exception_only(type(e), e)).strip()[:500]
                result.rejects.append(self.reject(record, f"internal error in {self.name}: {type(e).__name__}", detail))
        return result

    def prefetch(self, records: list[Record]) -> None:
        """Backends that batch (the model backends, ``Backend.batches``) run their model over all
        the records they will get, in one batch, before the records are processed one by one."""
        if not any(b.batches for b in self.backends):
            return
        by_backend: dict[int, list[Record]] = {}
        for record in records:
            try:
                backend = self.pick_backend(record)
            except Exception:  # noqa: BLE001 -- process_batch turns it into this record's reject
                continue
            if backend.batches:
                by_backend.setdefault(id(backend), []).append(record)
        for backend in self.backends:
            if id(backend) in by_backend:
                backend.prefetch(by_backend[id(backend)])

    def reject(self, record: Record, reason: str, detail: str | None = None, event_id: str | None = None) -> RejectRecord:
        return RejectRecord(
            clip_id=getattr(record, "clip_id", ""),
            clip_uri=getattr(record, "clip_uri", ""),
            event_id=event_id or getattr(record, "event_id", None),
            stage=self.name,
            reason=reason,
            detail=detail,
        )
