"""Real recordings nobody here made (../shared/realdata, read in place, never copied): clips without
a sidecar and MCAP bags go through `h2a run`, which finishes and accounts for every one of them
with a reject that says what is missing (the pixel-only path and MCAP ingest are later work)."""
import json
import subprocess
import sys


def test_real_unannotated_clips_and_bags_are_accounted_for(realdata, tmp_path):
    videos = realdata / "co-tracker"
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
           "--executor", "serial", "--no-progress"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    clips = sorted(p.name for p in videos.glob("*.mp4"))
    assert report["clips_total"] == len(clips) and report["samples"] == 0
    by_clip = {r["clip_uri"].rsplit("/", 1)[-1]: r for r in report["rejected"]}
    assert sorted(by_clip) == clips
    for r in by_clip.values():  # decoded fine; stopped where annotations are needed
        assert r["stage"] == "keyframes" and "sidecar hands" in r["reason"]
    assert report["stages"]["ingest"]["out"] == len(clips)


def test_real_mcap_bags_are_rejected_at_ingest_with_a_reason(realdata, tmp_path):
    bags = sorted(realdata.rglob("*.mcap"))
    assert bags, "the real data folder holds MCAP bags"
    root = bags[0].parent
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(root), "--out", str(out),
           "--executor", "serial", "--no-progress"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    mcap = [r for r in report["rejected"] if r["clip_uri"].endswith(".mcap")]
    assert mcap and all(r["stage"] == "ingest" and "MCAP" in r["reason"] for r in mcap)
