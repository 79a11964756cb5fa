"""``h2a run``: list clips, plan shards and stage keys, cut the plan to what the manifests do not
have yet, execute that (no executor at all when nothing is left), finalise manifests, report."""
from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time

from tqdm import tqdm

from human2afford.config import ConfigError, PipelineConfig
from human2afford.dag import FINAL_STAGE, STAGE_BY_NAME, STAGES, Plan, make_plan, validate_backends
from human2afford.inputs import list_clips
from human2afford.report import build_report
from human2afford.storage import Storage, StorageOptions, is_s3, join
from manifests import ManifestStore, ShardEntry
from manifests.lease import Lease, LeaseHeld
from stages.models import check_backends
from workers import make_executor
from workers.pools import Pools, start_pools


def _normalise(uri: str) -> str:
    return uri.rstrip("/") if is_s3(uri) else os.path.abspath(uri)


def run_pipeline(cfg: PipelineConfig, videos: str, out: str) -> dict:
    """Run (or resume) the whole DAG over ``videos`` into ``out``; returns the run report."""
    started = time.time()
    validate_backends(cfg)
    check_backends(cfg, STAGES)  # a missing weights file, package or endpoint: one line, before any work
    options = StorageOptions(s3_endpoint=cfg.run.s3_endpoint, retry_s=cfg.run.s3_retry_s)
    storage = Storage(options)
    videos, out = _normalise(videos), _normalise(out)
    try:
        refs = list_clips(videos, storage)
    except FileNotFoundError as e:
        raise ConfigError(str(e)) from None
    plan = make_plan(cfg, refs, out, videos, options)
    try:
        lease = Lease(storage, out, cfg.run.lease_stale_s, cfg.run.lease_settle_s).acquire()
    except LeaseHeld as e:
        raise ConfigError(str(e)) from None
    try:
        if lease.took_over is not None:
            print(f"h2a: took over the output from a run that is gone ({lease.took_over.describe(time.time())})",
                  file=sys.stderr)
        storage.write_bytes(join(out, "config.json"), json.dumps({
            "config_hash": cfg.config_hash(), "stage_keys": plan.keys,
            "config": cfg.model_dump(mode="json", exclude={"run"})}, indent=1).encode())
        manifest = ManifestStore(out, storage, FINAL_STAGE)
        progress = Progress(manifest, plan, lease, videos)
        entries, jobs_run = execute_remaining(plan, manifest, cfg, progress)
        manifest.finalize(entries, {"videos": videos, "config_hash": cfg.config_hash(), "stage_keys": plan.keys,
                                    "clips": [r.clip_uri for r in plan.clip_refs]})
        report = build_report(plan, entries, storage, wall_seconds=time.time() - started, jobs_run=jobs_run)
        storage.write_bytes(join(out, "report.json"), json.dumps(report, indent=1).encode())
        progress.finished(report)
        return report
    finally:
        lease.release()


def _on_shard(bar, progress: "Progress | None"):
    def shard_done() -> None:
        bar.update()
        if progress is not None:
            progress.shard_done()
    return shard_done


class StopRequested(Exception):
    """Raised between shards once a stop was asked for (``--watch``: SIGTERM, Ctrl-C)."""


class Runtime:
    """An executor and the model pools, started on first use and kept until :meth:`close`: a
    long-lived run (``--watch``) pays for them once, not per batch."""

    def __init__(self, cfg: PipelineConfig, plan: Plan):
        self.cfg, self.plan = cfg, plan
        self._executor = None
        self.pools = Pools()

    def executor(self):
        if self._executor is None:
            self._executor = make_executor(self.cfg.run)
            self.pools = start_pools(self.cfg, self.plan.keys, [STAGE_BY_NAME[n] for n in self.plan.stages])
        return self._executor

    def close(self) -> None:
        self.pools.close()
        if self._executor is not None:
            self._executor.close()


class Progress:
    """``manifests/progress.json``: what the run holding the lease is doing (``h2a status`` reads
    it, with the markers and the report): its holder, the plan's size, the shards done, the last
    update. Rewritten (atomically) at most every ``every_s`` seconds and at the end."""

    def __init__(self, manifest: ManifestStore, plan: Plan, lease: Lease, videos: str, every_s: float = 2.0,
                 stop: threading.Event | None = None):
        self.manifest, self.every_s, self.stop = manifest, every_s, stop
        self.state = {"videos": videos, "host": socket.gethostname(), "pid": os.getpid(), "started": lease.started,
                      "clips_total": len(plan.clip_refs), "shards_total": len(plan.chains),
                      "stage_keys": plan.keys, "final_stage": plan.final_stage,
                      "shards_done_before": 0, "shards_done": 0, "running": True, "updated": time.time()}
        self._written = 0.0
        self._first = True

    def resumed(self, shards: int, plan: Plan | None = None) -> None:
        """``shards`` of ``plan`` (the run's, or a new batch's: ``--watch``) are complete already."""
        if plan is not None:
            self.state.update(clips_total=len(plan.clip_refs), shards_total=len(plan.chains))
        if self._first:  # what was done before this process started
            self.state.update(shards_done_before=shards)
            self._first = False
        self.state.update(shards_done=shards)
        self._write(force=True)

    def batch(self, number: int) -> None:
        """``--watch``: a new batch begins (the run goes on)."""
        self.state.update(batches=number, running=True)

    def shard_done(self) -> None:
        """One more shard is complete; raises :class:`StopRequested` when a stop was asked for."""
        self.state["shards_done"] += 1
        self._write()
        if self.stop is not None and self.stop.is_set():
            raise StopRequested

    def finished(self, report: dict) -> None:
        self.state.update(running=False, samples=report["samples"], finished=time.time())
        self._write(force=True)

    def _write(self, force: bool = False) -> None:
        now = time.time()
        if not force and now - self._written < self.every_s:
            return
        self.state["updated"] = now
        self._written = now
        self.manifest.storage.write_bytes(self.manifest.progress_uri(), json.dumps(self.state, indent=1).encode())


def execute_remaining(plan: Plan, manifest: ManifestStore, cfg: PipelineConfig,
                      progress: "Progress | None" = None, runtime: "Runtime | None" = None
                      ) -> tuple[list[ShardEntry], int]:
    """Run the jobs of ``plan`` the manifests do not have yet (an executor only when there are
    any); returns the markers of every complete job of the plan, in plan order, and how many
    jobs this call ran. ``runtime``: an executor and pools kept across calls (``--watch``)."""
    done = manifest.completed(plan.job_ids())
    found = len(done)
    todo = plan.remaining(done)
    if progress is not None:
        progress.resumed(len(plan.chains) - len(todo.chains), plan)
    if todo.chains and runtime is not None:
        show = cfg.run.progress and sys.stderr.isatty()
        with tqdm(total=len(todo.chains), desc="shards", unit="shard", disable=not show) as bar:
            done.update((e.job, e) for e in runtime.executor().execute(todo, _on_shard(bar, progress)))
    elif todo.chains:
        executor = make_executor(cfg.run)
        pools = Pools()
        show = cfg.run.progress and sys.stderr.isatty()
        try:
            pools = start_pools(cfg, plan.keys, [STAGE_BY_NAME[n] for n in plan.stages])  # each loads its model before any shard starts
            with tqdm(total=len(todo.chains), desc="shards", unit="shard", disable=not show) as bar:
                done.update((e.job, e) for e in executor.execute(todo, _on_shard(bar, progress)))
        finally:
            pools.close()
            executor.close()
    return [done[j] for j in plan.job_ids() if j in done], len(done) - found
