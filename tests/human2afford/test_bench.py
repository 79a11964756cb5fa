"""``h2a bench`` on a tiny set: every key of conventions.md, values that make sense."""
import json
import math
import subprocess
import sys

KEYS = ("clips_per_min", "samples_per_min", "ray2_vs_ray1", "ray_vs_serial", "resume_vs_full", "rss_60s_vs_5s",
        "bytes_per_sample", "decode_fps", "stages_s_per_clip")


def test_bench_reports_the_conventions_keys_with_sane_values(synth_clips, tmp_path):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, "-m", "human2afford.cli", "bench", "--videos", str(synth_clips), "--repeats", "1",
           "--short-frames", "34", "--long-frames", "68", "--size", "320x240", "--shard-size", "1",
           "--work", str(tmp_path / "work"), "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert set(KEYS) <= set(result)
    assert result["clips"] == 3 and result["samples"] >= 2
    for key in KEYS[:-1]:
        assert isinstance(result[key], (int, float)) and math.isfinite(result[key]) and result[key] > 0, key
    assert result["clips_per_min"] * result["wall_s_median"]["ray2"] / 60 == __import__("pytest").approx(3, rel=0.02)
    # the rerun ran no job, and its pipeline (all but the process start and imports, ~0.6 s, which
    # on these three tiny clips is about what the whole full run takes) took a fraction of the run
    assert result["resume_jobs"] == {"total": 3 * 9, "complete": 3 * 9, "run": 0}
    assert result["resume_report_wall_s"] < result["wall_s_median"]["ray2"] / 4
    assert 0.5 < result["rss_60s_vs_5s"] < 3
    assert 10_000 < result["bytes_per_sample"] < 5_000_000
    assert result["decode_fps"] > 10
    stages = result["stages_s_per_clip"]
    assert set(stages) == {"ingest", "keyframes", "depth", "mask", "hand", "pose", "track", "contact", "dataset"}
    assert all(v >= 0 for v in stages.values())
    assert sum(stages.values()) <= result["wall_s_median"]["serial"] / 3 * 1.05
    assert result["identical_datasets"] is True
    assert "clips/min" in proc.stdout


def test_the_long_clip_is_the_short_one_waiting_at_its_first_frame(synth_clips, tmp_path):
    import shutil

    import numpy as np

    from human2afford.bench import hold_start
    from human2afford.media import probe_video

    short = tmp_path / "short"
    short.mkdir()
    for f in synth_clips.glob("clip_0000.*"):
        shutil.copy(f, short / f.name)
    n = probe_video(str(short / "clip_0000.mp4")).num_frames
    long = hold_start(short, tmp_path / "long", n + 25)
    assert probe_video(str(long / "clip_0000.mp4")).num_frames == n + 25
    depth_s, depth_l = (np.load(d / "clip_0000.depth.npz")["depth"] for d in (short, long))
    assert depth_l.shape[0] == n + 25
    assert (depth_l[:26] == depth_s[0]).all() and (depth_l[25:] == depth_s).all()
    hands_s, hands_l = (json.loads((d / "clip_0000.json").read_text())["hands"] for d in (short, long))
    assert {h["frame"] for h in hands_l} == set(range(n + 25)) >= {h["frame"] + 25 for h in hands_s}
    gt_s, gt_l = (json.loads((d / "clip_0000.gt.json").read_text()) for d in (short, long))
    assert gt_l["contact_frame"] == gt_s["contact_frame"] + 25 and gt_l["contact_uv"] == gt_s["contact_uv"]
