"""``h2a status OUT``: what the run writing ``OUT`` is doing now and has done, read from the output
alone (its lease, ``manifests/progress.json``, the completion markers, the rejects and the
report), so it works on S3, from another machine, while the run goes on.
"""
from __future__ import annotations

import time
from collections import Counter

from human2afford.storage import Storage, join
from manifests import ManifestStore
from manifests.lease import Lease

STATES = ("running", "finished", "stopped", "empty")


def run_status(storage: Storage, out: str, stale_s: float = 60.0) -> dict:
    """The status of the run(s) of ``out`` as a dict (``h2a status --json``).

    ``state``: ``running`` (a live lease), ``finished`` (the last run completed), ``stopped`` (the
    last run neither finished nor holds a live lease: it died or was interrupted; a new ``h2a
    run`` resumes it), ``empty`` (no run wrote here)."""
    out = out.rstrip("/")
    now = time.time()
    manifest = ManifestStore(out, storage)
    progress = manifest.read_progress() or {}
    lease = Lease(storage, out, stale_s=stale_s)
    holder = lease.holder()
    live = holder is not None and not lease.is_stale(holder, now)
    keys = progress.get("stage_keys") or {}
    final = progress.get("final_stage", "dataset")
    markers = [m for m in manifest.markers() if not keys or keys.get(m.stage) == m.key]
    stages: dict[str, dict] = {}
    for m in markers:
        s = stages.setdefault(m.stage, {"shards": 0, "in": 0, "out": 0, "rejected": 0, "seconds": 0.0})
        s["shards"] += 1
        s["in"] += m.records_in
        s["out"] += m.records_out
        s["rejected"] += m.rejected
        s["seconds"] = round(s["seconds"] + m.seconds, 2)
    order = list(keys) or sorted(stages)
    stages = {name: stages[name] for name in order if name in stages}
    started_shards = {m.shard_id for m in markers}
    finished_shards = {m.shard_id for m in markers if m.stage == final}
    reasons = _reject_reasons(storage, [m.rejects_uri for m in markers if m.rejected])
    state = ("running" if live else "finished" if progress and not progress.get("running", True)
             else "stopped" if progress or markers else "empty")
    shards_total = progress.get("shards_total") or 0
    done = max(progress.get("shards_done", 0), len(finished_shards))
    ran = done - progress.get("shards_done_before", 0)
    elapsed = max(1e-9, (now if live else progress.get("updated", now)) - progress.get("started", now))
    rate = ran / elapsed if ran > 0 else None
    return {
        "out": out, "state": state,
        "holder": None if holder is None else {"host": holder.host, "pid": holder.pid, "started": holder.started,
                                               "heartbeat_age_s": round(now - holder.heartbeat, 1),
                                               "command": holder.command, "live": live},
        "run": {k: progress.get(k) for k in ("host", "pid", "started", "updated", "videos")} if progress else None,
        "clips_total": progress.get("clips_total"), "shards_total": shards_total or None,
        "shards_done": done, "shards_done_before_this_run": progress.get("shards_done_before", 0),
        "shards_in_flight": len(started_shards - finished_shards) if live else 0,
        "samples": stages.get(final, {}).get("out", 0),
        "shards_per_min": None if rate is None else round(60 * rate, 2),
        "eta_s": None if not (rate and live) else round((shards_total - done) / rate, 1),
        "stages": stages,
        "rejects": [{"stage": st, "reason": r, "count": n} for (st, r), n in reasons.most_common()],
    }


def _reject_reasons(storage: Storage, uris: list[str]) -> Counter:
    counts: Counter = Counter()
    for uri in uris:
        try:
            table = storage.read_table(uri, ["stage", "reason"])
        except (OSError, ValueError):
            continue  # a rejects file being replaced right now: the next status shows it
        counts.update(zip(table.column("stage").to_pylist(), table.column("reason").to_pylist()))
    return counts


def _when(t: float | None) -> str:
    return "-" if t is None else time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def format_status(status: dict) -> str:
    lines = [f"{status['out']}: {status['state']}"]
    holder, run = status["holder"], status["run"]
    if holder and holder["live"]:
        lines.append(f"  writer: host {holder['host']}, pid {holder['pid']}, started {_when(holder['started'])}, "
                     f"heartbeat {holder['heartbeat_age_s']:.0f} s ago")
    elif run:
        lines.append(f"  last run: host {run['host']}, pid {run['pid']}, started {_when(run['started'])}, "
                     f"last update {_when(run['updated'])}")
    if status["clips_total"] is not None:
        rate, eta = status["shards_per_min"], status["eta_s"]
        lines.append(f"  clips {status['clips_total']}  shards {status['shards_done']}/{status['shards_total']} done "
                     f"({status['shards_done_before_this_run']} before this run)  in flight {status['shards_in_flight']}"
                     f"  samples {status['samples']}" + (f"  {rate:.1f} shards/min" if rate else "")
                     + (f"  ETA {eta:.0f} s" if eta is not None else ""))
    if status["stages"]:
        lines.append(f"  {'stage':<12}{'shards':>7}{'in':>7}{'out':>7}{'rejected':>9}")
        for name, s in status["stages"].items():
            lines.append(f"  {name:<12}{s['shards']:>7}{s['in']:>7}{s['out']:>7}{s['rejected']:>9}")
    for r in status["rejects"][:10]:
        lines.append(f"  {r['count']:>5} x {r['stage']}: {r['reason'][:120]}")
    if len(status["rejects"]) > 10:
        lines.append(f"  ... {len(status['rejects']) - 10} more reasons (--json)")
    return "\n".join(lines)
