"""Completion markers and resume.

Layout under ``OUT/`` for a (stage, shard, key):

- data     ``stages/<stage>/<shard>.<key>.parquet`` (the final stage: ``dataset/<shard>.<key>.parquet``)
- rejects  ``rejects/<stage>/<shard>.<key>.parquet``
- marker   ``manifests/<stage>/<shard>.<key>.json``

Protocol: a job writes its data and rejects (each atomically), then the marker, last. A job is done
exactly when its marker exists, so a run killed at any moment leaves either a complete job or one
that is redone; a redone job rewrites identical files (ids and names are deterministic). At the end
of a run, ``finalize`` removes dataset and reject files that the current plan does not name (left by
an earlier config or input set) and writes ``manifests/run.json``, the index ``inspect`` reads.

Resume: ``completed`` answers which jobs of a plan are done from one listing of ``manifests/`` and
of the data folders (plus ``run.json`` for the markers it already holds, so a finished run's
markers are not read one by one); ``resume_index`` says where each shard's chain picks up: after
its last complete job. A rerun with nothing left to do therefore reads no clip and starts no worker.
"""
from __future__ import annotations

import json
import time
from typing import Iterable, Mapping, Sequence

from pydantic import BaseModel

from human2afford.storage import Storage, join


class ShardEntry(BaseModel):
    """The completion marker of one (stage, shard, key)."""

    stage: str
    shard_id: str
    key: str
    data_uri: str
    rejects_uri: str
    records_in: int
    records_out: int
    rejected: int
    seconds: float
    finished_at: float
    # where it ran (optional: markers of earlier versions lack them)
    worker: str | None = None  # "hostname:pid" of the process that ran the job
    node_id: str | None = None  # the Ray node id, None outside Ray
    peak_rss_bytes: int | None = None  # that process's peak resident set size when the job ended
    cpu_seconds: float | None = None  # CPU time (all threads) of the process over ``seconds``

    @property
    def job(self) -> "JobId":
        return (self.stage, self.shard_id, self.key)


JobId = tuple[str, str, str]  # (stage, shard_id, key)


def resume_index(chain: Sequence[JobId], done: Mapping[JobId, ShardEntry]) -> int:
    """Index of the first job of ``chain`` (one shard's jobs in stage order) that must run: the one
    after the last complete job, ``len(chain)`` when the last is complete. The jobs before the last
    complete one are not needed again, its output is the input of the rest."""
    for i in range(len(chain) - 1, -1, -1):
        if chain[i] in done:
            return i + 1
    return 0


def _files_present(entry: ShardEntry, exists) -> bool:
    """Whether a marker's files are all there: its data, and its rejects when it has any (a job
    without rejects writes no rejects file: most jobs have none, and each file is a write and an
    fsync)."""
    return exists(entry.data_uri) and (entry.rejected == 0 or exists(entry.rejects_uri))


