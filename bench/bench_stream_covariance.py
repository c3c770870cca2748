"""A stream's per-frame cost with compute_covariance (each frame's covariances and lag
covariances read off the tracks' iSAM2s, stream_covariance.py) beside without, in one run.

Two recordings: bench_core.py's (12 cameras x 2 hands, 2 px noise, 3% outliers, 5% dropouts) and
a 4-camera one with the same noise; ``--frames`` frames through an IncrementalSmoother with the
default config, with and without compute_covariance, alternating ``--rounds`` times; per frame
the quicker round's CPU time (time.process_time), from frame 30 on (after the warm-up's first
fit). It prints, and writes to docs/benchmarks.md, the percentiles and the re-root frames'.

    python bench/bench_stream_covariance.py [--frames 300] [--rounds 2] [--no-write]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.incremental import IncrementalSmoother  # noqa: E402
from handgraph.estimators.simulation import hand_motion, observe, ring_rig  # noqa: E402

NOISE = dict(noise_px=2.0, outlier_fraction=0.03, dropout=0.05)  # as bench_core.py
CONFIGS = {"without": EstimatorConfig(), "compute_covariance": EstimatorConfig(compute_covariance=True)}
FROM_FRAME = 30


def frame_ms(rig, detections, config) -> tuple[np.ndarray, np.ndarray]:
    """[T] CPU milliseconds of each ``add``, and [T] whether a hand re-rooted in it."""
    smoother = IncrementalSmoother(rig, config, detections.hands)
    out, rerooted = [], []
    for i in range(len(detections)):
        frame, before = detections.frame(i), smoother.reroots
        started = time.process_time()
        smoother.add(frame)
        out.append((time.process_time() - started) * 1e3)
        rerooted.append(smoother.reroots > before)
    return np.array(out), np.array(rerooted)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    motion = hand_motion(args.frames, seed=0)
    lines = [
        "| cameras | config | p50 ms | p90 ms | p99 ms | re-root frames p50 ms | p50 ratio |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for cameras in (12, 4):
        rig = ring_rig(cameras)
        detections = observe(rig, motion, seed=0, **NOISE)
        rounds = {label: [] for label in CONFIGS}
        for _ in range(args.rounds):
            for label, config in CONFIGS.items():
                rounds[label].append(frame_ms(rig, detections, config))
        base = None
        for label, runs in rounds.items():
            ms = np.min([r[0] for r in runs], axis=0)[FROM_FRAME:]
            rerooted = runs[0][1][FROM_FRAME:]
            p50 = np.percentile(ms, 50)
            base = p50 if base is None else base
            lines.append(
                f"| {cameras} | {label} | {p50:.2f} | {np.percentile(ms, 90):.2f} | {np.percentile(ms, 99):.2f} "
                f"| {np.median(ms[rerooted]):.2f} | {p50 / base:.2f} |"
            )
    print("\n".join(lines))
    if args.no_write:
        return
    body = (
        "## A stream's cost per frame with its covariances (compute_covariance)\n\n"
        f"`{command_line()}` on {machine()}: bench_core.py's motion, 2 hands, 2 px noise, 3% outliers, 5% dropouts, "
        f"seen by a ring of 12 and of 4 cameras; {args.frames} frames, CPU time per frame from frame {FROM_FRAME} on, "
        f"the quicker of {args.rounds} alternating rounds frame by frame, default config (constant position, window 15) "
        "with and without compute_covariance. The covariances cost one iSAM2 joint marginal of the newest three frames "
        "per hand and frame (ISAM2.jointMarginalCovariance over 63 keys), whatever the number of cameras; a re-root "
        "adds one over two frames of the old tree (stream_covariance.ReRootBridge).\n\n" + "\n".join(lines)
    )
    write_section("bench_stream_covariance", body)


if __name__ == "__main__":
    main()
