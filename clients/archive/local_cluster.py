"""A Ray cluster of several nodes on this machine, to see what a real one does when it loses a
node (tests/clients/test_batch_cluster.py, bench/bench_archive.py): :class:`LocalCluster`, and
:func:`batch_losing_a_node`, a ``handgraph batch`` run on it that loses a worker node mid-run.

Each node is its own ``ray start --block`` process in a session of its own, so that killing its
process group (:meth:`LocalCluster.kill`) takes the node's raylet and every worker process on it
at once, as a machine that dies would. The head has no CPU: the tasks run on the workers only.
All listen on 127.0.0.1.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

START_TIMEOUT = 120.0  # seconds for every node to join (a loaded 2-core machine takes tens)
KILL_TIMEOUT = 180.0  # seconds for the node to be killed to finish a recording and take another
RUN_TIMEOUT = 300.0  # seconds for the run to end once the node is killed
STOP_TIMEOUT = 10.0  # seconds for a node to stop on SIGTERM before it is killed


class ClusterError(RuntimeError):
    """The cluster did not come up in time; the message holds what the nodes printed."""


class LocalCluster:
    """``with LocalCluster(workers=2) as cluster:`` a head and ``workers`` worker nodes of
    ``cpus`` CPUs each; ``cluster.address`` for ``ray.init`` or ``--ray``; ``cluster.node_ids``
    node name ("worker-1", ...) -> Ray node id; every node stopped at the end."""

    def __init__(self, workers: int = 2, cpus: int = 1) -> None:
        self.workers, self.cpus = workers, cpus
        self.address = f"127.0.0.1:{_free_port()}"
        self.node_ids: dict[str, str] = {}
        self._nodes: dict[str, subprocess.Popen] = {}
        self._logs = Path(tempfile.mkdtemp(prefix="handgraph-cluster-"))

    def __enter__(self) -> LocalCluster:
        try:
            head = ["--head", f"--port={self.address.split(':')[1]}", "--num-cpus=0", "--include-dashboard=false", f"--temp-dir={self._logs / 'ray'}"]
            self._start("head", head)
            self.node_ids = self._join_workers(time.monotonic() + START_TIMEOUT)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def kill(self, name: str) -> None:
        """Kill node ``name``'s process group (its raylet and workers) with SIGKILL, at once."""
        process = self._nodes[name]
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)

    def stop(self) -> None:
        """Stop every node still running: SIGTERM (ray start --block stops its processes), then
        SIGKILL for what is left after STOP_TIMEOUT; remove the nodes' files."""
        for process in self._nodes.values():
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT
        for process in self._nodes.values():
            try:
                process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait(timeout=30)
        for process in self._nodes.values():
            try:  # the node's children may outlive ray start: the group goes too
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        shutil.rmtree(self._logs, ignore_errors=True)  # the nodes' logs and Ray's session folder

    def _start(self, name: str, options: list[str]) -> None:
        ray = Path(sys.executable).with_name("ray")
        # Ports of their own: two nodes on one host would both take the fixed defaults (the agent's 52365).
        ports = [f"--{port}-port={_free_port()}" for port in ("node-manager", "object-manager", "metrics-export", "dashboard-agent-listen", "dashboard-agent-grpc", "runtime-env-agent")]
        command = [str(ray), "start", "--block", "--node-ip-address=127.0.0.1", f"--node-name={name}", "--disable-usage-stats", *ports, *options]
        log = open(self._logs / f"{name}.log", "wb")
        self._nodes[name] = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        log.close()

    def _wait_for_head(self, deadline: float) -> None:
        """Until the head's GCS accepts connections (bounded by ``deadline``)."""
        host, port = self.address.split(":")
        while True:
            self._check_running()
            try:
                socket.create_connection((host, int(port)), timeout=1).close()
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise ClusterError(f"the head did not listen in {START_TIMEOUT:.0f} s: {self._output()}") from None
                time.sleep(0.5)

    def _join_workers(self, deadline: float) -> dict[str, str]:
        """Start the worker nodes once the head is up (a raylet that cannot register with the
        GCS in 30 s gives up: on a loaded machine, a head still starting makes it so); node name
        -> node id once all are alive (bounded by ``deadline``)."""
        import ray

        self._wait_for_head(deadline)
        ray.init(address=self.address, log_to_driver=False, logging_level="ERROR")
        try:
            alive = self._wait_alive(ray, deadline)
            for index in range(1, self.workers + 1):  # one at a time: nodes starting together may pick the same free port
                self._start(f"worker-{index}", [f"--address={self.address}", f"--num-cpus={self.cpus}"])
                alive = self._wait_alive(ray, deadline)
            return alive
        finally:
            ray.shutdown()

    def _wait_alive(self, ray, deadline: float) -> dict[str, str]:
        """Node name -> node id, once every node started is alive (bounded by ``deadline``)."""
        while True:
            alive = {node["NodeName"]: node["NodeID"] for node in ray.nodes() if node["Alive"]}
            if set(self._nodes) <= set(alive):
                return alive
            self._check_running()
            if time.monotonic() > deadline:
                raise ClusterError(f"nodes alive after {START_TIMEOUT:.0f} s: {sorted(alive)}: {self._output()}")
            time.sleep(0.5)

    def _check_running(self) -> None:
        ended = [name for name, process in self._nodes.items() if process.poll() is not None]
        if ended:
            raise ClusterError(f"ray start of {', '.join(ended)} ended: {self._output()}")

    def _output(self) -> str:
        return " | ".join(f"{log.stem}: {log.read_text(errors='replace')[-2000:]}" for log in sorted(self._logs.glob("*.log")))


