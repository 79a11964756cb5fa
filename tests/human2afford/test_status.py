"""h2a status OUT: what the run writing OUT is doing, from the output alone, while it runs, after it
finished, and after it was killed."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

from human2afford.cli import main
from human2afford.status import run_status
from human2afford.storage import Storage
from manifests.lease import LEASE_NAME


def _run(videos, out):
    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
           "--executor", "serial", "--shard-size", "1", "--no-progress"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def test_status_of_a_finished_run(serial_run, capsys):
    out, report = serial_run
    assert main(["status", str(out), "--json"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert status["state"] == "finished" and status["samples"] == report["samples"]
    assert status["clips_total"] == report["clips_total"] and status["shards_done"] == status["shards_total"]
    assert {k: v["out"] for k, v in status["stages"].items()} == {k: v["out"] for k, v in report["stages"].items()}
    assert sum(r["count"] for r in status["rejects"]) == len(report["rejected"])
    assert main(["status", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"{out}: finished\n  last run: host {socket.gethostname()}")


def test_status_while_it_runs_then_after_a_kill(synth_clips, tmp_path):
    out = tmp_path / "out"
    proc = _run(synth_clips, out)
    deadline, seen = time.time() + 300, None
    while time.time() < deadline and proc.poll() is None:
        if (out / LEASE_NAME).exists() and (out / "manifests" / "progress.json").exists():
            status = run_status(Storage(), str(out))
            if status["state"] == "running" and status["shards_done"] > 0:
                seen = status
                break
        time.sleep(0.1)
    assert seen is not None, "never saw the run running"
    assert seen["holder"]["pid"] == proc.pid and seen["holder"]["live"] and seen["run"]["pid"] == proc.pid
    assert seen["shards_done"] < seen["shards_total"] == 3 and seen["clips_total"] == 3 and seen["eta_s"] > 0
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    stopped = run_status(Storage(), str(out))
    assert stopped["state"] == "stopped" and not stopped["holder"]["live"] and stopped["eta_s"] is None
    assert stopped["shards_in_flight"] == 0 and stopped["shards_done"] >= seen["shards_done"]


def test_status_of_nothing(tmp_path, capsys):
    assert main(["status", str(tmp_path / "never")]) == 0
    assert capsys.readouterr().out.strip() == f"{tmp_path / 'never'}: empty"
