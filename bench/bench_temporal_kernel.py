"""Batch's temporal kernel: Gaussian against the heavy-tailed ones (issue 12).

For bench_motion_noise.py's level and speed scenes (L0-L2 at half, their own and twice their
speed), at each seed, batch runs with the learnt motion sigma under every ``temporal_kernel``;
it prints the MPJPE of each, the CPU time of each kernel's runs, and the excess kurtosis of the
hands' accelerations (second differences, each joint's axis standardised, then pooled per hand)
on the truth and on the Gaussian estimate: is a fast reach heavy-tailed at all?

    python bench/bench_temporal_kernel.py                     # seeds 0 and 1, 150 frames
    python bench/bench_temporal_kernel.py --seeds 0 --levels L2 --no-write
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import kurtosis

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_motion_noise import SPEEDS, mpjpe_mm, scenes  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import TEMPORAL_KERNELS, EstimatorConfig  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402


def acceleration_kurtosis(joints: np.ndarray, fps: float) -> list[float]:
    """Per hand, the excess kurtosis of joints [T, H, 21, 3]'s second differences x fps^2,
    each joint's axis standardised first (so the joints' different scales do not count as a
    tail); NaN frames left out."""
    acceleration = (joints[2:] - 2.0 * joints[1:-1] + joints[:-2]) * fps**2
    out = []
    for h in range(joints.shape[1]):
        a = acceleration[:, h]
        z = (a - np.nanmean(a, axis=0)) / np.nanstd(a, axis=0)
        out.append(float(kurtosis(z[np.isfinite(z)])))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--levels", nargs="+", default=["L0", "L1", "L2"])
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    cpu = dict.fromkeys(TEMPORAL_KERNELS, 0.0)
    lines = [
        "| seed | scene | learnt sigma_acceleration | " + " | ".join(TEMPORAL_KERNELS) + " | kurtosis truth | kurtosis estimate |",
        "|" + "---|" * (len(TEMPORAL_KERNELS) + 5),
    ]
    for seed in args.seeds:
        for name, sequence in scenes(args.levels, SPEEDS, args.frames, seed, detectors=False):
            errors = []
            for kernel in TEMPORAL_KERNELS:
                started = time.process_time()
                poses = estimate(sequence.rig, sequence.detections, "batch", EstimatorConfig(temporal_kernel=kernel))
                cpu[kernel] += time.process_time() - started
                errors.append(mpjpe_mm(poses, sequence.truth))
                if kernel == "gaussian":
                    gaussian = poses
            fps = 1.0 / float(np.median(np.diff(sequence.detections.times)))
            truth_k = acceleration_kurtosis(sequence.truth, fps)
            estimate_k = acceleration_kurtosis(np.where(gaussian.valid[..., None], gaussian.joints, np.nan), fps)
            sigmas = ", ".join(f"{s:.3g}" for s in gaussian.info["motion_sigmas"])
            lines.append(
                f"| {seed} | {name} | {sigmas} | " + " | ".join(f"{e:.3f} mm" for e in errors)
                + f" | {truth_k[0]:.2f}, {truth_k[1]:.2f} | {estimate_k[0]:.2f}, {estimate_k[1]:.2f} |"
            )
            print(lines[-1], flush=True)
    times = ", ".join(f"{k} {cpu[k]:.1f} s ({cpu[k] / cpu['gaussian']:.2f}x)" for k in TEMPORAL_KERNELS)
    print(f"\nCPU time of each kernel's runs: {times}")
    if args.no_write:
        return
    body = (
        "## A heavy-tailed temporal kernel\n\n"
        f"`{command_line()}` on {machine()}: {args.frames} frames per scene, bench_motion_noise.py's level and speed "
        "scenes, batch with the learnt sigma_acceleration (per hand, shown) under each `temporal_kernel`; MPJPE per "
        "kernel, and the excess kurtosis (0 for a Gaussian, -1.5 for a sinusoid) of the hands' accelerations, each "
        "joint's axis standardised, on the truth and on the Gaussian estimate (per hand).\n\n"
        + "\n".join(lines) + f"\n\nCPU time of each kernel's runs (process time, the scenes' learning included): {times}."
    )
    write_section("bench_temporal_kernel", body)


if __name__ == "__main__":
    main()
