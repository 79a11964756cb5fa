"""Run one (stage, shard) job: skip it if its marker exists, else read the input, run the stage,
write data and rejects, and write the marker last. Shared by every executor."""
from __future__ import annotations

import os
import resource
import socket
import sys
import time
from types import SimpleNamespace

import pyarrow as pa
from pydantic import ValidationError

from human2afford.dag import STAGE_BY_NAME, StageJob
from human2afford.storage import Storage
from manifests import ManifestStore, ShardEntry
from schemas import RejectRecord
from stages.base import Stage, StageContext
from workers.pools import attach

# stage instances per process, so setup() (model loading) happens once per worker
_STAGE_CACHE: dict[tuple[str, str], Stage] = {}


def _stage_for(job: StageJob, storage: Storage) -> Stage:
    cache_key = (job.stage, job.key)
    if cache_key not in _STAGE_CACHE:
        cls = STAGE_BY_NAME[job.stage]
        config = cls.config_model.model_validate(job.config)
        stage = cls(config, StageContext(storage=storage, input_root=job.input_root, chain_key=job.key))
        stage.setup()
        _STAGE_CACHE[cache_key] = stage
    return attach(_STAGE_CACHE[cache_key])  # model backends: to this run's actor pools (workers/pools.py)


# the table this process wrote last, by its URI: the next stage of the same shard (a fused chain,
# the serial executor) reads its input from here instead of reading the file back. The file is
# still written first and its marker last; only the read is saved.
_LAST_WRITTEN: dict[str, pa.Table] = {}


def _inputs(job: StageJob, manifest: ManifestStore, stage: Stage) -> tuple[list, list[RejectRecord]]:
    """The job's input records, and reject rows for those that no longer validate."""
    if job.upstream is None:
        return list(job.shard.refs), []
    up_stage, up_key = job.upstream
    entry = manifest.entry(up_stage, job.shard.shard_id, up_key)
    if entry is None:
        raise RuntimeError(f"{job.stage}: upstream {up_stage} of shard {job.shard.shard_id} is not complete")
    table = _LAST_WRITTEN.get(entry.data_uri)
    if table is None:
        table = manifest.storage.read_table(entry.data_uri)
    return _validated(stage, table)


def _validated(stage: Stage, table: pa.Table) -> tuple[list, list[RejectRecord]]:
    """``table``'s rows as ``stage``'s input records. A row that does not validate (an upstream
    stage wrote a value its column or model cannot hold: a bug, found by fuzzing) becomes that
    record's reject row, "internal error", instead of failing the shard and the run."""
    model = stage.input_model
    names = [n for n in model.model_fields if n in table.column_names]
    records, rejects = [], []
    for row in table.select(names).to_pylist():
        try:
            records.append(model.model_validate(row))
        except ValidationError as e:
            detail = str(e).strip()[:500]
            rejects.append(stage.reject(SimpleNamespace(**row), f"internal error in {stage.name}: its input record "
                                                                f"does not validate", detail))
    return records, rejects


def _write_output(storage: Storage, uri: str, table: pa.Table) -> None:
    storage.write_table(uri, table)
    _LAST_WRITTEN.clear()
    _LAST_WRITTEN[uri] = table


def _where() -> dict:
    """Which process ran the job, on which Ray node, and its peak RSS so far (for h2a bench and
    the multi-node tests): ``worker`` "hostname:pid", ``node_id``, ``peak_rss_bytes``."""
    node_id = None
    ray = sys.modules.get("ray")  # only a Ray worker has it imported; never import it here
    if ray is not None and ray.is_initialized():
        node_id = ray.get_runtime_context().get_node_id()
    return {"worker": f"{socket.gethostname()}:{os.getpid()}", "node_id": node_id, "peak_rss_bytes": peak_rss_bytes()}


def peak_rss_bytes() -> int:
    """This process's peak resident set size: ``VmHWM`` where /proc has it, since ``ru_maxrss``
    survives ``exec`` (a process forked from a big parent starts with the parent's peak)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux


def run_jobs(jobs: list[StageJob], *_upstream_done: object, threads: int | None = None) -> list[ShardEntry]:
    """Consecutive jobs of one shard, in order, in this process (a fused Ray task): each stage
    still writes its own shard and marker, and finds the frames the one before it decoded in the
    process's frame cache. A retried task skips the jobs whose markers exist. ``threads``: the
    CPUs the task holds, which OpenCV and the video decoder then keep to (Ray already sets the
    BLAS/OpenMP threads so): two 1-CPU tasks with two threads each would fight over two cores."""
    if threads is not None:
        fit_threads(threads)
    return [run_job(job) for job in jobs]


def fit_threads(threads: int) -> tuple[int, int]:
    """Keep OpenCV and the video decoder to ``threads``; returns the previous (OpenCV, decoder)
    settings for :func:`restore_threads`."""
    import cv2

    from human2afford import media

    before = cv2.getNumThreads(), media.DECODE_THREADS["count"]
    cv2.setNumThreads(threads)
    media.DECODE_THREADS["count"] = threads
    return before


def restore_threads(before: tuple[int, int]) -> None:
    import cv2

    from human2afford import media

    cv2.setNumThreads(before[0])
    media.DECODE_THREADS["count"] = before[1]


def run_job(job: StageJob, *_upstream_done: object) -> ShardEntry:
    """Idempotent: returns the marker, computing the job only when none exists."""
    storage = Storage(job.storage)
    manifest = ManifestStore(job.out_uri, storage, job.final_stage)
    done = manifest.entry(job.stage, job.shard.shard_id, job.key)
    if done is not None:
        return done
    stage = _stage_for(job, storage)
    started, cpu_started = time.perf_counter(), time.process_time()
    records, unreadable = _inputs(job, manifest, stage)
    result = stage.process_batch(records)
    result.rejects[:0] = unreadable
    seconds = time.perf_counter() - started
    # CPU time beside wall time: on a shared machine the wall says little about the work itself
    cpu = round(time.process_time() - cpu_started, 4)
    entry = manifest.new_entry(job.stage, job.shard.shard_id, job.key, len(records) + len(unreadable),
                               len(result.outputs), len(result.rejects), seconds, cpu_seconds=cpu, **_where())
    _write_output(storage, entry.data_uri, stage.output_model.to_table(result.outputs))
    if result.rejects:
        storage.write_table(entry.rejects_uri, RejectRecord.to_table(result.rejects))
    manifest.mark_done(entry)
    return entry
