"""Small builders for test inputs (real files: PyAV-encoded videos, npz depth, JSON sidecars)."""
from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np


def write_video(path: Path, frames: int = 6, size: tuple[int, int] = (64, 48), codec: str = "libx264") -> Path:
    """A real H.264 mp4 of moving noise: ``frames`` frames of ``size`` (W, H)."""
    w, h = size
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (h, w + frames, 3), dtype=np.uint8)
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=30)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        for i in range(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(base[:, i:i + w]), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def write_depth(path: Path, frames: int, size: tuple[int, int], value_mm: int = 600) -> Path:
    w, h = size
    np.savez_compressed(path, depth=np.full((frames, h, w), value_mm, np.uint16))
    return path


def write_sidecar(path: Path, **fields) -> Path:
    path.write_text(json.dumps(fields))
    return path


def hand_rows(frame: int, joints: int = 21):
    return {"frame": frame, "side": "right", "joints_cam": [[0.0, 0.0, 0.5]] * joints,
            "joints_uv": [[10.0, 10.0]] * joints}


def marker_times(out: Path) -> dict[str, int]:
    """Completion markers of a run and their mtimes (run.json left out)."""
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in (out / "manifests").rglob("*.json")
            if p.name != "run.json"}


def dataset_rows(out: Path) -> list[dict]:
    """All visible dataset rows of a run, sorted by sample_id."""
    import pyarrow.parquet as pq

    rows = []
    for f in sorted((out / "dataset").glob("*.parquet")):
        rows += pq.read_table(f).to_pylist()
    return sorted(rows, key=lambda r: r["sample_id"])


def h2a_run(videos, out, *extra: str, timeout: int = 600):
    """``h2a run`` in a subprocess with the serial executor: (returncode, stdout, stderr)."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
           "--executor", "serial", "--no-progress", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr
