"""Do the motion metrics' confidence intervals cover the truth, for a smoothed estimate?
(issue 14 item 1: "every metric has ... a confidence interval: propagate the estimator's
per-joint uncertainty into each metric").

    python bench/bench_kinematics_coverage.py                        # L0-L5, seeds 0-2, 150 frames
    python bench/bench_kinematics_coverage.py --levels L1 --seeds 0 --no-write
    python bench/bench_kinematics_coverage.py --poses-cache /tmp/kincov   # estimates kept for the next run
    python bench/bench_kinematics_coverage.py --method incremental --levels L1 L2 --seeds 0 1
    python bench/bench_kinematics_coverage.py --covariance-kind sampling   # batch's sampling covariances
    python bench/bench_kinematics_coverage.py --covariance-kind debiased   # the debiased estimate's metrics

For each level and seed it simulates one recording, estimates it with ``--method`` (batch by
default, or incremental: the per-frame estimates a live stream keeps) with
``compute_covariance`` on (``--covariance-kind``: batch's posterior, by default, its sampling
covariances, or "debiased": its smoothing bias and the debiased estimate's covariances, whose
metrics kinematics then computes; EstimatorConfig.covariance_kind), and computes the metrics of docs/kinematics.md over the whole
recording from the truth (values alone) and from the estimate with 95% intervals (``--resamples``
draws) in each of the ways the kinematics module can draw the noise:
- ``residual``: white noise of each joint's Savitzky-Golay residual (a file without covariances);
- ``marginal``: each frame drawn independently from the joint's marginal covariance (a file with
  covariances only);
- ``correlated``: the covariances and their correlation across frames (``Poses.lag_covariance``),
  where the estimator wrote it;
- ``correlated, lags 1-2``: the same with only the lags 1 and 2 of an estimate that has more
  (batch's sampling and debiased kinds write 1-4, posterior.KIND_LAGS): the chain of order 2 that
  files of those kinds got before;
and, from the correlated draws, the percentile interval [q_lo, q_hi] beside the basic bootstrap
interval [2 v - q_hi, 2 v - q_lo], taken on the scale of the metric's range, that the module reports
(docs/kinematics.md).
It prints, per metric, the share of points (wrist and fingertips of every hand, every level and
seed) whose truth lies inside the estimate's interval, and the intervals' median width against the
median error |estimate - truth|. Then each of the estimate's wrist figures that misses the issue's target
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

from handgraph.estimators.config import COVARIANCE_KINDS, EstimatorConfig  # noqa: E402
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
DRAWS = ("residual", "marginal", "correlated", "correlated, lags 1-2")
# The metrics whose signed error the bench reports per level: a smoother's pull towards its
# motion prior lowers the derivatives' figures, not their noise.
BIAS_METRICS = ("path_length", "peak_speed", "rms_acceleration", "rms_jerk")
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


def level_poses(
    level: str, frames: int, seed: int, cache: Path | None, method: str = "batch", kind: str = "posterior"
) -> tuple[Poses, Poses]:
    """(truth, ``method``'s estimate with its covariances of ``kind``) of one simulated
    recording; read from ``cache`` when it holds them, else computed (and written there)."""
    name = f"{level}_seed{seed}_frames{frames}_{method}" + ("" if kind == "posterior" else f"_{kind}")
    path = cache / f"{name}_covariance.pkl" if cache else None
    if path is not None and path.exists():
        with path.open("rb") as file:
            return pickle.load(file)
    seq = simulate_operating_room(level, frames, seed=seed)
    truth = seq.truth_poses()
    estimated = estimate(seq.rig, seq.detections, method=method, config=EstimatorConfig(compute_covariance=True, covariance_kind=kind))
    if level in CREW_LEVELS:
        estimated = on_true_hands(estimated, truth)
    print(f"  {level} seed {seed} estimated", file=sys.stderr)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as file:
            pickle.dump((truth, estimated), file)
    return truth, estimated


def with_draws(estimated: Poses, draws: str) -> Poses | None:
    """``estimated`` with only the uncertainty ``draws`` reads; None where it has none to read."""
    lags = estimated.lag_covariance
    if draws.startswith("correlated") and (lags is None or (draws != "correlated" and lags.shape[3] <= 2)):
        return None
    covariance, lag_covariance = {
        "residual": (None, None), "marginal": (estimated.covariance, None), "correlated": (estimated.covariance, lags),
        "correlated, lags 1-2": (estimated.covariance, None if lags is None else lags[:, :, :, :2]),
    }[draws]  # fmt: skip
    return dataclasses.replace(estimated, covariance=covariance, lag_covariance=lag_covariance)


def error_against_posterior(truth: Poses, estimated: Poses) -> tuple[float, float, float, float]:
    """How the estimate's actual error e = estimate - truth compares with what its posterior says:
    (mean e^T S^-1 e / 3, 1 where the marginals S fit), and the rms of e, of its first and of its
    second differences over frames, each over the rms the covariances and lag covariances give
    it (1 where they fit)."""
    joints = estimated.joints if estimated.smoothing_bias is None else estimated.joints - estimated.smoothing_bias  # what S describes
    e, S, lags = joints - truth.joints, estimated.covariance, estimated.lag_covariance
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
    parser.add_argument("--method", choices=["batch", "incremental"], default="batch", help="the estimator whose intervals are scored")
    parser.add_argument("--covariance-kind", choices=COVARIANCE_KINDS, default="posterior", help="which covariances the estimator computes (batch only: sampling, debiased)")
    parser.add_argument("--resamples", type=int, default=100)
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--poses-cache", type=Path, default=None, help="folder that keeps each recording's truth and estimate between runs")
    args = parser.parse_args()
    values_only, with_intervals = KinematicsConfig(resamples=0), KinematicsConfig(resamples=args.resamples)
    covered = {draws: {metric: [] for metric in METRICS} for draws in (*DRAWS, PERCENTILE)}
    widths = {draws: {metric: [] for metric in METRICS} for draws in DRAWS}
    errors = {metric: [] for metric in METRICS}
    signed = {}  # (level, metric): the estimate's relative errors (v - t) / |t|, the smoother's bias shows in their sign
    misses = []  # target misses of the estimate's wrist figures, with each way's interval
    calibration = []
    for level in args.levels:
        for seed in args.seeds:
            truth, estimated = level_poses(level, args.frames, seed, args.poses_cache, args.method, args.covariance_kind)
            true_values = whole_recording(truth, values_only)
            if estimated.lag_covariance is not None:
                calibration.append((f"{level} seed {seed}", *error_against_posterior(truth, estimated)))
            for draws in DRAWS:
                poses = with_draws(estimated, draws)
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
                        if metric in BIAS_METRICS and t != 0:
                            signed.setdefault((level, metric), []).append((value - t) / abs(t))
                    if key[2] == "wrist" and key[1] != "both" and met(metric, value, t, frame_s=float(np.median(np.diff(truth.times)))) is False:
                        hand = key[1] if key[0] is None else f"p{key[0]} {key[1]}"
                        if draws == "residual":
                            misses.append({"where": f"{level} seed {seed} {hand}", "metric": metric, "truth": t, "estimate": value})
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
        f"| recording, hand | metric (wrist) | truth | {args.method} | " + " | ".join(f"{d} interval" for d in DRAWS if d in present) + " |",
        "|---|---|---:|---:|" + "---|" * len([d for d in DRAWS if d in present]),
    ]
    for m in misses:
        cells = " | ".join(
            f"[{m[d][0]:.4g}, {m[d][1]:.4g}]" + (" covers" if m[d][0] <= m["truth"] <= m[d][1] else "") if d in m else "n/a"
            for d in DRAWS
            if d in present
        )
        miss_lines.append(f"| {m['where']} | {m['metric']} | {m['truth']:.4g} | {m['estimate']:.4g} | {cells} |")
    bias_lines = [
        "| level | " + " | ".join(f"{m}: median, share above" for m in BIAS_METRICS) + " |",
        "|---|" + "---:|" * len(BIAS_METRICS),
        *(
            f"| {level} | "
            + " | ".join(
                f"{np.median(signed[level, m]):+.1%}, {np.mean(np.array(signed[level, m]) > 0):.0%}" if (level, m) in signed else "n/a"
                for m in BIAS_METRICS
            )
            + " |"
            for level in args.levels
        ),
    ]
    calibration_lines = [
        "| recording | e^T S^-1 e / 3 | rms error / the covariances' | of first differences | of second differences |",
        "|---|---:|---:|---:|---:|",
        *(f"| {where} | {m:.2f} | {r0:.2f} | {r1:.2f} | {r2:.2f} |" for where, m, r0, r1, r2 in calibration),
    ]
    method = args.method
    heading = [] if method == "batch" else [method]
    heading += [] if args.covariance_kind == "posterior" else [f"{args.covariance_kind} covariances"]
    body = "\n".join(
        [
            "## Motion metrics: do the intervals cover the truth?" + (f" ({', '.join(heading)})" if heading else ""),
            "",
            f"Command: `{command_line()}` ({machine()}). Levels {' '.join(args.levels)}, seeds "
            f"{' '.join(map(str, args.seeds))}, {args.frames} frames each; {method} with compute_covariance ({args.covariance_kind}); 95% intervals from "
            f"{args.resamples} draws; every point (wrist, fingertips, thumb-index, flexion joints) of every hand over the "
            "whole recording (bench/bench_kinematics_coverage.py's docstring says how the noise is drawn each way). "
            f"'covers': the share of points whose truth lies in {method}'s interval (nominal 95%); widths and errors in the "
            "metric's unit (docs/kinematics.md).",
            "",
            *lines,
            "",
            f"{method.capitalize()}'s wrist figures that miss the issue's targets ({', '.join(TARGETS)}; idle time read to one frame), "
            f"{len(misses)} here, with their intervals:",
            "",
            *(miss_lines if misses else ["none"]),
            "",
            f"{method.capitalize()}'s actual error e = {method} - truth (every valid joint of every frame) against what its covariances and lag "
            "covariances say of it: the mean Mahalanobis square per dimension, and the rms of e, of its first differences "
            "(frame to frame) and of its second differences over the rms the moments give each (1 where they fit):",
            "",
            *calibration_lines,
            "",
            f"The estimate's own bias, which no draw holds: per level, the median of {method}'s relative error (v - t) / |t| over "
            "the points (every seed) and the share of points where it lies above the truth:",
            "",
            *bias_lines,
        ]
    )
    print(body)
    if not args.no_write:
        write_section("_".join(["bench_kinematics_coverage", *(h.split()[0] for h in heading)]), body)


if __name__ == "__main__":
    main()
