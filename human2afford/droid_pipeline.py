"""``h2a convert-droid``: DROID episodes -> training samples through the same DAG machinery as
``h2a run`` (shards, stage keys, manifests, resume, executors, report), with the DROID stages.

``--num-shards N --shard-index I`` runs only the shards ``s`` with ``s % N == I`` of the plan over
*all* episodes, so several invocations (machines) can share one OUT: each finalises with every
shard that is complete so far, and the report covers all of them.
"""
from __future__ import annotations

import json
import os
import time

from human2afford.config import ConfigError, PipelineConfig
from human2afford.dag import DROID_STAGES, Plan, make_plan, validate_backends
from human2afford.droid import list_episodes
from human2afford.report import build_report
from human2afford.storage import Storage, StorageOptions, join
from human2afford.pipeline import execute_remaining
from manifests import ManifestStore, ShardEntry
from schemas import ClipRef


def episode_refs(src: str) -> list[ClipRef]:
    try:
        episodes = list_episodes(src)
    except FileNotFoundError as e:
        raise ConfigError(f"SRC {e}") from None
    return [ClipRef(clip_uri=e.uri, input_root=src, size=e.size, mtime_ns=e.mtime_ns, listing_issue=e.issue)
            for e in episodes]


def _select(plan: Plan, num_shards: int | None, shard_index: int | None) -> Plan:
    if num_shards is None:
        return plan
    chains = [c for i, c in enumerate(plan.chains) if i % num_shards == shard_index]
    return Plan(plan.out_uri, plan.input_root, plan.keys, plan.shards, chains, plan.stages)


def _completed(plan: Plan, manifest: ManifestStore) -> list[ShardEntry]:
    """Markers of every job of the whole plan that is complete (this invocation's and others')."""
    done = manifest.completed(plan.job_ids())
    return [done[j] for j in plan.job_ids() if j in done]


def convert_droid(cfg: PipelineConfig, src: str, out: str, num_shards: int | None = None,
                  shard_index: int | None = None) -> dict:
    """Convert (or resume converting) the episodes under ``src`` into ``out``; returns the report."""
    started = time.time()
    if (num_shards is None) != (shard_index is None):
        raise ConfigError("--num-shards and --shard-index go together")
    if num_shards is not None and not (num_shards >= 1 and 0 <= shard_index < num_shards):
        raise ConfigError(f"--shard-index must be in 0..{num_shards - 1} (got {shard_index} of {num_shards})")
    if out.startswith("s3://") or src.startswith("s3://"):
        raise ConfigError("convert-droid reads and writes local folders only")
    validate_backends(cfg, DROID_STAGES)
    src, out = os.path.abspath(src), os.path.abspath(out)
    options = StorageOptions()
    storage = Storage(options)
    plan = make_plan(cfg, episode_refs(src), out, src, options, DROID_STAGES)
    storage.write_bytes(join(out, "config.json"), json.dumps({
        "converter": "droid", "config_hash": cfg.config_hash(), "stage_keys": plan.keys,
        "config": {name: cfg.stage_config(name).model_dump(mode="json") for name in plan.stages}}, indent=1).encode())
    mine = _select(plan, num_shards, shard_index)
    manifest = ManifestStore(out, storage, plan.final_stage)
    _, jobs_run = execute_remaining(mine, manifest, cfg)  # no executor when this part is already complete
    entries = _completed(plan, manifest)
    manifest.finalize(entries, {"videos": src, "converter": "droid", "config_hash": cfg.config_hash(),
                                "stage_keys": plan.keys, "clips": [r.clip_uri for r in plan.clip_refs]})
    report = build_report(plan, entries, storage, wall_seconds=time.time() - started, jobs_run=jobs_run)
    if num_shards is not None:
        report["shards"] = {"total": len(plan.shards), "complete": sum(e.stage == plan.final_stage for e in entries),
                            "this_run": {"num_shards": num_shards, "shard_index": shard_index}}
    storage.write_bytes(join(out, "report.json"), json.dumps(report, indent=1).encode())
    return report
