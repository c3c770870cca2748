"""Do the motion metrics' confidence intervals cover the truth, for a smoothed estimate?
(issue 14 item 1: "every metric has ... a confidence interval: propagate the estimator's
per-joint uncertainty into each metric").

    python bench/bench_kinematics_coverage.py                        # L0-L5, seeds 0-2, 150 frames
    python bench/bench_kinematics_coverage.py --levels L1 --seeds 0 --no-write
    python bench/bench_kinematics_coverage.py --poses-cache /tmp/kincov   # estimates kept for the next run

For each level and seed it simulates one recording, estimates it with batch with
``compute_covariance`` on, and computes the metrics of docs/kinematics.md over the whole
recording from the truth (values alone) and from batch with 95% intervals (``--resamples``
draws) in each of the ways the kinematics module can draw the noise:
- ``residual``: white noise of each joint's Savitzky-Golay residual (a file without covariances);
- ``marginal``: each frame drawn independently from the joint's marginal covariance (a file with
  covariances only);
- ``correlated``: the covariances and their correlation across frames (``Poses.lag_covariance``),
  where the estimator wrote it;
and, from the correlated draws, the percentile interval [q_lo, q_hi] beside the basic bootstrap
interval [2 v - q_hi, 2 v - q_lo], taken on the scale of the metric's range, that the module reports
(docs/kinematics.md).
It prints, per metric, the share of points (wrist and fingertips of every hand, every level and
seed) whose truth lies inside batch's interval, and the intervals' median width against the
median error |batch - truth|. Then each of batch's wrist figures that misses the issue's target
(bench/bench_kinematics.py's targets), with its intervals: whether the interval says how far
the figure may be off. On L3-L5 each estimated track is scored as the true hand it is
matched to in most frames (bench_kinematics.on_true_hands), its uncertainty with it; where two
tracks share a true hand, the lag entries at the frame where one follows the other still refer
to the first track's frame.
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from bench_kinematics import TARGETS, met, on_true_hands  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.kinematics import KinematicsConfig  # noqa: E402
from handgraph.estimators.kinematics.tables import metric_draws, row_ranges  # noqa: E402
from handgraph.estimators.kinematics.uncertainty import confidence_intervals, draw_quantiles  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.simulation import CREW_LEVELS, simulate_operating_room  # noqa: E402
from handgraph.estimators.types import Poses  # noqa: E402

METRICS = (
    "path_length", "mean_speed", "peak_speed", "rms_acceleration", "rms_jerk", "ldlj", "sparc", "economy_of_motion",
    "idle_time", "movement_count", "working_volume_hull", "depth_range", "grip_aperture_mean", "flexion_mean",
)  # fmt: skip
DRAWS = ("residual", "marginal", "correlated")
# The percentile interval of the correlated draws, [q_lo, q_hi], beside the module's basic one.
PERCENTILE = "correlated, percentile"


def whole_recording(poses: Poses, config: KinematicsConfig) -> dict[tuple, tuple[float, float, float, float, float]]:
    """{(person, hand, point, metric): (value, ci_low, ci_high, q_lo, q_hi)} over the whole
    recording (window 0): the interval kinematics() reports and the draws' quantiles (NaN
    without draws)."""
    found = metric_draws(poses, config)
    intervals = confidence_intervals(found.estimate, found.samples, config.confidence, row_ranges(found.estimate, found.spans))
    quantiles = draw_quantiles(found.estimate, found.samples, config.confidence)
    return {
        (person, hand, point, metric): (value, *intervals[key], *quantiles.get(key, (np.nan, np.nan)))
        for key, value in found.estimate.items()
        for person, hand, point, w, metric in [key]
        if w == 0 and metric in METRICS
    }


def level_poses(level: str, frames: int, seed: int, cache: Path | None) -> tuple[Poses, Poses]:
    """(truth, batch with its covariances) of one simulated recording; read from ``cache`` when
    it holds them, else computed (and written there)."""
    path = cache / f"{level}_seed{seed}_frames{frames}_covariance.pkl" if cache else None
    if path is not None and path.exists():
        with path.open("rb") as file:
            return pickle.load(file)
    seq = simulate_operating_room(level, frames, seed=seed)
    truth = seq.truth_poses()
    batch = estimate(seq.rig, seq.detections, method="batch", config=dataclasses.replace(EstimatorConfig(), compute_covariance=True))
    if level in CREW_LEVELS:
        batch = on_true_hands(batch, truth)
    print(f"  {level} seed {seed} estimated", file=sys.stderr)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as file:
            pickle.dump((truth, batch), file)
    return truth, batch


def with_draws(batch: Poses, draws: str) -> Poses | None:
    """``batch`` with only the uncertainty ``draws`` reads; None where it has none to read."""
    if draws == "correlated" and batch.lag_covariance is None:
        return None
    covariance, lag_covariance = {
        "residual": (None, None), "marginal": (batch.covariance, None), "correlated": (batch.covariance, batch.lag_covariance),
    }[draws]  # fmt: skip
    return dataclasses.replace(batch, covariance=covariance, lag_covariance=lag_covariance)


def error_against_posterior(truth: Poses, batch: Poses) -> tuple[float, float, float, float]:
    """How batch's actual error e = batch - truth compares with what its posterior says:
    (mean e^T S^-1 e / 3, 1 where the marginals S fit), and the rms of e, of its first and of its
    second differences over frames, each over the rms the covariances and lag covariances give
    it (1 where they fit)."""
    e, S, lags = batch.joints - truth.joints, batch.covariance, batch.lag_covariance
    lag1, lag2 = lags[..., 0, :, :], lags[..., 1, :, :]

    def trace(m):
        return np.trace(m, axis1=-2, axis2=-1)

    ok = np.all(np.isfinite(e), axis=-1) & np.all(np.isfinite(S), axis=(-2, -1))
    mahalanobis = float(np.mean(np.einsum("ni,nij,nj->n", e[ok], np.linalg.pinv(S[ok]), e[ok]))) / 3
    ratios = []
    for difference, predicted in (
        (e, trace(S)),
        (e[1:] - e[:-1], trace(S[1:]) + trace(S[:-1]) - 2 * trace(lag1[1:])),
        (e[2:] - 2 * e[1:-1] + e[:-2], trace(S[2:]) + 4 * trace(S[1:-1]) + trace(S[:-2]) - 4 * trace(lag1[2:]) - 4 * trace(lag1[1:-1]) + 2 * trace(lag2[2:])),
    ):  # fmt: skip
        usable = np.all(np.isfinite(difference), axis=-1) & np.isfinite(predicted)
        ratios.append(float(np.sqrt(np.mean(np.sum(difference[usable] ** 2, axis=-1)) / np.mean(predicted[usable]))))
    return (mahalanobis, *ratios)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=["L0", "L1", "L2", *CREW_LEVELS])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--resamples", type=int, default=100)
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--poses-cache", type=Path, default=None, help="folder that keeps each recording's truth and estimate between runs")
    args = parser.parse_args()
    values_only, with_intervals = KinematicsConfig(resamples=0), KinematicsConfig(resamples=args.resamples)
    covered = {draws: {metric: [] for metric in METRICS} for draws in (*DRAWS, PERCENTILE)}
    widths = {draws: {metric: [] for metric in METRICS} for draws in DRAWS}
    errors = {metric: [] for metric in METRICS}
    misses = []  # target misses of batch's wrist figures, with each way's interval
    calibration = []
    for level in args.levels:
        for seed in args.seeds:
            truth, batch = level_poses(level, args.frames, seed, args.poses_cache)
            true_values = whole_recording(truth, values_only)
            if batch.lag_covariance is not None:
                calibration.append((f"{level} seed {seed}", *error_against_posterior(truth, batch)))
            for draws in DRAWS:
                poses = with_draws(batch, draws)
                if poses is None:
                    continue
                for key, (value, low, high, q_low, q_high) in whole_recording(poses, with_intervals).items():
                    t = true_values.get(key, (np.nan,))[0]
                    if not (np.isfinite(t) and np.isfinite(value) and np.isfinite(low) and np.isfinite(high)):
                        continue
                    metric = key[3]
                    covered[draws][metric].append(low <= t <= high)
                    widths[draws][metric].append(high - low)
                    if draws == "correlated":
                        covered[PERCENTILE][metric].append(q_low <= t <= q_high)
                    if draws == "residual":
                        errors[metric].append(abs(value - t))
                    if key[2] == "wrist" and key[1] != "both" and met(metric, value, t, frame_s=float(np.median(np.diff(truth.times)))) is False:
                        hand = key[1] if key[0] is None else f"p{key[0]} {key[1]}"
                        if draws == "residual":
                            misses.append({"where": f"{level} seed {seed} {hand}", "metric": metric, "truth": t, "batch": value})
                        interval = next(m for m in misses if m["where"] == f"{level} seed {seed} {hand}" and m["metric"] == metric)
                        interval[draws] = (low, high)
            print(f"  {level} seed {seed} scored", file=sys.stderr)
    present = [draws for draws in (*DRAWS, PERCENTILE) if any(covered[draws][m] for m in METRICS)]
    lines = [
        "| metric | points | " + " | ".join(f"{d}: covers" for d in present) + " | median error | "
        + " | ".join(f"{d}: median width" for d in present if d != PERCENTILE) + " |",
        "|---|---:|" + "---:|" * (2 * len(present)),
    ]  # fmt: skip
    for metric in METRICS:
        if not errors[metric]:
            continue
        cover = " | ".join(f"{np.mean(covered[d][metric]):.0%}" for d in present)
        width = " | ".join(f"{np.median(widths[d][metric]):.3g}" for d in present if d != PERCENTILE)
        lines.append(f"| {metric} | {len(errors[metric])} | {cover} | {np.median(errors[metric]):.3g} | {width} |")
    miss_lines = [
        "| recording, hand | metric (wrist) | truth | batch | " + " | ".join(f"{d} interval" for d in DRAWS if d in present) + " |",
        "|---|---|---:|---:|" + "---|" * len([d for d in DRAWS if d in present]),
    ]
    for m in misses:
        cells = " | ".join(
            f"[{m[d][0]:.4g}, {m[d][1]:.4g}]" + (" covers" if m[d][0] <= m["truth"] <= m[d][1] else "") if d in m else "n/a"
            for d in DRAWS
            if d in present
        )
        miss_lines.append(f"| {m['where']} | {m['metric']} | {m['truth']:.4g} | {m['batch']:.4g} | {cells} |")
    calibration_lines = [
        "| recording | e^T S^-1 e / 3 | rms error / posterior's | of first differences | of second differences |",
        "|---|---:|---:|---:|---:|",
        *(f"| {where} | {m:.2f} | {r0:.2f} | {r1:.2f} | {r2:.2f} |" for where, m, r0, r1, r2 in calibration),
    ]
    body = "\n".join(
        [
            "## Motion metrics: do the intervals cover the truth?",
            "",
            f"Command: `{command_line()}` ({machine()}). Levels {' '.join(args.levels)}, seeds "
            f"{' '.join(map(str, args.seeds))}, {args.frames} frames each; batch with compute_covariance; 95% intervals from "
            f"{args.resamples} draws; every point (wrist, fingertips, thumb-index, flexion joints) of every hand over the "
            "whole recording (bench/bench_kinematics_coverage.py's docstring says how the noise is drawn each way). "
            "'covers': the share of points whose truth lies in batch's interval (nominal 95%); widths and errors in the "
            "metric's unit (docs/kinematics.md).",
            "",
            *lines,
            "",
            f"Batch's wrist figures that miss the issue's targets ({', '.join(TARGETS)}; idle time read to one frame), "
            f"{len(misses)} here, with their intervals:",
            "",
            *(miss_lines if misses else ["none"]),
            "",
            "Batch's actual error e = batch - truth (every valid joint of every frame) against what its covariances and lag "
            "covariances say of it: the mean Mahalanobis square per dimension, and the rms of e, of its first differences "
            "(frame to frame) and of its second differences over the rms the moments give each (1 where they fit):",
            "",
            *calibration_lines,
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bench_kinematics_coverage", body)


if __name__ == "__main__":
    main()
