"""A real two-node Ray cluster on this machine (``ray start --head`` and ``ray start --address`` on
127.0.0.1, one CPU each, separate temp dirs): ``h2a run --ray-address`` uses both nodes, survives
a worker process SIGKILLed mid-task and a node stopped mid-run, and gives the serial dataset.

One cluster for the module (each Ray start costs ~5 s and ~1 GiB); every process it started is
killed by its pid at the end."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tests.helpers import dataset_rows

REPO = Path(__file__).resolve().parents[2]
RAY = str(Path(sys.executable).parent / "ray")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _env() -> dict:
    # the workers import this checkout's code (an installed package would do on a real cluster)
    return dict(os.environ, PYTHONPATH=str(REPO), RAY_USAGE_STATS_ENABLED="0")


def _node_ports() -> list[str]:
    """Every port a node opens, free ones, so that other Ray instances on this machine never clash."""
    agent, grpc, metrics, runtime_env, node_manager, object_manager = _free_ports(6)
    return [f"--dashboard-agent-listen-port={agent}", f"--dashboard-agent-grpc-port={grpc}",
            f"--metrics-export-port={metrics}", f"--runtime-env-agent-port={runtime_env}",
            f"--node-manager-port={node_manager}", f"--object-manager-port={object_manager}"]


def _descendants(pid: int) -> set[int]:
    """Pids of the processes below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM a ``ray start --block`` (it stops its node), then SIGKILL whatever of it is left."""
    below = _descendants(proc.pid)
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for pid in below:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


class Cluster:
    def __init__(self):
        self.port = _free_ports(1)[0]
        self.address = f"127.0.0.1:{self.port}"
        # short paths: Ray's unix sockets live under them (108 bytes at most)
        self.temp_dirs = [tempfile.mkdtemp(prefix="h2a-ray-", dir="/tmp") for _ in range(2)]
        self.head = self.worker = None

    def start(self) -> None:
        common = ["--block", "--num-cpus=1", "--disable-usage-stats"]
        self.head = subprocess.Popen(
            [RAY, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={self.port}", "--include-dashboard=false",
             f"--temp-dir={self.temp_dirs[0]}", *common, *_node_ports()],
            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self._wait_for_nodes(1)
        self.worker = subprocess.Popen(
            [RAY, "start", f"--address={self.address}", "--node-ip-address=127.0.0.1",
             f"--temp-dir={self.temp_dirs[1]}", *common, *_node_ports()],
            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self._wait_for_nodes(2)

    def _wait_for_nodes(self, n: int, timeout: float = 90) -> None:
        probe = ("import ray, sys; ray.init(address=sys.argv[1], logging_level='ERROR', log_to_driver=False); "
                 "print(sum(1 for node in ray.nodes() if node['Alive']))")
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.head.poll() is not None:
                pytest.fail("ray start --head exited")
            got = subprocess.run([sys.executable, "-c", probe, self.address], capture_output=True, text=True,
                                 env=_env(), timeout=30)
            if got.returncode == 0 and got.stdout.strip().splitlines()[-1:] == [str(n)]:
                return
            time.sleep(1)
        pytest.fail(f"the cluster did not reach {n} nodes")

    def pids(self) -> set[int]:
        return {pid for proc in (self.head, self.worker) if proc is not None for pid in _descendants(proc.pid)}

    def close(self) -> None:
        for proc in (self.worker, self.head):
            if proc is not None:
                _stop(proc)
        for d in self.temp_dirs:
            shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster():
    c = Cluster()
    try:
        c.start()
        yield c
    finally:
        c.close()


def _start_driver(cluster: Cluster, videos, out) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "human2afford.cli", "run", "--videos", str(videos), "--out", str(out),
           "--ray-address", cluster.address, "--shard-size", "1", "--no-progress"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), cwd=REPO,
                            start_new_session=True)


def _finish(proc: subprocess.Popen) -> None:
    try:
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stderr.decode()[-2000:]


def _task_workers(cluster: Cluster) -> list[int]:
    """Pids of this cluster's worker processes that are running a task now (Ray titles them
    ``ray::run_jobs`` while they do, ``ray::IDLE`` otherwise)."""
    busy = []
    for pid in cluster.pids():
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if cmdline.startswith(b"ray::run_jobs"):
            busy.append(pid)
    return busy


def _marker_nodes(out: Path) -> dict[str, int]:
    import json

    nodes: dict[str, int] = {}
    for marker in (out / "manifests").rglob("*.json") if (out / "manifests").exists() else []:
        if marker.parent.name != "manifests":  # not run.json or progress.json
            try:
                node = json.loads(marker.read_text()).get("node_id")
            except ValueError:
                continue
            nodes[node] = nodes.get(node, 0) + 1
    return nodes


def test_a_worker_killed_mid_task_is_retried_and_nothing_is_lost(cluster, serial_run, synth_clips, tmp_path):
    baseline, _ = serial_run
    out = tmp_path / "out"
    driver = _start_driver(cluster, synth_clips, out)
    killed = None
    deadline = time.time() + 120
    while killed is None and time.time() < deadline and driver.poll() is None:
        busy = _task_workers(cluster)
        if busy:
            os.kill(busy[0], signal.SIGKILL)
            killed = busy[0]
        time.sleep(0.05)
    assert killed is not None, "no task was seen running"
    _finish(driver)
    rows = dataset_rows(out)
    assert rows == dataset_rows(baseline)
    assert len(_marker_nodes(out)) == 2  # both nodes ran tasks


def test_a_node_stopped_mid_run_leaves_the_identical_dataset(cluster, serial_run, synth_clips, tmp_path):
    baseline, _ = serial_run
    out = tmp_path / "out"
    driver = _start_driver(cluster, synth_clips, out)
    deadline = time.time() + 120
    while len(_marker_nodes(out)) < 2 and time.time() < deadline and driver.poll() is None:
        time.sleep(0.1)
    assert driver.poll() is None, "the run ended before both nodes had run a task"
    assert len(_marker_nodes(out)) == 2
    _stop(cluster.worker)  # the worker node goes away with the run half done
    _finish(driver)
    assert dataset_rows(out) == dataset_rows(baseline)
