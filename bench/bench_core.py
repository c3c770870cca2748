"""Benchmark of the estimation core: accuracy and speed of every method, side by side.

    python bench/bench_core.py                    # full run (about 6 minutes on 2 cores)
    python bench/bench_core.py --stream-frames 2000 --no-write   # a quick look

Measures, in one run on one machine:
1. 300 frames x 12 cameras (2160x3840) x 2 hands with 2 px noise, 3% confident outliers and
   5% dropouts: wall time and accuracy of weighted DLT, robust DLT, batch (one window; and two
   windows on two worker processes) and incremental (per-frame latency percentiles);
2. a 10-minute stream (18,000 frames at 30 fps) through the incremental smoother: p99 latency
   of frames 100-1,100 against the last 1,000, and resident memory along the way.
It prints a table and rewrites its section of docs/benchmarks.md. Absolute times are noisy on a
shared machine; compare rows of one run.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.methods import estimate
from handgraph.estimators.simulation import hand_motion, observe, ring_rig

NOISE = dict(noise_px=2.0, outlier_fraction=0.03, dropout=0.05)


def rss_mib() -> float:
    """Current resident memory of this process (Linux), MiB."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def mpjpe(poses, truth) -> tuple[float, float]:
    error = np.linalg.norm(poses.joints - truth, axis=-1) * 1000
    mask = poses.valid & np.isfinite(error)
    return float(error[mask].mean()), float(mask.mean())


def methods_table(frames: int, seed: int) -> tuple[list[tuple], dict]:
    rig = ring_rig(12)
    truth = hand_motion(frames, seed=seed)
    detections = observe(rig, truth, seed=seed, **NOISE)
    estimate(rig, detections.slice(0, 5), method="batch")  # warm imports and caches
    runs = [
        ("weighted DLT", "dlt", EstimatorConfig()),
        ("robust DLT", "robust-dlt", EstimatorConfig()),
        ("batch (1 window)", "batch", EstimatorConfig()),
        ("batch (2 windows, 2 workers)", "batch", EstimatorConfig(batch_window=165, batch_overlap=30, workers=2)),
        ("incremental", "incremental", EstimatorConfig()),
    ]
    rows, extra = [], {}
    for label, method, config in runs:
        started = time.perf_counter()
        poses = estimate(rig, detections, method=method, config=config)
        wall = time.perf_counter() - started
        error, coverage = mpjpe(poses, truth)
        latency = ""
        if method == "incremental":
            latency = f"{poses.info['latency_ms_p50']:.1f} / {poses.info['latency_ms_p99']:.1f}"
        rows.append((label, error, coverage * 100, wall, frames / wall, latency))
        if method == "batch" and config.workers == 1:
            extra = {k: poses.info[k] for k in ("factors", "iterations", "prepare_s", "build_s", "solve_s", "sigma_px")}
    return rows, extra


def long_stream(frames: int, seed: int, report_every: int = 1000) -> dict:
    rig = ring_rig(12)
    truth = hand_motion(frames, seed=seed)
    detections = observe(rig, truth, seed=seed, **NOISE)
    smoother = IncrementalSmoother(rig, EstimatorConfig(), detections.hands)
    latencies = np.zeros(frames)
    memory = []
    for i in range(frames):
        frame = detections.frame(i)
        tick = time.perf_counter()
        smoother.add(frame)
        latencies[i] = time.perf_counter() - tick
        if i % report_every == 0 or i == frames - 1:
            memory.append((i, rss_mib()))
            print(f"  stream frame {i:6d}: p50 so far {np.median(latencies[: i + 1]) * 1000:.1f} ms, RSS {memory[-1][1]:.0f} MiB", file=sys.stderr)
    ms = latencies * 1000
    early = ms[100:1100]
    late = ms[-1000:]
    return {
        "frames": frames,
        "early_p50": float(np.percentile(early, 50)),
        "early_p99": float(np.percentile(early, 99)),
        "late_p50": float(np.percentile(late, 50)),
        "late_p99": float(np.percentile(late, 99)),
        "memory": memory,
        "reroots": smoother.reroots,
    }


