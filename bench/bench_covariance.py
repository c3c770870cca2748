"""Batch's covariances (``compute_covariance``) against a revision's, side by side in one run.

    OPENBLAS_NUM_THREADS=1 python bench/bench_covariance.py --baseline dc87507 [--level L1] [--frames 300] [--reps 1] [--no-write]

On one simulated level (seed 0), each package on its own simulator's recording: batch's whole
estimate without and with covariances, in alternating repetitions (medians), so the
covariances' own cost is the difference; the largest difference of the two estimates' joints
and covariances; and how correlated in time this tree's lag covariances say the error is
(median over joints of tr Cov(x_t, x_{t-l}) / sqrt(tr Cov(x_t) tr Cov(x_{t-l}))). The baseline
is a git revision's estimators package loaded beside this tree's (compare_core.py). Prints a
table and rewrites its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_core import Core, load_baseline  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402


def lag_correlation(poses) -> list[float]:
    """Per lag l = 1, 2: the median over present joints of tr Cov(x_t, x_{t-l}) over
    sqrt(tr Cov(x_t) tr Cov(x_{t-l}))."""
    traces = np.trace(poses.covariance, axis1=-2, axis2=-1)  # [T, H, 21]
    medians = []
    for index, lag in enumerate((1, 2)):
        cross = np.trace(poses.lag_covariance[lag:, :, :, index], axis1=-2, axis2=-1)
        ratio = cross / np.sqrt(traces[lag:] * traces[:-lag])
        medians.append(float(np.nanmedian(ratio)))
    return medians


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, help="git revision whose batch covariances to compare with")
    parser.add_argument("--level", default="L1")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--reps", type=int, default=1)
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    cores = [load_baseline(args.baseline), Core("this tree", "handgraph.estimators")]
    packages = ["handgraph_baseline.estimators", "handgraph.estimators"]
    walls = {(core.label, cov): [] for core in cores for cov in (False, True)}
    estimates = {}
    for _ in range(args.reps):
        for core, package in zip(cores, packages):
            seq = importlib.import_module(f"{package}.simulation").simulate_operating_room(args.level, args.frames, seed=0)
            for cov in (False, True):
                config = core.config(compute_covariance=cov)
                started = time.perf_counter()
                poses = core.estimate(seq.rig, seq.detections, method="batch", config=config)
                walls[core.label, cov].append(time.perf_counter() - started)
                print(f"  {core.label:20s} compute_covariance={cov}: {walls[core.label, cov][-1]:.2f} s", file=sys.stderr)
                if cov:
                    estimates[core.label] = poses
    old, new = (estimates[core.label] for core in cores)
    median = {key: float(np.median(values)) for key, values in walls.items()}
    extra = {core.label: median[core.label, True] - median[core.label, False] for core in cores}
    joints = float(np.nanmax(np.abs(new.joints - old.joints)))
    covariance = float(np.nanmax(np.abs(new.covariance - old.covariance)) / np.nanmax(np.abs(old.covariance)))
    lags = lag_correlation(new)
    rows = [
        "| | batch, no covariances (s) | batch with covariances (s) | the covariances' share (s) |",
        "|---|---|---|---|",
    ]
    for core in cores:
        rows.append(f"| {core.label} | {median[core.label, False]:.2f} | {median[core.label, True]:.2f} | {extra[core.label]:.2f} |")
    a, b = (core.label for core in cores)
    body = "\n".join(
        [
            "## Batch covariances from the banded system",
            "",
            f"`OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')} {command_line()}` ({machine()}; {args.level}, {args.frames} frames, seed 0, medians of {args.reps} alternating "
            "repetition(s) of the whole estimate; both packages in one process, on one shared machine).",
            "",
            *rows,
            "",
            f"The covariances cost {extra[a] / extra[b]:.1f}x less than the baseline's (per-key `gtsam.Marginals`); with them "
            f"the whole estimate takes {median[b, True] / median[a, True]:.2f}x the baseline's time. Joints: largest difference "
            f"{joints:.1e} m; covariances: largest difference {covariance:.1e} of the largest entry. This tree's lag "
            f"covariances (`Poses.lag_covariance`, new) put the error's correlation in time at {lags[0]:.3f} over 1 frame and "
            f"{lags[1]:.3f} over 2 (medians over the present joints of tr Cov(x_t, x_(t-l)) / sqrt(tr Cov(x_t) tr Cov(x_(t-l)))).",
        ]
    )
    print(body)
    if not args.no_write:
        write_section("covariance", body)


if __name__ == "__main__":
    main()
