"""Batch without covariances, with its posterior covariances, with its sampling covariances and
with its smoothing bias and the debiased estimate's covariances (EstimatorConfig.covariance_kind),
side by side in one run.

    OPENBLAS_NUM_THREADS=1 python bench/bench_sampling_covariance.py [--level L1] [--frames 300] [--reps 3] [--no-write]

On one simulated level (seed 0): batch's whole estimate each way, in alternating repetitions
(medians of wall time), so each kind's own cost is its difference from the run without; the
largest difference of the estimates' joints (the kind must not move them); how the kinds'
marginals compare (median over joints of tr sampling / tr posterior, tr debiased / tr
sampling); and the size of the smoothing bias against the sampling covariances' sigma.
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
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.simulation import simulate_operating_room  # noqa: E402

CONFIGS = {
    "no covariances": EstimatorConfig(),
    "posterior": EstimatorConfig(compute_covariance=True),
    "sampling": EstimatorConfig(compute_covariance=True, covariance_kind="sampling"),
    "debiased": EstimatorConfig(compute_covariance=True, covariance_kind="debiased"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--level", default="L1")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    seq = simulate_operating_room(args.level, args.frames, seed=0)
    times = {name: [] for name in CONFIGS}
    poses = {}
    for _ in range(args.reps):
        for name, config in CONFIGS.items():
            start = time.perf_counter()
            poses[name] = estimate(seq.rig, seq.detections, method="batch", config=config)
            times[name].append(time.perf_counter() - start)
    base = float(np.median(times["no covariances"]))
    lines = ["| batch | wall (median) | against no covariances | largest joint difference (m) |", "|---|---:|---:|---:|"]
    for name in CONFIGS:
        wall = float(np.median(times[name]))
        moved = float(np.nanmax(np.abs(poses[name].joints - poses["no covariances"].joints)))
        lines.append(f"| {name} | {wall:.2f} s | {wall / base:.2f}x | {moved:.1e} |")
    trace = {name: np.trace(poses[name].covariance, axis1=-2, axis2=-1) for name in ("posterior", "sampling", "debiased")}
    ratio, wider = trace["sampling"] / trace["posterior"], trace["debiased"] / trace["sampling"]
    pull = np.linalg.norm(poses["debiased"].smoothing_bias, axis=-1) / np.sqrt(trace["sampling"])  # |b| over the noise's rms
    body = "\n".join([
        "## Batch's sampling and debiased covariances: their cost",
        "",
        f"Command: `{command_line()}` ({machine()}). {args.level}, seed 0, {args.frames} frames; medians of {args.reps} alternating "
        "repetitions of the whole estimate. The sampling covariances take two selected inverses (a central difference along "
        "the projections' information) where the posterior takes one; the debiased kind five (finite differences up to the "
        "third derivative) and one banded solve per window for the bias.",
        "",
        *lines,
        "",
        f"Each joint's marginal, sampling against posterior (tr ratio over valid joints): median {np.nanmedian(ratio):.2f}, "
        f"5-95% {np.nanpercentile(ratio, 5):.2f}-{np.nanpercentile(ratio, 95):.2f}. Debiased against sampling: median "
        f"{np.nanmedian(wider):.2f}, 5-95% {np.nanpercentile(wider, 5):.2f}-{np.nanpercentile(wider, 95):.2f} (at least 1: the "
        "debiased estimate is the noisier). The smoothing bias |b| over the sampling covariances' rms sqrt(tr): median "
        f"{np.nanmedian(pull):.2f}, 95th percentile {np.nanpercentile(pull, 95):.2f}, largest {np.nanmax(pull):.2f}.",
    ])  # fmt: skip
    print(body)
    if not args.no_write:
        write_section("bench_sampling_covariance", body)


if __name__ == "__main__":
    main()
