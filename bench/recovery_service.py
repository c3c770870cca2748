"""Recovery after a crash: how long a killed server takes to give a long session back.

A session streams --frames frames (4 cameras x 2 hands, as fast as the server answers) to a
server that checkpoints every --checkpoint-every frames; the server is killed with SIGKILL,
restarted on the same data directory and a client reopens the stream, which opens once the
session's estimator is rebuilt. That is done twice on the same journal: once ignoring the
checkpoints (checkpoint_every = 0: every frame replayed) and once restoring the newest one
and replaying the frames after it. Also measured in the same run: the same frames through an
in-process IncrementalSmoother, and the health check's latency during the full replay (it
must stay prompt: the replay runs in a worker process).

    python bench/recovery_service.py [--frames 3000] [--checkpoint-every 900] [--no-write]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc
from load_service import FPS, start_server
from report import command_line, machine, write_section

from handgraph.clients.client import Client
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.simulation import simulate
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc


def in_process(rig, detections, checkpoint_every: int) -> tuple[float, list[float], list[int]]:
    """ms per frame of IncrementalSmoother.add, and the ms and bytes of each checkpoint()."""
    smoother = IncrementalSmoother(rig, hands=detections.hands)
    adding, checkpoint_ms, checkpoint_bytes = 0.0, [], []
    for i in range(len(detections)):
        started = time.perf_counter()
        smoother.add(detections.frame(i))
        adding += time.perf_counter() - started
        if checkpoint_every and (i + 1) % checkpoint_every == 0:
            started = time.perf_counter()
            checkpoint_bytes.append(len(smoother.checkpoint()))
            checkpoint_ms.append((time.perf_counter() - started) * 1000.0)
    return adding * 1000.0 / len(detections), checkpoint_ms, checkpoint_bytes


def poll_health(target: str, stop: threading.Event, latencies: list[float]) -> None:
    with grpc.insecure_channel(target) as channel:
        health = health_pb2_grpc.HealthStub(channel)
        while not stop.is_set():
            started = time.perf_counter()
            health.Check(health_pb2.HealthCheckRequest(), timeout=10)
            latencies.append((time.perf_counter() - started) * 1000.0)
            time.sleep(0.05)


def restart_and_reopen(data_dir: Path, port: int, config: Path, frames: int) -> tuple[float, float, list[float]]:
    """Restart on data_dir, reopen session "long"; (restart s, reopen s, health latencies ms)."""
    started = time.perf_counter()
    proc, port = start_server(data_dir, 1, "--port", str(port), "--config", str(config))
    restart_s = time.perf_counter() - started
    target = f"127.0.0.1:{port}"
    stop, health_ms = threading.Event(), []
    poller = threading.Thread(target=poll_health, args=(target, stop, health_ms))
    try:
        with grpc.insecure_channel(target) as channel:
            stub = pb_grpc.HandGraphStub(channel)
            poller.start()
            started = time.perf_counter()
            opening = pb.StreamRequest(open=pb.StreamOpen(session_id="long"))
            opened = next(iter(stub.Stream(iter([opening]), timeout=3600)))
            reopen_s = time.perf_counter() - started
        assert opened.opened.committed_sequence == frames - 1
    finally:
        stop.set()
        if poller.is_alive():
            poller.join()
        proc.kill()  # SIGKILL again: the next restart recovers the same journal
        proc.wait(30)
    return restart_s, reopen_s, health_ms


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=3000, help="frames the session streams before the crash")
    parser.add_argument("--checkpoint-every", type=int, default=900, help="the server's checkpoint_every (default 900)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    seq = simulate(args.frames, 4, noise_px=2.0, outlier_fraction=0.02, dropout=0.03, seed=5)
    rig, detections = seq.rig, seq.detections
    frames = len(detections)

    local_ms, checkpoint_ms, checkpoint_bytes = in_process(rig, detections, args.checkpoint_every)
    print(f"in-process IncrementalSmoother: {local_ms:.2f} ms/frame; checkpoint() "
          f"{np.median(checkpoint_ms):.1f} ms, {np.median(checkpoint_bytes) / 1024:.0f} KiB (median)", flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp) / "data"
        with_checkpoints, without = Path(tmp) / "checkpoints.toml", Path(tmp) / "no-checkpoints.toml"
        # Checkpoints by frames only (checkpoint_every_s = 0), so the frames replayed after the
        # newest one are known: frames % checkpoint_every.
        with_checkpoints.write_text(f"[server]\ncheckpoint_every = {args.checkpoint_every}\ncheckpoint_every_s = 0\n")
        without.write_text("[server]\ncheckpoint_every = 0\ncheckpoint_every_s = 0\n")
        proc, port = start_server(data_dir, 1, "--config", str(with_checkpoints))
        try:
            with Client(f"127.0.0.1:{port}") as client:
                session = client.create_session(rig, hands=detections.hands, session_id="long")
                started = time.perf_counter()
                for _ in session.stream(detections):
                    pass
                stream_ms = (time.perf_counter() - started) * 1000.0 / frames
            print(f"live stream, unpaced, checkpointing: {stream_ms:.2f} ms/frame", flush=True)
        finally:
            proc.kill()
            proc.wait(30)
        restart_s, full_s, health_ms = restart_and_reopen(data_dir, port, without, frames)
        print(f"restart to listening: {restart_s:.2f} s; full replay of {frames} frames: {full_s:.2f} s", flush=True)
        _, restored_s, _ = restart_and_reopen(data_dir, port, with_checkpoints, frames)

    after_checkpoint = frames % args.checkpoint_every if args.checkpoint_every else frames
    full_ms = full_s * 1000.0 / frames
    health = np.array(health_ms)
    print(f"from the checkpoint + {after_checkpoint} frames: {restored_s:.2f} s ({full_s / restored_s:.1f}x faster)")
    print(f"health during the full replay: {health.size} checks, p50 {np.median(health):.1f} ms, max {health.max():.1f} ms")

    hour_minutes = 3600 * FPS * full_ms / 1000.0 / 60.0
    body = f"""
