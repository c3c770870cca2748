"""Overload on the gRPC service: admission by the workers' measured load, and live streams that
fall behind.

The finding this answers: three streams whose sessions sat on one worker were all admitted,
then all cut (RESOURCE_EXHAUSTED "stream_queue"). Here every stream's session is created on
worker 0 (a spare session created after each puts the next one on worker 1), and streams ask to
open one at a time, --stagger seconds apart (so each is measured before the next asks), each a
4-camera x 2-hand client paced at 30 fps for --seconds. The server runs its default admission
rule; its static cap (max_streams) is set to the number of attempts, so that the rule, not the
cap, decides. Two runs: the machine as it is, then with --hogs CPU-bound processes beside the
server (a busy machine). Per run: streams admitted and refused, how fast the refusals came, and
the admitted streams' frames answered and skipped and their latency (frame sent -> its result).

    python bench/overload_service.py [--attempts 6] [--seconds 10] [--stagger 1.5] [--hogs 2] [--no-write]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import grpc
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from load_service import FPS, Recording, run_stream, start_server  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.v1 import handgraph_pb2 as pb  # noqa: E402
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc  # noqa: E402
from handgraph.v1.convert import rig_to_proto  # noqa: E402

TARGET_P99_MS = 50.0
WORKERS = 2


async def overload(port: int, recording: Recording, attempts: int, seconds: float, stagger: float):
    """``attempts`` streams, all of sessions created on worker 0, opened ``stagger`` s apart;
    returns each one's (latencies ms, outcome)."""
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub = pb_grpc.HandGraphStub(channel)
        request = pb.CreateSessionRequest(rig=rig_to_proto(recording.rig))
        sessions, spares = [], []
        for _ in range(attempts):  # a new session goes to the worker with fewest sessions
            sessions.append(await stub.CreateSession(request, timeout=10))
            spares.append(await stub.CreateSession(request, timeout=10))
        latencies = [[] for _ in range(attempts)]
        outcomes = [dict() for _ in range(attempts)]
        tasks = []
        for i, session in enumerate(sessions):
            tasks.append(asyncio.ensure_future(
                run_stream(stub, recording, seconds, latencies[i], outcomes[i], time.perf_counter() + 0.05, session=session)
            ))
            await asyncio.sleep(stagger)
        await asyncio.gather(*tasks)
        for spare in spares:
            await stub.CloseSession(pb.CloseSessionRequest(session_id=spare.session_id), timeout=10)
    return latencies, outcomes


def start_hogs(count: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def summarise(label: str, latencies: list, outcomes: list, seconds: float) -> dict:
    admitted = [i for i, o in enumerate(outcomes) if o.get("stream") == "OK"]
    refused = [o for o in outcomes if o.get("stream") == "RESOURCE_EXHAUSTED"]
    cut = [o for o in outcomes if o.get("stream") not in ("OK", "RESOURCE_EXHAUSTED")]
    answered = np.concatenate([latencies[i] for i in admitted]) if admitted else np.array([])
    p50, p99 = np.percentile(answered, [50, 99]) if answered.size else (np.nan, np.nan)
    row = {
        "label": label,
        "asked": len(outcomes),
        "admitted": len(admitted),
        "refused": len(refused),
        "cut": len(cut),
        "refused_ms": max((o["refused_ms"] for o in refused), default=np.nan),
        "sent": len(admitted) * int(seconds * FPS),
        "answered": int(answered.size),
        "skipped": sum(outcomes[i]["skipped"] for i in admitted),
        "p50": p50,
        "p99": p99,
        "per_stream_p99": [float(np.percentile(latencies[i], 99)) if latencies[i] else np.nan for i in admitted],
    }
    print(f"{label}: {row['admitted']}/{row['asked']} admitted, {row['refused']} refused (max {row['refused_ms']:.1f} ms), "
          f"{row['cut']} cut; {row['answered']} answered + {row['skipped']} skipped of {row['sent']}; "
          f"p50 {p50:.1f} ms, p99 {p99:.1f} ms", flush=True)
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--attempts", type=int, default=6, help="streams that ask to open (default 6)")
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds each admitted stream streams (default 10)")
    parser.add_argument("--stagger", type=float, default=1.5, help="seconds between two streams asking (default 1.5)")
    parser.add_argument("--hogs", type=int, default=2, help="CPU-bound processes beside the server in the busy run (default 2)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    recording = Recording()
    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "limits.toml"
        config.write_text(f"[limits]\nmax_streams = {args.attempts}\nmax_sessions = 2000\nmax_sessions_per_principal = 2000\n")
        for label, hogs in (("as it is", 0), (f"{args.hogs} CPU hogs beside it", args.hogs)):
            started = start_hogs(hogs)
            try:
                proc, port = start_server(Path(tmp) / f"data-{hogs}", WORKERS, "--config", str(config))
                try:
                    latencies, outcomes = asyncio.run(overload(port, recording, args.attempts, args.seconds, args.stagger))
                finally:
                    proc.terminate()
                    proc.wait(30)
            finally:
                for hog in started:
                    hog.kill()
                    hog.wait()
            rows.append(summarise(label, latencies, outcomes, args.seconds))

    lines = [
        "## Service overload: admission by measured load, degraded streams",
        "",
        f"`{command_line()}` on {machine()} (load average {load_before[0]:.1f} before the run, on {os.cpu_count()} cores):",
        f"{WORKERS} workers with the default admission rule (a worker takes a stream while its measured utilisation plus",
        "the stream's load, 0.3 until measured, stays below 0.7) and the static cap raised to the number of attempts.",
        f"Every stream's session is created on worker 0; the streams ask to open {args.stagger:g} s apart, each 4 cameras x",
        f"2 hands paced at {FPS:.0f} fps for {args.seconds:g} s. Latency: frame sent -> its 3D result received.",
        "",
        "| machine | admitted / asked | refused within | cut | answered + skipped / sent | p50 ms | p99 ms | p99 per stream ms |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        per_stream = ", ".join(f"{v:.0f}" for v in r["per_stream_p99"])
        lines.append(
            f"| {r['label']} | {r['admitted']} / {r['asked']} | {_ms(r['refused_ms'])} | {r['cut']} | "
            f"{r['answered']} + {r['skipped']} / {r['sent']} | {r['p50']:.1f} | {r['p99']:.1f} | {per_stream} |"
        )
    cut = sum(r["cut"] for r in rows)
    lines += [
        "",
        f"Admitted streams cut: {cut} of {sum(r['admitted'] for r in rows)}; a stream that fell behind skipped frames instead",
        "(journaled and acknowledged, each said in a `Skipped` answer). Refusals: RESOURCE_EXHAUSTED, QuotaFailure subject",
        "`streams`, decided without waiting on anything (the time above is the client's: call start -> status).",
    ]
    quiet = rows[0]
    verdict = "under" if quiet["p99"] < TARGET_P99_MS else "over"
    lines += [
        f"The latency target ({TARGET_P99_MS:.0f} ms p99 at the admitted load) is for the machine as it is: p99 "
        f"{quiet['p99']:.1f} ms, {verdict} it. Beside CPU hogs the streams' latency shows the cores they lost, and the",
        "streams that fell behind skipped frames rather than being cut.",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section("overload_service", body)
    return 0


def _ms(value: float) -> str:
    return "-" if np.isnan(value) else f"{value:.1f} ms"


if __name__ == "__main__":
    sys.exit(main())
