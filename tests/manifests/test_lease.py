"""One writer per output: a second run refuses, naming the holder; a SIGKILLed or silent holder is
taken over; the lease works on S3 too. Real processes, a real S3 server."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from human2afford.storage import Storage, StorageOptions
from manifests.lease import LEASE_NAME, Lease, LeaseHeld
from tests.helpers import dataset_rows


def _run(videos, out, *extra):
    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
           "--executor", "serial", "--shard-size", "1", "--no-progress", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _wait_for_lease(out, proc, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if (out / LEASE_NAME).exists() and (out / LEASE_NAME).stat().st_size:
            return json.loads((out / LEASE_NAME).read_text())
        time.sleep(0.05)
    raise AssertionError("the run never took its lease")


def test_a_second_run_refuses_naming_the_holder(synth_clips, serial_run, tmp_path):
    out = tmp_path / "out"
    first = _run(synth_clips, out)
    holder = _wait_for_lease(out, first)
    second = _run(synth_clips, out)
    _, err = second.communicate(timeout=120)
    err = err.decode().strip()
    assert second.returncode == 2 and len(err.splitlines()) == 1, err
    assert f"is being written by another run (host {socket.gethostname()}, pid {first.pid}, started " in err
    assert holder["pid"] == first.pid
    assert first.wait(timeout=600) == 0
    assert not (out / LEASE_NAME).exists()  # released at the end
    assert dataset_rows(out) == dataset_rows(serial_run[0])  # the refused run wrote nothing


def test_a_killed_holder_is_taken_over_and_the_run_completes(synth_clips, serial_run, tmp_path):
    out = tmp_path / "out"
    first = _run(synth_clips, out)
    _wait_for_lease(out, first)
    time.sleep(1.0)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    assert (out / LEASE_NAME).exists()  # a dead run's lease stays behind
    again = _run(synth_clips, out)
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0, err.decode()[-1500:]
    assert f"took over the output from a run that is gone (host {socket.gethostname()}, pid {first.pid}" in err.decode()
    assert dataset_rows(out) == dataset_rows(serial_run[0])


def _foreign_lease(out, heartbeat_age_s):
    out.mkdir(parents=True, exist_ok=True)
    now = time.time()
    (out / LEASE_NAME).write_text(json.dumps({"token": "t0", "host": "another-machine", "pid": 1, "started": now - 600,
                                              "heartbeat": now - heartbeat_age_s, "command": "h2a run"}))


def test_a_silent_holder_elsewhere_is_taken_over_only_once_stale(tmp_path):
    storage = Storage()
    _foreign_lease(tmp_path, 5)
    with pytest.raises(LeaseHeld, match="host another-machine, pid 1, started .* last heartbeat 5 s ago"):
        Lease(storage, str(tmp_path), stale_s=60, settle_s=0.05).acquire()
    _foreign_lease(tmp_path, 61)
    lease = Lease(storage, str(tmp_path), stale_s=60, settle_s=0.05).acquire()
    try:
        assert lease.took_over.host == "another-machine"
        assert json.loads((tmp_path / LEASE_NAME).read_text())["token"] == lease.token
    finally:
        lease.release()
    assert not (tmp_path / LEASE_NAME).exists()


def test_the_heartbeat_keeps_a_long_run_alive(tmp_path):
    storage = Storage()
    lease = Lease(storage, str(tmp_path), stale_s=0.8, settle_s=0.0).acquire()
    try:
        time.sleep(2.0)  # longer than stale_s: only the heartbeat keeps it fresh
        with pytest.raises(LeaseHeld):
            Lease(storage, str(tmp_path), stale_s=0.8, settle_s=0.0).acquire()
    finally:
        lease.release()


def test_a_damaged_lease_left_by_a_dying_writer_holds_nothing_once_old(tmp_path):
    (tmp_path / LEASE_NAME).write_text('{"token": "t1", "ho')
    old = time.time() - 60
    os.utime(tmp_path / LEASE_NAME, (old, old))
    lease = Lease(Storage(), str(tmp_path), settle_s=0.05).acquire()
    lease.release()


def test_on_s3_the_second_contender_refuses(s3_server):
    endpoint = s3_server[0]
    storage = Storage(StorageOptions(s3_endpoint=endpoint))
    out = "s3://bucket/lease-test/out"
    first = Lease(storage, out, stale_s=30, settle_s=0.3).acquire()
    try:
        with pytest.raises(LeaseHeld, match=f"pid {os.getpid()}"):
            Lease(storage, out, stale_s=30, settle_s=0.3).acquire()
    finally:
        first.release()
    assert json.loads(storage.read_bytes(out + "/" + LEASE_NAME))["released"] is True
    Lease(storage, out, stale_s=30, settle_s=0.3).acquire().release()  # free again