@dataclasses.dataclass(frozen=True)
class LostNodeRun:
    """A batch run that lost a node: its exit status and output, how many recordings had their
    done.json when the node was killed, and the run's seconds."""

    returncode: int
    stdout: str
    stderr: str
    done_at_kill: int
    seconds: float


def batch_losing_a_node(cluster: LocalCluster, manifest: Path, out: Path, node: str = "worker-2") -> LostNodeRun:
    """``handgraph batch --ray`` on ``cluster`` in a process of its own (into a new ``out``),
    ``node`` killed while it runs a recording: once it has finished one and every CPU of the
    cluster holds one (a recording's folder without done.json: its task has started), so that
    a task is lost with it and Ray must run it again. Needs recordings enough for that."""
    command = [str(Path(sys.executable).with_name("handgraph")), "batch", "--manifest", str(manifest), "--out", str(out), "--ray", cluster.address]
    started = time.perf_counter()
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + KILL_TIMEOUT
        slots = cluster.workers * cluster.cpus
        while not (cluster.node_ids[node] in _step_nodes(out) and _started(out) == slots):
            if run.poll() is not None:
                raise ClusterError(f"the run ended before {node} had finished a recording and taken another: {run.communicate()}")
            if time.monotonic() > deadline:
                raise ClusterError(f"{node} did not finish a recording and take another in {KILL_TIMEOUT:.0f} s")
            time.sleep(0.1)
        cluster.kill(node)
        done_at_kill = len(list(out.glob("*/done.json")))
        stdout, stderr = run.communicate(timeout=RUN_TIMEOUT)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    return LostNodeRun(run.returncode, stdout, stderr, done_at_kill, time.perf_counter() - started)


def _step_nodes(out: Path) -> list[str]:
    """The node of every step in the done.json files written so far (atomically: each whole)."""
    return [step["node"] for path in out.glob("*/done.json") for step in json.loads(path.read_text())["steps"].values()]


def _started(out: Path) -> int:
    """Recordings whose first task has started (made the folder) and whose last has not ended."""
    return sum(1 for folder in out.glob("*/") if not (folder / "done.json").exists())


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]
