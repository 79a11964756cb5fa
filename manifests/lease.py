"""One writer per output: a lease in ``OUT/_lease.json``, taken before a run writes anything.

The lease names its holder (host, pid, start, the command) and a heartbeat its holder rewrites
every ``stale_s / 4`` seconds. A second run on the same output refuses, naming the holder. A lease
whose heartbeat is older than ``stale_s`` (its holder died, or lost its disk or network), or whose
holder is a process of this host that no longer exists (a SIGKILLed run), is taken over.

How the lease is taken: on a local disk, a free output's lease file is created only if absent
(``O_EXCL``). On S3 (pyarrow's filesystem offers no create-if-absent there), and to take over a
stale lease anywhere, the contender writes its own lease (a random token), waits ``settle_s``,
and reads it back;
only the run whose token is there goes on. S3 and local disks both give read-after-write
consistency, so of two runs that both wrote, both read the later write and exactly one goes on;
a run that comes later sees a live lease before it writes and refuses. ``settle_s`` must exceed
the time between one run's check and its write (milliseconds). A finished run deletes its local
lease; on S3 it marks it released instead.
"""
from __future__ import annotations

import json
import os
import secrets
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from human2afford.storage import Storage, is_s3, join

LEASE_NAME = "_lease.json"
DAMAGED_AGE_S = 5.0  # an unreadable lease file this old was left by a run that died writing it


class LeaseHeld(Exception):
    """Another live run holds the output's lease; the message names it."""


@dataclass
class Holder:
    token: str
    host: str
    pid: int
    started: float
    heartbeat: float
    command: str = ""

    @classmethod
    def of(cls, data: dict) -> "Holder":
        return cls(str(data["token"]), str(data["host"]), int(data["pid"]), float(data["started"]),
                   float(data["heartbeat"]), str(data.get("command", "")))

    def describe(self, now: float) -> str:
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started))
        return (f"host {self.host}, pid {self.pid}, started {started}, last heartbeat "
                f"{max(0.0, now - self.heartbeat):.0f} s ago")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Lease:
    """``with Lease(storage, out):`` holds the output's lease for the block (heartbeat in a thread)."""

    def __init__(self, storage: Storage, out: str, stale_s: float = 60.0, settle_s: float = 1.0,
                 command: str | None = None):
        self.storage, self.uri = storage, join(out, LEASE_NAME)
        self.stale_s, self.settle_s = stale_s, settle_s
        self.command = command if command is not None else " ".join(sys.argv)[:300]
        self.token = secrets.token_hex(8)
        self.started = time.time()
        self.took_over: Holder | None = None  # the stale holder this run replaced, if any
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- reading --------------------------------------------------------------------------
    def holder(self) -> Holder | None:
        try:
            data = json.loads(self.storage.read_bytes(self.uri))
            return None if data.get("released") else Holder.of(data)
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, TypeError):
            return None  # a damaged lease (half-written by a dead run) holds nothing

    def is_stale(self, holder: Holder, now: float) -> bool:
        if now - holder.heartbeat > self.stale_s:
            return True
        return holder.host == socket.gethostname() and not _alive(holder.pid)

    # --- taking it -------------------------------------------------------------------------
    def acquire(self) -> "Lease":
        now = time.time()
        current = self.holder()
        if current is not None and current.token != self.token:
            if not self.is_stale(current, now):
                raise LeaseHeld(f"{self.uri.rsplit('/', 2)[0]} is being written by another run ({current.describe(now)}); "
                                f"it is taken over once that run is gone or silent for {self.stale_s:.0f} s")
            self.took_over = current
        if current is None and not is_s3(self.uri) and self._create_exclusive():
            pass  # a local disk creates a file only if absent: no settling needed
        else:
            self._write()
            time.sleep(self.settle_s)
        winner = self.holder()
        if winner is None or winner.token != self.token:
            raise LeaseHeld(f"another run took this output's lease at the same moment "
                            f"({winner.describe(time.time()) if winner else 'unknown'})")
        self._thread = threading.Thread(target=self._beat, name="h2a-lease", daemon=True)
        self._thread.start()
        return self

    def _body(self) -> bytes:
        return json.dumps({"token": self.token, "host": socket.gethostname(), "pid": os.getpid(),
                           "started": self.started, "heartbeat": time.time(), "command": self.command}).encode()

    def _write(self) -> None:
        self.storage.write_bytes(self.uri, self._body())

    def _create_exclusive(self) -> bool:
        """Create the local lease file only if no other run created it first (O_EXCL); False when
        the file there is damaged and old (a run died writing it): it is then overwritten."""
        path = Path(self.uri)
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            other = self.holder()
            if other is None and time.time() - path.stat().st_mtime > DAMAGED_AGE_S:
                return False
            raise LeaseHeld(f"another run took this output's lease at the same moment "
                            f"({other.describe(time.time()) if other else 'unknown'})") from None
        with os.fdopen(fd, "wb") as f:
            f.write(self._body())
            f.flush()
            os.fsync(f.fileno())
        return True

    def _beat(self) -> None:
        while not self._stop.wait(max(0.2, self.stale_s / 4)):
            current = self.holder()
            if current is not None and current.token != self.token:
                print(f"h2a: warning: the output's lease was taken over ({current.describe(time.time())})",
                      file=sys.stderr)
                return
            try:
                self._write()
            except OSError:
                pass  # the storage is away for a moment: the next beat tries again

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        current = self.holder()
        if current is not None and current.token == self.token:
            if is_s3(self.uri):  # marked free, not deleted: some S3 servers trip on a key deleted and put again at once
                self.storage.write_bytes(self.uri, json.dumps({"released": True, "token": self.token}).encode())
            else:
                self.storage.delete(self.uri)

    def __enter__(self) -> "Lease":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
