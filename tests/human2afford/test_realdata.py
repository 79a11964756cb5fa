"""Real recordings nobody here made (../shared/realdata, read in place, never copied): clips without
a sidecar and MCAP bags go through `h2a run`, which finishes and accounts for every one of them
with a reject that says what is missing (the pixel-only path and MCAP ingest are later work)."""
import json

from tests.helpers import h2a_run


def _report(videos, out):
    code, _, err = h2a_run(videos, out)
    assert code == 0, err[-2000:]
    return json.loads((out / "report.json").read_text())


def test_real_unannotated_clips_and_bags_are_accounted_for(realdata, tmp_path):
    videos = realdata / "co-tracker"
    report = _report(videos, tmp_path / "out")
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
    report = _report(bags[0].parent, tmp_path / "out")
    mcap = [r for r in report["rejected"] if r["clip_uri"].endswith(".mcap")]
    assert mcap and all(r["stage"] == "ingest" and "MCAP" in r["reason"] for r in mcap)