## Service recovery: a long session after kill -9

`{command_line()}` on {machine()}: one session of {frames} frames (4 cameras x 2 hands)
streamed to a server (1 worker) that checkpoints every {args.checkpoint_every} frames, killed with
SIGKILL and restarted on its data directory; the stream opens once the session's estimator is
rebuilt. Both restarts recover the same journal, in the same run.

| measured in this run | value |
|---|---:|
| in-process `IncrementalSmoother.add` | {local_ms:.2f} ms/frame |
| in-process `checkpoint()`, median of {len(checkpoint_ms)} | {np.median(checkpoint_ms):.1f} ms, {np.median(checkpoint_bytes) / 1024:.0f} KiB |
| live stream through the server, unpaced, checkpointing | {stream_ms:.2f} ms/frame |
| restart to `listening` | {restart_s:.2f} s |
| reopen, checkpoints ignored: all {frames} frames replayed | {full_s:.2f} s ({full_ms:.2f} ms/frame, {full_ms / local_ms:.2f}x in-process) |
| reopen from the newest checkpoint, then {after_checkpoint} frames replayed | {restored_s:.2f} s (**{full_s / restored_s:.1f}x faster**) |
| health checks during the full replay | {health.size}, p50 {np.median(health):.1f} ms, max {health.max():.1f} ms |

Without checkpoints recovery grows with the session (an hour at 30 fps would take about
{hour_minutes:.0f} minutes at this rate); with them it is bounded by `checkpoint_every` frames of
replay plus restoring the checkpoint, which replays one window per hand. The frame that takes a
checkpoint also pays for it (the `checkpoint()` row above, the 256 kept results and one journal
write), once every `checkpoint_every` frames. The restored session
gives the uninterrupted run's numbers exactly (tests/service/test_service_lifecycle.py,
tests/estimators/test_factor_graph.py).
"""
    if not args.no_write:
        write_section("recovery_service", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
