"""Two replicas on this machine (docs/deployment.md): what routing costs, and what a replica's
death costs a stream on it.

Two `handgraph serve --replica-name` processes (1 worker each, separate journals). Measured in
one run: the latency of CreateSession directly against one replica and through ReplicaRouter
(which first asks every replica its load), alternating; how the router spread the sessions;
and, for a stream of --frames frames (4 cameras x 2 hands, unpaced) on replica A killed with
SIGKILL after --kill-after results and restarted at once on its journal, the gap the client saw
between the last result before the kill and the first after it, beside the restart's own time.

    python bench/replicas_service.py [--creates 40] [--frames 300] [--kill-after 100] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from load_service import start_server
from report import command_line, machine, write_section

from handgraph.clients.client import Client
from handgraph.clients.replicas import ReplicaRouter, replica_of
from handgraph.estimators.simulation import simulate

NAMES = ("or3-a", "or3-b")


def create_latencies(router: ReplicaRouter, direct: Client, rig, hands, creates: int) -> tuple[list[float], list[float], dict[str, int]]:
    """ms per CreateSession, direct and routed, alternating; sessions per replica (routed)."""
    direct_ms, routed_ms, spread, kept = [], [], dict.fromkeys(NAMES, 0), []
    for _ in range(creates):
        started = time.perf_counter()
        session = direct.create_session(rig, hands=hands)
        direct_ms.append((time.perf_counter() - started) * 1000.0)
        session.close()
        started = time.perf_counter()
        routed = router.create_session(rig, hands=hands)
        routed_ms.append((time.perf_counter() - started) * 1000.0)
        spread[replica_of(routed.id)] += 1
        kept.append(routed)  # open, so that the next placement sees it
    for session in kept:
        session.close()
    return direct_ms, routed_ms, spread


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--creates", type=int, default=40, help="sessions created each way (at most 64: 32 open per principal and replica)")
    parser.add_argument("--frames", type=int, default=300, help="frames of the stream on the replica that is killed")
    parser.add_argument("--kill-after", type=int, default=100, help="results before the kill")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    load_average = os.getloadavg()[0]  # the machine is shared: say how busy it was
    seq = simulate(args.frames, 4, noise_px=2.0, outlier_fraction=0.02, dropout=0.03, seed=5)
    rig, detections = seq.rig, seq.detections

    with tempfile.TemporaryDirectory() as tmp:
        started = [start_server(Path(tmp) / name, 1, "--replica-name", name) for name in NAMES]
        try:
            targets = [f"127.0.0.1:{port}" for _, port in started]
            with ReplicaRouter(targets, reconnect_attempts=40) as router, Client(targets[0]) as direct:
                direct_ms, routed_ms, spread = create_latencies(router, direct, rig, detections.hands, args.creates)
                print(f"create: direct p50 {np.median(direct_ms):.2f} ms, routed p50 {np.median(routed_ms):.2f} ms; spread {spread}", flush=True)
                session = router.create_session(rig, hands=detections.hands, session_id=f"{NAMES[0]}.bench")
                arrivals: list[float] = []
                reached = threading.Event()

                def stream():
                    for _ in session.stream(detections):
                        arrivals.append(time.perf_counter())
                        if len(arrivals) == args.kill_after:
                            reached.set()

                streaming = threading.Thread(target=stream)
                streaming.start()
                if not reached.wait(600):
                    raise RuntimeError("the stream did not reach the kill point")
                proc, port = started[0]
                proc.kill()
                proc.wait(30)
                killed_at = time.perf_counter()
                started[0] = start_server(Path(tmp) / NAMES[0], 1, "--replica-name", NAMES[0], "--port", str(port))
                restart_s = time.perf_counter() - killed_at
                streaming.join(600)
                if len(arrivals) != args.frames:
                    raise RuntimeError(f"the stream ended after {len(arrivals)} of {args.frames} results")
        finally:
            for proc, _ in started:
                proc.kill()
                proc.wait(30)

    gaps = np.diff(arrivals)
    before = gaps[: args.kill_after - 1]
    gap_s = float(gaps.max())
    print(f"replica killed: restart {restart_s:.2f} s, the stream's gap {gap_s:.2f} s "
          f"(results otherwise {np.median(before) * 1000:.1f} ms apart, p50); reconnects {session.reconnects}")
    body = f"""
## Several replicas: routing, and a replica killed mid-stream

`{command_line()}` on {machine()}: two replicas (`handgraph serve --replica-name`, 1 worker
each, separate journals) on this machine, its load average {load_average:.1f} at the start (other
work shares its 2 cores); every figure from the same run.

| measured | value |
|---|---:|
| CreateSession directly on one replica, p50 of {args.creates} | {np.median(direct_ms):.2f} ms |
| CreateSession through ReplicaRouter (GetServer to both, then the create), p50 of {args.creates}, alternating with the above | {np.median(routed_ms):.2f} ms (**{np.median(routed_ms) / np.median(direct_ms):.2f}x**) |
| sessions per replica after {args.creates} routed creates | {", ".join(f"{name} {count}" for name, count in spread.items())} |
| a stream's results before the kill, apart (p50; unpaced, 4 cameras x 2 hands) | {np.median(before) * 1000:.1f} ms |
| replica A killed (SIGKILL) after {args.kill_after} results: restart to `listening` on its journal | {restart_s:.2f} s |
| the gap the stream saw, last result before the kill to the first after | {gap_s:.2f} s |
| reconnects of the stream; results | {session.reconnects}; all {args.frames}, each once |

Routing costs one GetServer round trip per replica on each *new* session, nothing on later
calls (the session's Client is the replica's). A killed replica's streams wait for its restart
plus the client's reconnect backoff (at most 2 s between attempts) and the session's rebuild
from its checkpoint and journal; the other replica is not involved.
"""
    if not args.no_write:
        write_section("replicas_service", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
