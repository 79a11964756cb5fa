"""SIGKILL at any moment, then rerun: the same final dataset as an uninterrupted run."""
import os
import random
import signal
import subprocess
import sys
import time

from human2afford.storage import Storage
from tests.helpers import dataset_rows


def _start(videos, out, executor):
    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
           "--executor", executor, "--shard-size", "1", "--no-progress"]
    # a new session, so the kill takes the whole process group (Ray's own processes included)
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _kill_after(proc, seconds):
    try:
        proc.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _finish(videos, out, executor="serial"):
    proc = _start(videos, out, executor)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr.decode()[-2000:]
    return stdout.decode() + stderr.decode()


def _no_temporaries_visible(out):
    names = [p.name for p in out.rglob("*")]
    visible = Storage().list_files(str(out), ".parquet")
    assert not [v for v in visible if "/.tmp-" in v]
    return names


def test_killed_serial_runs_resume_to_the_identical_dataset(serial_run, synth_clips, tmp_path):
    baseline, report = serial_run
    full = max(report["_test_wall_s"], 2.0)
    out = tmp_path / "out"
    # five moments of the run, drawn once (seeded): each kill leaves a lease behind that the next run takes over
    for fraction in sorted(random.Random(5).uniform(0.05, 0.9) for _ in range(5)):
        _kill_after(_start(synth_clips, out, "serial"), full * fraction)
        _no_temporaries_visible(out)
    _finish(synth_clips, out)
    rows = dataset_rows(out)
    assert rows == dataset_rows(baseline)
    assert len({r["sample_id"] for r in rows}) == len(rows)


def test_killed_ray_run_resumes_to_the_identical_dataset(serial_run, synth_clips, tmp_path):
    baseline, report = serial_run
    out = tmp_path / "out"
    proc = _start(synth_clips, out, "ray")
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:  # wait for the first completed job
        if out.exists() and any((out / "manifests").rglob("*.json")):
            break
        time.sleep(0.2)
    time.sleep(0.5)  # let it get into the middle of the work
    _kill_after(proc, 0)
    _finish(synth_clips, out, "ray")
    assert dataset_rows(out) == dataset_rows(baseline)
