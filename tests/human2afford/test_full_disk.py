"""A full disk under OUT/ mid-run: one clear fatal line, nothing half-written left (not even
hidden), and once there is room the same command resumes to the uninterrupted run's dataset.
A real tmpfs where the machine lets us mount one, else the same through a simulated ENOSPC."""
from __future__ import annotations

import errno
import shutil
import subprocess
import sys

import pytest

from tests.helpers import dataset_rows

SMALL = "3m"  # room for the first shards of the 3-clip run (about 7 MB in all), not for the rest


def _cmd(videos, out):
    return [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
            "--executor", "serial", "--shard-size", "1", "--no-progress"]


def _mount_tmpfs(where, size) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True).returncode == 0


def _leftovers(out):
    return [p for p in out.rglob("*") if p.name.startswith(".tmp-")]


def test_a_full_disk_is_one_clear_line_and_a_resume_completes(synth_clips, serial_run, tmp_path, monkeypatch):
    disk = tmp_path / "disk"
    if _mount_tmpfs(disk, SMALL):
        partial = disk / "out"
        try:
            proc = subprocess.run(_cmd(synth_clips, partial), capture_output=True, text=True, timeout=600)
            assert proc.returncode == 1
            assert proc.stderr.strip().splitlines()[-1].startswith("h2a: fatal: no space left on the device")
            assert "Traceback" not in proc.stderr and not _leftovers(partial)
            subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)  # room again, in place
            _resumes(synth_clips, partial, serial_run)
        finally:
            subprocess.run(["umount", str(disk)], check=False)
        return
    # no mount here: the disk fills at the sixth write
    from human2afford import storage as storage_mod
    from human2afford.cli import main

    partial = tmp_path / "partial"
    real, calls = storage_mod.Storage.write_bytes, {"n": 0}

    def filling(self, uri, data):
        calls["n"] += 1
        if calls["n"] > 5:
            raise OSError(errno.ENOSPC, "No space left on device", uri)
        return real(self, uri, data)

    monkeypatch.setattr(storage_mod.Storage, "write_bytes", filling)
    assert main(["run", "--videos", str(synth_clips), "--out", str(partial), "--executor", "serial",
                 "--shard-size", "1", "--no-progress"]) == 1
    monkeypatch.setattr(storage_mod.Storage, "write_bytes", real)
    assert not _leftovers(partial)
    _resumes(synth_clips, partial, serial_run)


def _resumes(synth_clips, partial, serial_run):
    markers = [p for p in (partial / "manifests").rglob("*.json") if p.parent.name != "manifests"]
    assert markers, "the disk filled before any job was complete: not mid-run"
    proc = subprocess.run(_cmd(synth_clips, partial), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert "resumed: " in proc.stdout
    assert dataset_rows(partial) == dataset_rows(serial_run[0])
