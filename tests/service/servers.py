"""Helpers of the service tests (a plain module, so test files import it by a name no other
folder's conftest shares): the `handgraph serve` subprocess, wire-precision detections, metrics,
and requests that hold a streaming call open."""

from __future__ import annotations

import queue
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc
from handgraph.estimators.types import Detections

START_TIMEOUT_S = 60.0


class ServerProcess:
    """One `handgraph serve` process; restartable on the same data directory."""

    def __init__(self, data_dir: Path, *args: str, workers: int = 2):
        self.data_dir = Path(data_dir)
        self.args = list(args)
        self.workers = workers
        self.proc: subprocess.Popen | None = None
        self.port: int | None = None
        self.metrics_port: int | None = None
        self.log_path = self.data_dir.parent / f"{self.data_dir.name}-server.log"

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self, port: int | None = None) -> ServerProcess:
        command = [
            sys.executable, "-m", "handgraph.clients.cli", "serve", "--host", "127.0.0.1",
            "--port", str(port if port is not None else 0), "--data-dir", str(self.data_dir),
            "--workers", str(self.workers), "--grace", "3", *self.args,
        ]
        log = open(self.log_path, "a")
        self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=log, text=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        line = ""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if line or self.proc.poll() is not None:
                break
        match = re.search(r"listening on [\d.]+:(\d+)", line)
        if not match:
            self.proc.kill()
            raise RuntimeError(f"server did not start: {line!r}; log: {self.log_path.read_text()[-2000:]}")
        self.port = int(match.group(1))
        metrics = re.search(r"metrics on [\d.]+:(\d+)", line)
        self.metrics_port = int(metrics.group(1)) if metrics else None
        return self

    def health(self, timeout: float = 2.0, credentials=None) -> str:
        if credentials is not None:
            channel = grpc.secure_channel(self.target, credentials)
        else:
            channel = grpc.insecure_channel(self.target)
        with channel:
            response = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=timeout)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)

    def resident_mib(self) -> tuple[float, float]:
        """Resident memory (MiB, from Linux's /proc) of the server process, and of its worker
        processes together."""
        workers = [
            int(entry.name) for entry in Path("/proc").iterdir()
            if entry.name.isdigit() and _parent(entry) == self.proc.pid and b"spawn_main" in _read_or_empty(entry / "cmdline")
        ]
        return _resident_mib(self.proc.pid), sum(_resident_mib(pid) for pid in workers)

    def kill(self) -> None:
        """kill -9: no shutdown code runs. Its workers see their pipe close and exit."""
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def terminate(self, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.terminate()
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def _read_or_empty(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError:  # the process has just ended
        return b""


def _parent(proc_entry: Path) -> int | None:
    stat = _read_or_empty(proc_entry / "stat")
    # pid (command) state ppid ...: the command may hold spaces and parentheses
    return int(stat.rsplit(b")", 1)[1].split()[1]) if stat else None


def _resident_mib(pid: int) -> float:
    for line in _read_or_empty(Path(f"/proc/{pid}/status")).splitlines():
        if line.startswith(b"VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


class HeldRequests:
    """The requests of a streaming call that stays open until the test ends it.

    A call fed from a list half-closes when the list runs out, and the server may then finish
    the call before the test has looked at it (a stream meant to hold a slot gives it back).
    Requests given here, or later to :meth:`send`, go out in order; the call half-closes only
    at :meth:`end`, which leaving the ``with`` block also does, so a failing test ends it too.
    """

    def __init__(self, *requests):
        self._queue: queue.Queue = queue.Queue()
        for request in requests:
            self.send(request)

    def send(self, request) -> None:
        self._queue.put(request)

    def end(self) -> None:
        self._queue.put(None)

    def __iter__(self):
        while (request := self._queue.get()) is not None:
            yield request

    def __enter__(self) -> HeldRequests:
        return self

    def __exit__(self, *exc_info) -> None:
        self.end()


def float32_detections(detections: Detections) -> Detections:
    """The detections as the wire carries them (float32), for exact in-process comparisons."""
    return Detections(
        keypoints=detections.keypoints.astype(np.float32).astype(np.float64),
        confidence=detections.confidence.astype(np.float32).astype(np.float64),
        frames=detections.frames,
        times=detections.times,
        cameras=detections.cameras,
        hands=detections.hands,
        assigned=detections.assigned,
        view_track=detections.view_track,
        body=detections.body,
    )


def scrape(server: ServerProcess) -> str:
    """The server's Prometheus text (it must run with --metrics-port)."""
    with urllib.request.urlopen(f"http://127.0.0.1:{server.metrics_port}/metrics", timeout=10) as response:
        return response.read().decode()


def scrape_until(server: ServerProcess, expected: dict[str, float], timeout: float = 10.0) -> str:
    """The server's Prometheus text once every sample in ``expected`` has its value.

    A call's own metrics are recorded after its status is sent, so the client can see the
    status before the count moves: scrape again until it has, or until ``timeout``, and
    return the last text either way so that the caller's assertions say what was missing.
    """
    deadline = time.monotonic() + timeout
    while True:
        text = scrape(server)
        if all(metric(text, name) == value for name, value in expected.items()) or time.monotonic() > deadline:
            return text
        time.sleep(0.05)


def metric(text: str, name: str) -> float:
    """The value of one sample, e.g. 'handgraph_frames_total{outcome="ok"}'; 0 if absent."""
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.rsplit(" ", 1)[1])
    return 0.0