def _thin(samples: list, keep: int) -> list:
    """About ``keep`` evenly spaced samples, always including the last."""
    picked = samples[:: max(1, len(samples) // keep)]
    return picked if picked[-1] is samples[-1] else picked + [samples[-1]]


def render(rows, extra, stream, command: str) -> str:
    lines = ["## Estimation core", ""]
    lines.append(f"Command: `{command}` ({machine()}). Simulated ring of 12 cameras 2160x3840 at about 1.5 m, two "
                 "articulated hands, 2 px detector noise, 3% confident gross outliers (40-200 px), 5% dropouts.")
    lines += ["", "### 300 frames x 12 cameras x 2 hands", ""]
    lines.append("| method | MPJPE mm | coverage % | wall s | frames/s | per-frame p50 / p99 ms |")
    lines.append("|---|---:|---:|---:|---:|---:|")
    for label, error, coverage, wall, fps, latency in rows:
        lines.append(f"| {label} | {error:.2f} | {coverage:.1f} | {wall:.2f} | {fps:.0f} | {latency} |")
    dlt_wall = rows[0][3]
    batch_wall = rows[2][3]
    lines += [
        "",
        f"Batch is {batch_wall / dlt_wall:.0f}x the wall time of weighted DLT in this run. Its time splits into "
        f"preparation (undistortion, robust DLT, bone lengths) {extra['prepare_s']:.2f} s, graph construction "
        f"{extra['build_s']:.2f} s ({extra['factors']} factors) and Levenberg-Marquardt {extra['solve_s']:.2f} s "
        f"({extra['iterations']} iterations); estimated pixel noise {extra['sigma_px']:.2f} px.",
    ]
    incremental = rows[-1]
    p50, p99 = (float(v) for v in incremental[5].split(" / "))
    lines += [
        "",
        "Against the targets of the estimation-core issue: batch under 3 s: "
        f"**{'met' if batch_wall < 3.0 else 'missed'}** ({batch_wall:.2f} s); incremental p50 under 10 ms: "
        f"**{'met' if p50 < 10 else 'missed'}** ({p50:.1f}); p99 under 20 ms: **{'met' if p99 < 20 else 'missed'}** ({p99:.1f}).",
    ]
    if stream:
        ratio = stream["late_p99"] / stream["early_p99"]
        mem = stream["memory"]
        lines += [
            "",
            f"### Incremental, a {stream['frames'] / 30 / 60:.0f}-minute stream ({stream['frames']} frames at 30 fps)",
            "",
            "| frames | p50 ms | p99 ms |",
            "|---|---:|---:|",
            f"| 100-1,100 | {stream['early_p50']:.2f} | {stream['early_p99']:.2f} |",
            f"| last 1,000 | {stream['late_p50']:.2f} | {stream['late_p99']:.2f} |",
            "",
            f"p99 of the last 1,000 frames / p99 of frames 100-1,100: **{ratio:.2f}** (target at most 1.2: "
            f"{'met' if ratio <= 1.2 else 'missed'}). "
            f"{stream['reroots']} re-roots. Resident memory (MiB) at frame: "
            + ", ".join(f"{i}: {m:.0f}" for i, m in _thin(mem, 8))
            + ".",
        ]
        worst_p50 = max(stream["early_p50"], stream["late_p50"])
        worst_p99 = max(stream["early_p99"], stream["late_p99"])
        lines += [
            "",
            "Against issue 12's stream target at 12 cameras x 2 hands (p50 under 8 ms, p99 under 15 ms, flat): p50 "
            f"**{'met' if worst_p50 < 8 else 'missed'}** ({worst_p50:.2f} ms at most), p99 "
            f"**{'met' if worst_p99 < 15 else 'missed'}** ({worst_p99:.2f} ms at most), flat "
            f"**{'met' if ratio <= 1.2 else 'missed'}** (the ratio above).",
        ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--stream-frames", type=int, default=18_000, help="0 skips the long stream")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    command = command_line()
    rows, extra = methods_table(args.frames, args.seed)
    stream = long_stream(args.stream_frames, args.seed + 1) if args.stream_frames >= 2200 else None
    section = render(rows, extra, stream, command)
    print(section)
    if not args.no_write:
        write_section("bench_core", section)


if __name__ == "__main__":
    main()