class ManifestStore:
    def __init__(self, out_uri: str, storage: Storage, final_stage: str = "dataset"):
        self.out = out_uri.rstrip("/")
        self.storage = storage
        self.final_stage = final_stage

    # ---- paths ----
    def data_uri(self, stage: str, shard_id: str, key: str) -> str:
        if stage == self.final_stage:
            return join(self.out, "dataset", f"{shard_id}.{key}.parquet")
        return join(self.out, "stages", stage, f"{shard_id}.{key}.parquet")

    def rejects_uri(self, stage: str, shard_id: str, key: str) -> str:
        return join(self.out, "rejects", stage, f"{shard_id}.{key}.parquet")

    def marker_uri(self, stage: str, shard_id: str, key: str) -> str:
        return join(self.out, "manifests", stage, f"{shard_id}.{key}.json")

    # ---- markers ----
    def entry(self, stage: str, shard_id: str, key: str) -> ShardEntry | None:
        """The marker if the job is complete (marker and data present), else None."""
        uri = self.marker_uri(stage, shard_id, key)
        if not self.storage.exists(uri):
            return None
        entry = self._read_marker(uri)  # unreadable marker: redo the job
        if entry is None:
            return None
        if not _files_present(entry, self.storage.exists):
            return None
        return entry

    def completed(self, jobs: Iterable[JobId]) -> dict[JobId, ShardEntry]:
        """The markers of those ``jobs`` that are complete (the same test as ``entry``), from one
        listing of the markers and the data: a marker already in ``run.json`` is not read again."""
        markers = set(self.storage.list_files(join(self.out, "manifests"), suffix=".json"))
        files = {u for folder in ("stages", "dataset", "rejects")
                 for u in self.storage.list_files(join(self.out, folder), suffix=".parquet")}
        indexed = self._indexed_entries()
        done = {}
        for job in jobs:
            if self.marker_uri(*job) not in markers:
                continue
            entry = indexed.get(job) or self._read_marker(self.marker_uri(*job))
            if entry is not None and _files_present(entry, files.__contains__):
                done[job] = entry
        return done

    def _indexed_entries(self) -> dict[JobId, ShardEntry]:
        try:
            index = self.read_run_index() or {}
            entries = [ShardEntry.model_validate(e) for e in index.get("entries", [])]
        except ValueError:
            return {}  # an unreadable index: read the markers instead
        return {e.job: e for e in entries}

    def _read_marker(self, uri: str) -> ShardEntry | None:
        try:
            return ShardEntry.model_validate_json(self.storage.read_bytes(uri))
        except (ValueError, OSError):
            return None

    def mark_done(self, entry: ShardEntry) -> None:
        """Write the marker; call only after the data and the rejects (if any) are written."""
        self.storage.write_bytes(self.marker_uri(entry.stage, entry.shard_id, entry.key),
                                 entry.model_dump_json(indent=1).encode())

    def new_entry(self, stage: str, shard_id: str, key: str, records_in: int, records_out: int,
                  rejected: int, seconds: float, **where: object) -> ShardEntry:
        """``where``: the optional ``worker``, ``node_id``, ``peak_rss_bytes``, ``cpu_seconds`` fields."""
        return ShardEntry(stage=stage, shard_id=shard_id, key=key, data_uri=self.data_uri(stage, shard_id, key),
                          rejects_uri=self.rejects_uri(stage, shard_id, key), records_in=records_in,
                          records_out=records_out, rejected=rejected, seconds=round(seconds, 4),
                          finished_at=time.time(), **where)

    # ---- the run index ----
    def finalize(self, entries: list[ShardEntry], run_info: dict) -> None:
        """Drop dataset/reject files the current plan does not name, then write ``run.json``."""
        current = {e.data_uri for e in entries} | {e.rejects_uri for e in entries}
        for folder in ("dataset", "rejects"):
            for uri in self.storage.list_files(join(self.out, folder), suffix=".parquet"):
                if uri not in current:
                    self.storage.delete(uri)
        index = dict(run_info, entries=[e.model_dump() for e in entries])
        self.storage.write_bytes(self.run_index_uri(), json.dumps(index, indent=1).encode())

    def run_index_uri(self) -> str:
        return join(self.out, "manifests", "run.json")

    def progress_uri(self) -> str:
        """What the run now writing this output is doing (``human2afford/pipeline.Progress``)."""
        return join(self.out, "manifests", "progress.json")

    def read_progress(self) -> dict | None:
        try:
            return json.loads(self.storage.read_bytes(self.progress_uri()))
        except (OSError, ValueError):
            return None

    def markers(self) -> list[ShardEntry]:
        """Every readable completion marker under ``manifests/`` (of this plan or an earlier one)."""
        entries = []
        for uri in self.storage.list_files(join(self.out, "manifests"), suffix=".json"):
            if uri.endswith(("/run.json", "/progress.json")):
                continue
            entry = self._read_marker(uri)
            if entry is not None:
                entries.append(entry)
        return entries

    def read_run_index(self) -> dict | None:
        uri = self.run_index_uri()
        return json.loads(self.storage.read_bytes(uri)) if self.storage.exists(uri) else None

    def dataset_files(self) -> list[str]:
        return self.storage.list_files(join(self.out, "dataset"), suffix=".parquet")


