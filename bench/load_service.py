"""Load on the gRPC service: how many live streams one server holds, and what happens beyond.

Each stream is what a 4-camera x 2-hand client sends: one frame every 1/30 s, paced in real
time. Streams are added in steps; at each step every stream runs for --seconds and the latency
of each frame (sent -> its 3D result back) is recorded. The ramp stops when the p99 passes the
target (50 ms). Then the server is restarted with its stream capacity set to the largest step
that met the target, held full, and further streams are opened: they must be refused quickly
with RESOURCE_EXHAUSTED while the admitted ones keep their latency.

The load generator runs on the same machine (one asyncio process, frames serialised ahead),
so the server gets somewhat less than the whole machine: the figures are a floor.

    python bench/load_service.py [--seconds 8] [--workers 2] [--steps 1,2,4,6,8,10,12,16] [--no-write]
"""

from __future__ import annotations

import argparse
import asyncio
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import grpc
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.simulation import simulate  # noqa: E402
from handgraph.v1 import handgraph_pb2 as pb  # noqa: E402
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc  # noqa: E402
from handgraph.v1.convert import frame_to_proto, rig_to_proto  # noqa: E402

FPS = 30.0
TARGET_P99_MS = 50.0


def start_server(data_dir: Path, workers: int, *extra: str) -> tuple[subprocess.Popen, int]:
    command = [sys.executable, "-m", "handgraph.clients.cli", "serve", "--port", "0", "--data-dir", str(data_dir),
               "--workers", str(workers), "--log-level", "warning", *extra]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = proc.stdout.readline()
    match = re.search(r"listening on [\d.]+:(\d+)", line)
    if not match:
        proc.kill()
        raise RuntimeError(f"server did not start: {line!r}")
    return proc, int(match.group(1))


class Recording:
    """A looped 4-camera, 2-hand recording, re-stamped per stream so time always increases."""

    def __init__(self, frames: int = 300):
        seq = simulate(frames, 4, noise_px=2.0, outlier_fraction=0.02, dropout=0.03, seed=5)
        self.rig = seq.rig
        self.frames = [frame_to_proto(seq.detections.frame(i), i) for i in range(len(seq.detections))]

    def frame(self, sequence: int) -> pb.Frame:
        message = pb.Frame()
        message.CopyFrom(self.frames[sequence % len(self.frames)])
        message.sequence = sequence
        message.frame = sequence
        message.time = sequence / FPS
        return message


async def run_stream(stub, recording: Recording, seconds: float, latencies: list, outcome: dict, start_at: float, session=None):
    """One paced live stream (in ``session``, or a new one; closed at the end); latencies (ms)
    of its frames go to ``latencies``, the frames the server skipped to outcome["skipped"]."""
    if session is None:
        try:
            session = await stub.CreateSession(pb.CreateSessionRequest(rig=rig_to_proto(recording.rig)), timeout=10)
        except grpc.aio.AioRpcError as error:
            outcome["create"] = error.code().name
            return
    outcome["skipped"] = 0
    count = int(seconds * FPS)
    sent_at: dict[int, float] = {}

    async def requests():
        yield pb.StreamRequest(open=pb.StreamOpen(session_id=session.session_id))
        for i in range(count):
            # Real-time pacing: frame i leaves at start + i / fps, however late the last answer.
            delay = start_at + i / FPS - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            sent_at[i] = time.perf_counter()
            yield pb.StreamRequest(frame=recording.frame(i))

    opened_at = time.perf_counter()
    try:
        call = stub.Stream(requests(), timeout=seconds + 60)
        async for response in call:
            kind = response.WhichOneof("kind")
            if kind == "opened":
                outcome["opened_ms"] = (time.perf_counter() - opened_at) * 1000.0
            elif kind == "result":
                latencies.append((time.perf_counter() - sent_at[response.result.sequence]) * 1000.0)
            elif kind == "skipped":
                outcome["skipped"] += response.skipped.last_sequence - response.skipped.first_sequence + 1
        outcome["stream"] = "OK"
    except grpc.aio.AioRpcError as error:
        outcome["stream"] = error.code().name
        outcome["refused_ms"] = (time.perf_counter() - opened_at) * 1000.0
    finally:
        try:
            await stub.CloseSession(pb.CloseSessionRequest(session_id=session.session_id), timeout=10)
        except grpc.aio.AioRpcError:
            pass


