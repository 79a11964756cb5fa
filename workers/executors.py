"""Executors: ``serial`` (in-process, for tests and debugging) and ``ray`` (tasks on a local or
remote Ray cluster). Both run the same :func:`workers.runner.run_job` per (stage, shard)."""
from __future__ import annotations

import logging
import os
from typing import Callable, Iterator

from human2afford.dag import Plan, STAGE_BY_NAME
from human2afford.config import RunConfig
from manifests import ShardEntry
from workers.runner import run_job

Progress = Callable[[], None]


class SerialExecutor:
    """Runs every shard's chain in this process, in order."""

    name = "serial"

    def __init__(self, run: RunConfig):
        self.run_cfg = run

    def execute(self, plan: Plan, on_shard_done: Progress = lambda: None) -> list[ShardEntry]:
        entries = []
        for chain in plan.chains:
            for job in chain:
                entries.append(run_job(job))
            on_shard_done()
        return entries

    def close(self) -> None:
        pass


class RayExecutor:
    """One Ray task per (stage, shard); a shard's tasks are chained by their object refs so that
    shards flow through the stages independently (stage k of one shard overlaps stage j of another).
    Joins ``ray_address`` when given, else starts a quiet local instance (no dashboard), or reuses
    one this process already started."""

    name = "ray"

    def __init__(self, run: RunConfig):
        import ray

        self.ray = ray
        self.started_here = False
        if not ray.is_initialized():
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            os.environ.setdefault("RAY_DEDUP_LOGS", "0")
            kwargs = dict(include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False,
                          configure_logging=True)
            if run.ray_address:
                ray.init(address=run.ray_address, **kwargs)
            else:
                ray.init(num_cpus=run.num_workers, **kwargs)
            self.started_here = True
        self._remote = ray.remote(max_retries=3, retry_exceptions=False)(run_job)

    def execute(self, plan: Plan, on_shard_done: Progress = lambda: None) -> list[ShardEntry]:
        ray = self.ray
        refs_by_chain: list[list] = []
        for chain in plan.chains:
            refs, prev = [], None
            for job in chain:
                res = STAGE_BY_NAME[job.stage].resources
                task = self._remote.options(num_cpus=res.num_cpus, num_gpus=res.num_gpus)
                prev = task.remote(job, prev) if prev is not None else task.remote(job)
                refs.append(prev)
            refs_by_chain.append(refs)
        pending = [refs[-1] for refs in refs_by_chain]
        for _ in self._completions(pending):
            on_shard_done()
        return [e for refs in refs_by_chain for e in ray.get(refs)]

    def _completions(self, pending: list) -> Iterator[object]:
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            self.ray.get(done)  # raise the first failure at once
            yield done[0]

    def close(self) -> None:
        if self.started_here:
            self.ray.shutdown()


EXECUTORS = {"serial": SerialExecutor, "ray": RayExecutor}


def make_executor(run: RunConfig):
    return EXECUTORS[run.executor](run)
