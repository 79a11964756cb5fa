"""The run report (conventions: "Output: the run report") and the stage funnel."""
from __future__ import annotations

import pyarrow as pa

from human2afford.dag import STAGES, Plan
from human2afford.storage import Storage
from manifests import ShardEntry


def _concat(storage: Storage, uris: list[str], columns: list[str], cache: dict | None = None) -> pa.Table:
    """The ``columns`` of the Parquet files ``uris``, one table. ``cache`` ({(uri, columns):
    table}, kept by a watching run across its batches): a shard file's name holds its stage key,
    and the same name always holds the same rows, so a file read once is not read again."""
    def read(u: str) -> pa.Table:
        if cache is None:
            return storage.read_table(u, columns)
        key = (u, tuple(columns))
        if key not in cache:
            cache[key] = storage.read_table(u, columns)
        return cache[key]

    tables = [read(u) for u in uris]
    tables = [t for t in tables if t.num_rows]
    return pa.concat_tables(tables) if tables else pa.table({c: pa.array([], pa.string()) for c in columns})


def stage_funnel(entries: list[ShardEntry], stages: tuple[str, ...] = tuple(s.name for s in STAGES)) -> dict[str, dict]:
    funnel = {name: {"in": 0, "out": 0, "rejected": 0, "seconds": 0.0} for name in stages}
    for e in entries:
        f = funnel[e.stage]
        f["in"] += e.records_in
        f["out"] += e.records_out
        f["rejected"] += e.rejected
        f["seconds"] = round(f["seconds"] + e.seconds, 3)
    return funnel


def build_report(plan: Plan, entries: list[ShardEntry], storage: Storage, wall_seconds: float,
                 jobs_run: int | None = None, cache: dict | None = None) -> dict:
    """conventions.md's run report; ``jobs`` counts the plan's stage jobs (one stage of one
    shard): how many are complete and how many of those this run ran (the rest it resumed from)."""
    # the markers count each job's rows: files of jobs with none are not opened (a rerun of a
    # finished run builds its report from a few column reads, not from every shard)
    final = [e for e in entries if e.stage == plan.final_stage and e.records_out]
    samples = _concat(storage, [e.data_uri for e in final], ["clip_uri"], cache)
    rejects = _concat(storage, [e.rejects_uri for e in entries if e.rejected], ["clip_uri", "stage", "reason"], cache)
    return {
        "clips_total": len(plan.clip_refs),
        "clips_with_samples": len(set(samples.column("clip_uri").to_pylist())),
        "samples": samples.num_rows,
        "rejected": rejects.to_pylist(),
        "stages": stage_funnel(entries, plan.stages),
        "config_hash_stages": plan.keys,
        "wall_seconds": round(wall_seconds, 2),
        "jobs": {"total": len(plan.job_ids()), "complete": len(entries),
                 "run": len(entries) if jobs_run is None else jobs_run},
    }


def format_funnel(report: dict) -> str:
    lines = [f"{'stage':<10} {'in':>6} {'out':>6} {'rejected':>9} {'seconds':>9}"]
    for name, f in report["stages"].items():
        lines.append(f"{name:<10} {f['in']:>6} {f['out']:>6} {f['rejected']:>9} {f['seconds']:>9.2f}")
    lines.append(f"clips: {report['clips_total']}  with samples: {report['clips_with_samples']}  "
                 f"samples: {report['samples']}  rejected rows: {len(report['rejected'])}")
    jobs = report.get("jobs")
    if jobs and jobs["run"] < jobs["complete"]:
        lines.append(f"resumed: {jobs['complete'] - jobs['run']} of {jobs['total']} stage jobs were already done, "
                     f"{jobs['run']} ran now")
    return "\n".join(lines)