async def step(port: int, recording: Recording, streams: int, seconds: float, extra: int = 0):
    """``streams`` paced streams (staggered over one frame interval), plus ``extra`` opened once
    they run; returns (latencies of the first ones, outcomes of all)."""
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub = pb_grpc.HandGraphStub(channel)
        latencies: list[float] = []
        outcomes = [dict() for _ in range(streams + extra)]
        start = time.perf_counter() + 0.5
        tasks = [
            asyncio.ensure_future(run_stream(stub, recording, seconds, latencies, outcomes[i], start + i / (FPS * streams)))
            for i in range(streams)
        ]
        if extra:
            await asyncio.sleep(1.5 + 0.5)  # the admitted streams are running
            extra_latencies: list[float] = []
            tasks += [
                asyncio.ensure_future(run_stream(stub, recording, 1.0, extra_latencies, outcomes[streams + i], time.perf_counter()))
                for i in range(extra)
            ]
        await asyncio.gather(*tasks)
        return np.array(latencies), outcomes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="seconds each step streams (default 8)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", default="1,2,4,6,8,10,12,16", help="numbers of streams to try, in order")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    recording = Recording()
    steps = [int(s) for s in args.steps.split(",")]
    rows = []
    capacity = 0
    with tempfile.TemporaryDirectory() as tmp:
        proc, port = start_server(Path(tmp) / "ramp", args.workers, "--config", _config(Path(tmp), max_streams=1000, measured_admission=False))
        try:
            for streams in steps:
                latencies, outcomes = asyncio.run(step(port, recording, streams, args.seconds))
                expected = streams * int(args.seconds * FPS)
                p50, p99 = np.percentile(latencies, [50, 99]) if latencies.size else (np.nan, np.nan)
                ok = sum(o.get("stream") == "OK" for o in outcomes)
                rows.append((streams, len(latencies), expected, p50, p99, ok))
                print(f"{streams:3d} streams: {len(latencies)}/{expected} frames, p50 {p50:6.1f} ms, p99 {p99:6.1f} ms, {ok} ok", flush=True)
                if p99 <= TARGET_P99_MS and len(latencies) == expected:
                    capacity = streams
                else:
                    break
        finally:
            proc.terminate()
            proc.wait(30)

        # Beyond capacity: the server holds `capacity` streams and refuses the rest.
        extra = max(2, capacity // 2)
        proc, port = start_server(Path(tmp) / "full", args.workers, "--config", _config(Path(tmp), max_streams=max(capacity, 1)))
        try:
            latencies, outcomes = asyncio.run(step(port, recording, max(capacity, 1), args.seconds, extra=extra))
        finally:
            proc.terminate()
            proc.wait(30)
    refused = [o for o in outcomes[max(capacity, 1):] if o.get("stream") == "RESOURCE_EXHAUSTED"]
    refusal_ms = np.array([o["refused_ms"] for o in refused]) if refused else np.array([np.nan])
    admitted_p99 = float(np.percentile(latencies, 99)) if latencies.size else float("nan")
    print(f"over capacity: {len(refused)}/{extra} extra streams refused with RESOURCE_EXHAUSTED in "
          f"{np.nanmax(refusal_ms):.1f} ms at most; admitted streams' p99 {admitted_p99:.1f} ms")

    lines = [
        "## Service load: live streams on one server",
        "",
        f"`{command_line()}` on {machine()}: {args.workers} workers, journal synchronous=FULL, 4 cameras x 2 hands",
        f"per stream at {FPS:.0f} fps paced in real time, {args.seconds:.0f} s per step; the load generator shares the",
        "machine (one asyncio process). Latency: frame sent -> its 3D result received by the client.",
        "",
        "| streams | frames answered | p50 ms | p99 ms |",
        "|---:|---:|---:|---:|",
    ]
    lines += [f"| {s} | {n}/{e} | {p50:.1f} | {p99:.1f} |" for s, n, e, p50, p99, _ in rows]
    lines += [
        "",
        f"**Capacity: {capacity} live streams** with p99 under {TARGET_P99_MS:.0f} ms "
        f"({capacity / max(args.workers, 1):.1f} per worker). The server's default, `streams_per_worker = 1.5`, is the",
        "lowest of the runs made on this machine (4, 3 on a busy machine, and 4 streams with 2 workers); set it from",
        "this figure on yours.",
        "",
        f"Beyond it, with the capacity set to {max(capacity, 1)} and held full, {len(refused)} of {extra} further streams "
        f"were refused with RESOURCE_EXHAUSTED (QuotaFailure subject `streams`) within {np.nanmax(refusal_ms):.1f} ms, "
        f"while the admitted streams kept a p99 of {admitted_p99:.1f} ms.",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section("load_service", body)
    return 0


def _config(folder: Path, max_streams: int, measured_admission: bool = True) -> str:
    """Limits with the static cap at ``max_streams``; without ``measured_admission`` the
    workers' measured load refuses nothing (the ramp measures what they hold)."""
    path = folder / f"limits-{max_streams}-{measured_admission}.toml"
    text = f"[limits]\nmax_streams = {max_streams}\nmax_sessions = 2000\nmax_sessions_per_principal = 2000\n"
    if not measured_admission:
        text += "worker_utilisation = 1.0\nnew_stream_load = 0.001\n"
    path.write_text(text)
    return str(path)


if __name__ == "__main__":
    sys.exit(main())
