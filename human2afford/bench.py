"""``h2a bench``: throughput, scaling, resume cost, memory and size, measured in one invocation on
the same clips (synthesised, or ``--videos DIR``).

What runs, in order (each full run into a fresh output folder):

1. ``repeats`` rounds, each of three full runs: the serial executor in a fresh process (seconds
   per clip per stage), Ray with 1 CPU and Ray with 2 CPUs (each a local instance started for the
   run, its start timed apart as ``ray_start_s``, not inside the run);
2. ``h2a run`` again (a subprocess, the command a user types) on the finished 2-worker run: the
   whole command's wall time over the full run's (``resume_vs_full``);
3. one short and one long clip (``short_frames``, ``long_frames`` at 30 fps: 5 s and 60 s by
   default) each run by ``h2a run --executor serial`` in a fresh process: the peak RSS of that
   process (the runner records it in every marker), long over short (``rss_60s_vs_5s``);
4. decode only: every frame of the same clips decoded to RGB as ingest does (``decode_fps``).

Walls are medians over the rounds, each run after an untimed warm-up (``_timed_rounds``; the
machine may be shared: ``load`` records the load average before and after). The JSON keys of
conventions.md ("h2a bench --json") are at the top level, the raw figures beside them.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from human2afford.config import ConfigError, load_config
from human2afford.media import iter_frames, probe_video

VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".webm", ".avi")


@dataclass(frozen=True)
class BenchOptions:
    clips: int = 24
    seed: int = 7
    size: tuple[int, int] = (480, 360)
    videos: str | None = None  # use these clips instead of synthesising
    work: str | None = None  # scratch folder (default: a new temporary one, kept)
    repeats: int = 3
    short_frames: int = 150  # 5 s at 30 fps
    long_frames: int = 1800  # 60 s
    # the run's own default (4 clips a shard), what a user's run pays per shard: 24 clips make 6
    # shards, which 2 workers split evenly (20 would make 5 and leave one worker idle for a fifth)
    shard_size: int = 4


def run_bench(opts: BenchOptions, log=lambda msg: print(msg, file=sys.stderr)) -> dict:
    if opts.repeats < 1 or opts.clips < 1:
        raise ConfigError("--repeats and --clips must be at least 1")
    if min(opts.short_frames, opts.long_frames) < 34:
        raise ConfigError("--short-frames and --long-frames must be at least 34 (synth's shortest clip)")
    work = Path(opts.work or tempfile.mkdtemp(prefix="h2a-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    videos = Path(opts.videos) if opts.videos else _synth(work / "clips", opts.clips, opts.seed, opts.size, None, log)
    if not videos.is_dir():
        raise ConfigError(f"--videos {videos} is not a directory")

    runs, starts = _timed_rounds(opts, videos, work, log)
    serial, ray1, ray2 = runs["serial"], runs["ray1"], runs["ray2"]
    full = ray2[-1]
    log("rerun of the finished 2-worker run ...")
    resume = _cli_run(videos, full["out"], "--executor", "ray", "--workers", "2", "--shard-size", str(opts.shard_size))
    rss = _rss_runs(work, opts, log)
    log("decode only ...")
    decode = decode_throughput(videos)

    clips = full["report"]["clips_total"]
    samples = full["report"]["samples"]
    wall = {name: statistics.median(r["wall_s"] for r in runs) for name, runs in
            (("serial", serial), ("ray1", ray1), ("ray2", ray2))}
    dataset_bytes = sum(p.stat().st_size for p in Path(full["out"], "dataset").glob("*.parquet"))
    result = {
        "clips_per_min": round(60.0 * clips / wall["ray2"], 2),
        "samples_per_min": round(60.0 * samples / wall["ray2"], 2),
        "ray2_vs_ray1": round(wall["ray1"] / wall["ray2"], 3),
        "ray_vs_serial": round(wall["serial"] / wall["ray1"], 3),
        "resume_vs_full": round(resume["wall_s"] / wall["ray2"], 4),
        "rss_60s_vs_5s": round(rss["long"] / rss["short"], 3),
        "bytes_per_sample": round(dataset_bytes / samples) if samples else None,
        "decode_fps": round(decode["frames"] / decode["seconds"], 1),
        "stages_s_per_clip": _stages_per_clip(serial, clips),
        # the raw figures the ratios come from
        "clips": clips,
        "samples": samples,
        "wall_s": {name: [round(r["wall_s"], 2) for r in runs] for name, runs in
                   (("serial", serial), ("ray1", ray1), ("ray2", ray2))},
        "wall_s_median": {k: round(v, 2) for k, v in wall.items()},
        # CPU seconds the stages took (all workers, median run): wall ratios on a shared machine
        # mostly measure the other load; these show what the work itself cost
        "stage_cpu_s_median": {name: _median_cpu(runs) for name, runs in
                               (("serial", serial), ("ray1", ray1), ("ray2", ray2))},
        "ray_start_s": {name: round(statistics.median(v), 2) for name, v in starts.items()},
        "serial_samples_per_s": round(samples / wall["serial"], 3),
        "resume_s": round(resume["wall_s"], 2),
        "resume_report_wall_s": resume["report"]["wall_seconds"],
        "resume_jobs": resume["report"]["jobs"],
        "peak_rss_bytes": {"short": rss["short"], "long": rss["long"], "short_frames": opts.short_frames, "long_frames": opts.long_frames,
                           "stages": rss["stages"]},
        "ray2_workers": _workers(Path(full["out"])),
        "decode_frames": decode["frames"],
        "identical_datasets": _same_dataset([serial[-1]["out"], ray1[-1]["out"], full["out"]]),
        "load": {"before": [round(x, 2) for x in load_before], "after": [round(x, 2) for x in os.getloadavg()]},
        "cpus": os.cpu_count(),
        "videos": str(videos),
        "work": str(work),
        "repeats": opts.repeats,
    }
    return result


# ---- the runs ----


def _run(videos: Path, out: Path, executor: str, workers: int, shard_size: int) -> dict:
    from human2afford.pipeline import run_pipeline

    cfg = load_config(None, [], executor=executor, num_workers=workers, shard_size=shard_size, progress=False)
    started = time.perf_counter()
    report = run_pipeline(cfg, str(videos), str(out))
    return {"wall_s": time.perf_counter() - started, "report": report, "out": str(out)}


def _timed_rounds(opts: BenchOptions, videos: Path, work: Path, log) -> tuple[dict[str, list[dict]], dict[str, list[float]]]:
    """``repeats`` rounds, each a serial, a 1-CPU Ray and a 2-CPU Ray run, in that order: a slow
    spell of a shared machine then slows one round of every executor, not every run of one (three
    serial runs, then three of each Ray made the ratios measure the machine's drift: 1.56 to 1.90
    for the same code). Every run writes into a fresh folder.

    Each timed run has processes of its own, which an untimed full warm-up run of the same
    executor went through first: the serial executor a fresh process (``_serial_in_fresh_process``),
    each Ray run its own local instance (started and timed apart, ``ray_start_s``). The first run
    in a process pays the imports, the stages' setup and the first touch of the memory its caches
    grow to, and first-touched memory costs a virtual machine's host time, which a long run pays
    once. The warm-ups' outputs are deleted at once (see
    ``_warm_up``)."""
    for name in ("serial", "ray1", "ray2"):
        if (work / "runs" / f"{name}-0").exists():
            raise ConfigError(f"{work / 'runs'} holds runs: give a fresh --work folder")
    runs: dict[str, list[dict]] = {"serial": [], "ray1": [], "ray2": []}
    starts: dict[str, list[float]] = {"ray1": [], "ray2": []}
    for i in range(opts.repeats):
        runs["serial"].append(_serial_in_fresh_process(videos, work / "runs", i, opts.shard_size))
        for workers in (1, 2):
            name = f"ray{workers}"

            def warm_then_run(name=name, workers=workers):
                _warm_up(videos, work / "runs" / f"{name}-warmup-{i}", "ray", workers, opts.shard_size)
                return _run(videos, work / "runs" / f"{name}-{i}", "ray", workers, opts.shard_size)

            run, start = _with_local_ray(workers, warm_then_run)
            runs[name].append(run)
            starts[name].append(start)
        log(f"round {i + 1}/{opts.repeats}: " + ", ".join(f"{name} {r[-1]['wall_s']:.1f} s" for name, r in runs.items()))
    return runs, starts


def _warm_up(videos: Path, out: Path, executor: str, workers: int, shard_size: int) -> None:
    """An untimed full run, its output deleted at once: on a virtual machine, memory the kernel
    has to find anew for a run costs the host's time, and earlier runs' shards left in the page
    cache (or the driver's caches) slow the multi-worker runs after them (docs/benchmarks.md)."""
    _run(videos, out, executor, workers, shard_size)
    shutil.rmtree(out, ignore_errors=True)


def _serial_in_fresh_process(videos: Path, runs: Path, i: int, shard_size: int) -> dict:
    """Round ``i``'s serial run, timed in a fresh process after a warm-up there, as each Ray run
    has a Ray instance of its own: run in this process, the serial executor's caches and memory
    stayed here and made the Ray runs after it slower (see ``_warm_up``)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(_warm_then_run_serial, videos, runs, i, shard_size).result()


def _warm_then_run_serial(videos: Path, runs: Path, i: int, shard_size: int) -> dict:
    _warm_up(videos, runs / f"serial-warmup-{i}", "serial", 1, shard_size)
    return _run(videos, runs / f"serial-{i}", "serial", 1, shard_size)


def _with_local_ray(cpus: int, body):
    """Run ``body`` with a local Ray instance of ``cpus`` CPUs (started and stopped here)."""
    import ray

    if ray.is_initialized():
        ray.shutdown()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    started = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
    start_s = time.perf_counter() - started
    try:
        return body(), start_s
    finally:
        ray.shutdown()


def _cli_run(videos: Path, out, *extra: str) -> dict:
    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
           "--no-progress", *extra]
    started = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[-300:]}")
    return {"wall_s": wall, "report": json.loads(Path(out, "report.json").read_text()), "out": str(out)}


def _rss_runs(work: Path, opts: BenchOptions, log) -> dict:
    """Peak RSS of a fresh serial process on one short clip and on the same clip made long by
    holding its first frame (``hold_start``), over the stages that got records in both runs."""
    markers = {}
    for name, frames in (("short", opts.short_frames), ("long", opts.long_frames)):
        clips = work / f"rss_{name}"
        if not clips.exists() and name == "short":
            # a plain grasp from afar (--mix simple): the clip must reach every stage to say
            # what each costs in memory, and the kitchen mix may draw one that keyframes rejects
            _synth(clips, 1, opts.seed, opts.size, frames, log, mix="simple")
        elif not clips.exists():
            log(f"holding the short clip's first frame for {frames - opts.short_frames} frames into {clips} ...")
            hold_start(work / "rss_short", clips, frames)
        out = work / "runs" / f"rss_{name}"
        _cli_run(clips, out, "--executor", "serial")
        markers[name] = _markers(out)
    both = set.intersection(*({m["stage"] for m in ms if m["records_in"]} for ms in markers.values()))
    peaks = {name: max(m["peak_rss_bytes"] for m in ms if m["stage"] in both) for name, ms in markers.items()}
    for name in peaks:
        log(f"peak RSS, {name} clip, through {sorted(both)}: {peaks[name] / 2**20:.0f} MiB")
    peaks["stages"] = sorted(both)
    return peaks


def hold_start(src: Path, dst: Path, frames: int) -> Path:
    """The synth clip in ``src`` made ``frames`` long by holding its first frame (video, depth and
    sidecar hands) before it starts: the person waits, then does the same grasp. The long clip of
    the RSS check differs from the short one in length alone (a synth clip made long by stretching
    its approach would be a different, slower grasp). Its gt.json is shifted to match."""
    import av
    import numpy as np

    from human2afford.synth.writer import X264_OPTIONS

    (video,) = sorted(src.glob("*.mp4"))
    name = video.stem
    dst.mkdir(parents=True, exist_ok=True)
    src_frames = [f.to_ndarray(format="rgb24") for f in av.open(str(video)).decode(video=0)]
    lead = frames - len(src_frames)
    if lead < 0:
        raise ConfigError(f"--long-frames {frames} is shorter than the short clip ({len(src_frames)} frames)")
    with av.open(str(dst / video.name), "w") as out:
        stream = out.add_stream("libx264", rate=30, options=X264_OPTIONS)
        stream.height, stream.width = src_frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        for rgb in [src_frames[0]] * lead + src_frames:
            out.mux(stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")))
        out.mux(stream.encode(None))
    depth = np.load(src / f"{name}.depth.npz")["depth"]
    np.savez_compressed(dst / f"{name}.depth.npz", depth=np.concatenate([np.repeat(depth[:1], lead, 0), depth]))
    sidecar = json.loads((src / f"{name}.json").read_text())
    first = [h for h in sidecar["hands"] if h["frame"] == 0]
    sidecar["hands"] = ([{**h, "frame": f} for f in range(lead) for h in first]
                        + [{**h, "frame": h["frame"] + lead} for h in sidecar["hands"]])
    (dst / f"{name}.json").write_text(json.dumps(sidecar))
    gt = json.loads((src / f"{name}.gt.json").read_text())
    for key in ("contact_frame", "uv_frame", "lift_start_frame"):
        if key in gt:
            gt[key] += lead
    gt["frames"] = frames
    gt["phases"] = {"wait": [0, lead - 1], **{k: [a + lead, b + lead] for k, (a, b) in gt.get("phases", {}).items()}}
    (dst / f"{name}.gt.json").write_text(json.dumps(gt))
    mask0 = src / gt.get("object_mask_frame0", f"{name}.mask0.png")
    if mask0.exists():
        (dst / mask0.name).write_bytes(mask0.read_bytes())
    return dst


def _synth(out: Path, clips: int, seed: int, size: tuple[int, int], frames: int | None, log,
           mix: str = "kitchen") -> Path:
    from human2afford.synth import generate

    log(f"synthesising {clips} clip(s) ({frames or 'default'} frames) into {out} ...")
    generate(out, clips, seed, size, frames=frames, workers=min(2, clips), mix=mix)
    return out


# ---- the figures ----


def decode_throughput(videos: Path) -> dict:
    """Every frame of every video under ``videos`` decoded to (H, W, 3) uint8 RGB, as ingest does."""
    frames, started = 0, time.perf_counter()
    for path in sorted(p for p in videos.rglob("*") if p.suffix.lower() in VIDEO_SUFFIXES):
        n = probe_video(str(path)).num_frames
        frames += sum(1 for _ in iter_frames(str(path), range(n)))
    return {"frames": frames, "seconds": max(time.perf_counter() - started, 1e-9)}


def _stages_per_clip(runs: list[dict], clips: int) -> dict[str, float]:
    stages = runs[0]["report"]["stages"]
    return {name: round(statistics.median(r["report"]["stages"][name]["seconds"] for r in runs) / clips, 4)
            for name in stages}


def _median_cpu(runs: list[dict]) -> float | None:
    totals = []
    for r in runs:
        cpu = [e.get("cpu_seconds") for e in _markers(Path(r["out"]))]
        if cpu and all(c is not None for c in cpu):
            totals.append(sum(cpu))
    return round(statistics.median(totals), 2) if totals else None


def _markers(out: Path) -> list[dict]:
    return [json.loads(m.read_text()) for m in (out / "manifests").rglob("*.json") if m.parent.name != "manifests"]  # not run.json or progress.json


def _workers(out: Path) -> dict[str, dict]:
    """Per worker process ("hostname:pid") of a run: its node, jobs and peak RSS, from the markers."""
    workers: dict[str, dict] = {}
    for entry in _markers(out):
        if entry.get("worker") is None:
            continue
        w = workers.setdefault(entry["worker"], {"node_id": entry.get("node_id"), "jobs": 0, "peak_rss_bytes": 0})
        w["jobs"] += 1
        w["peak_rss_bytes"] = max(w["peak_rss_bytes"], entry.get("peak_rss_bytes") or 0)
    return workers


def _same_dataset(outs: list[str]) -> bool:
    import pyarrow.parquet as pq

    def rows(out):
        found = []
        for f in sorted(Path(out, "dataset").glob("*.parquet")):
            found += pq.read_table(f).to_pylist()
        return sorted(found, key=lambda r: r["sample_id"])

    first = rows(outs[0])
    return all(rows(o) == first for o in outs[1:])


def format_bench(result: dict) -> str:
    w = result["wall_s_median"]
    lines = [
        f"clips {result['clips']}, samples {result['samples']}, median of {result['repeats']}, "
        f"load {result['load']['before'][0]} -> {result['load']['after'][0]} on {result['cpus']} CPUs",
        f"serial {w['serial']:.1f} s | ray 1 worker {w['ray1']:.1f} s | ray 2 workers {w['ray2']:.1f} s",
        f"clips/min {result['clips_per_min']}  samples/min {result['samples_per_min']}  "
        f"ray2/ray1 {result['ray2_vs_ray1']}  ray/serial {result['ray_vs_serial']}",
        "stage CPU seconds: " + ", ".join(f"{k} {v}" for k, v in result["stage_cpu_s_median"].items()),
        f"rerun of the finished run {result['resume_s']:.2f} s = {100 * result['resume_vs_full']:.1f} % of the full run",
        f"peak RSS {result['peak_rss_bytes']['long'] / 2**20:.0f} MiB ({result['peak_rss_bytes']['long_frames']} frames) "
        f"vs {result['peak_rss_bytes']['short'] / 2**20:.0f} MiB ({result['peak_rss_bytes']['short_frames']} frames): "
        f"x{result['rss_60s_vs_5s']}",
        f"bytes/sample {result['bytes_per_sample']}  decode-only {result['decode_fps']} frames/s  "
        f"datasets identical: {result['identical_datasets']}",
        "s/clip by stage: " + ", ".join(f"{k} {v:.3f}" for k, v in
                                        sorted(result["stages_s_per_clip"].items(), key=lambda kv: -kv[1])),
    ]
    return "\n".join(lines)
