"""Batch's smoothing bias on the real recording (caliscope-4cam: 4 webcams, MediaPipe Holistic
detections): how large is the pull that covariance_kind "debiased" estimates, and how much does
removing it move the motion metrics?

    OPENBLAS_NUM_THREADS=1 python bench/bench_real_smoothing_bias.py [--data DIR] [--resamples 50] [--no-write]

The recording has no 3D truth, so this bench cannot say which estimate is nearer it (the
simulator's bench, bench_kinematics_coverage.py --covariance-kind debiased, does); it says
whether the real recording's bias is of the simulator's size. It estimates the recording with
batch twice, with its sampling covariances and with the debiased kind (the same joints), and
prints the smoothing bias |b| per valid joint (mm, and over the sampling covariances' rms
sqrt(tr), the noise it is set against; on the simulated levels L1, 300 frames: median 0.20,
docs/benchmarks.md "Batch's sampling and debiased covariances: their cost"), then each wrist's
whole-recording metrics from batch's estimate and from the debiased one, with their 95%
intervals.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.io import read_caliscope_holistic, read_rig  # noqa: E402
from handgraph.estimators.kinematics import KinematicsConfig, kinematics  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402

CALISCOPE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "caliscope-4cam"
METRICS = ("path_length", "peak_speed", "rms_acceleration", "rms_jerk", "ldlj", "sparc")


def wrist_rows(poses, resamples: int) -> dict[tuple[str, str], object]:
    """{(hand, metric): the whole recording's row} of each wrist."""
    rows = kinematics(poses, KinematicsConfig(resamples=resamples)).rows
    start, end = min(r.window_start_s for r in rows), max(r.window_end_s for r in rows)
    return {
        (r.hand, r.metric): r
        for r in rows
        if r.point == "wrist" and r.metric in METRICS and r.window_start_s == start and r.window_end_s == end
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=CALISCOPE, help="the caliscope-4cam folder")
    parser.add_argument("--resamples", type=int, default=50)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    rig = read_rig(args.data / "calibration.toml")
    detections = read_caliscope_holistic(args.data / "detections_holistic.csv", rig.names)
    sampling, debiased = (
        estimate(rig, detections, method="batch", config=EstimatorConfig(compute_covariance=True, covariance_kind=kind))
        for kind in ("sampling", "debiased")
    )  # fmt: skip
    valid = debiased.valid
    pull = np.linalg.norm(debiased.smoothing_bias, axis=-1)[valid]
    noise = np.sqrt(np.trace(sampling.covariance, axis1=-2, axis2=-1))[valid]
    moved = float(np.nanmax(np.abs(debiased.joints - sampling.joints)))
    batch_rows, debiased_rows = wrist_rows(sampling, args.resamples), wrist_rows(debiased, args.resamples)
    lines = [
        "| wrist | metric | batch [95% interval] | debiased [95% interval] | debiased / batch |",
        "|---|---|---:|---:|---:|",
    ]
    for (hand, metric), row in sorted(batch_rows.items()):
        other = debiased_rows.get((hand, metric))
        if other is None:
            continue
        lines.append(
            f"| {hand} | {metric} | {row.value:.4g} [{row.ci_low:.4g}, {row.ci_high:.4g}] | "
            f"{other.value:.4g} [{other.ci_low:.4g}, {other.ci_high:.4g}] | {other.value / row.value:.3f} |"
        )
    body = "\n".join([
        "## Batch's smoothing bias on the real recording",
        "",
        f"Command: `{command_line()}` ({machine()}). caliscope-4cam, {len(detections)} frames, {len(debiased.hands)} hand slots; batch "
        f"with its sampling covariances and with covariance_kind \"debiased\" (the same joints: largest difference {moved:.1e} m); "
        f"{args.resamples} draws per interval.",
        "",
        f"The smoothing bias |b| over {int(valid.sum())} valid joints: median {1e3 * np.median(pull):.2f} mm, 95th percentile "
        f"{1e3 * np.percentile(pull, 95):.2f} mm, largest {1e3 * pull.max():.2f} mm; over the sampling covariances' rms "
        f"sqrt(tr): median {np.median(pull / noise):.2f}, 95th percentile {np.percentile(pull / noise, 95):.2f}.",
        "",
        "Each wrist's whole-recording metrics (docs/kinematics.md), from batch's estimate with its sampling covariances' "
        "intervals and from the debiased estimate (joints - smoothing_bias) with its own:",
        "",
        *lines,
    ])  # fmt: skip
    print(body)
    if not args.no_write:
        write_section("bench_real_smoothing_bias", body)


if __name__ == "__main__":
    main()
