"""What the confidence intervals' noise draws cost when they follow the lag covariances (a Gaussian
Markov chain of order 2, estimators/kinematics/uncertainty.py) against white draws of the same
marginals, side by side in one process (docs/benchmarks.md, "Motion metrics: noise draws
correlated in time").

    python bench/correlated_draws.py                 # ~1 minute on 2 cores
    python bench/correlated_draws.py --frames 300 --resamples 30
    python bench/correlated_draws.py --rule-seeds 40      # and the two interval rules' coverage

The scene: two hands doing minimum-jerk reaches, every joint measured with 2 mm white noise and
smoothed by the dense constant-velocity smoother of the tests (kinematic_scenes.smoothed), which
gives the marginal and lag covariances. Timed: noise_draws alone (best of --repeat), then the
whole kinematics() (the metrics of the estimate and of every draw), the best of two each. Then the
smoother's bias behind the coverage test's choice of q: the wrist metrics of the test's
noiseless reaches smoothed, minus the truth's, for q around the test's, beside the half-width
of one seed's correlated 95% interval (100 draws). With --rule-seeds N, last, the coverage of
the coverage test's scene (N seeds, 60 correlated draws each) by the basic bootstrap interval the
module uses, [2 v - q_hi, 2 v - q_lo], and by the percentile interval [q_lo, q_hi] (the draws'
own quantiles, the posterior's credible interval), both from the same draws.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "estimators" / "kinematics"))
from kinematic_scenes import hand_poses, reaches, smoothed  # noqa: E402
from test_correlated_draws import COVERED, Q, SIGMA, wrist_path, wrist_row  # noqa: E402

from handgraph.estimators.kinematics import KinematicsConfig, kinematics  # noqa: E402
from handgraph.estimators.kinematics.trajectory import on_grid, poses_on_grid  # noqa: E402
from handgraph.estimators.kinematics.uncertainty import noise_draws  # noqa: E402


def scene(frames: int):
    """Two smoothed hands over ``frames`` frames, with their covariances and lag covariances."""
    path = reaches(int(np.ceil(frames / 39)) + 1, 30.0, rest_s=0.3)[:frames]
    wrists = np.stack([path, path[::-1] + [0.0, 0.3, 0.0]], axis=1)  # [T, 2, 3]
    return smoothed(hand_poses(wrists), SIGMA, Q, seed=1)


def best_of(repeat: int, work) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=900)
    parser.add_argument("--resamples", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--rule-seeds", type=int, default=0, help="seeds of the interval rules' coverage (0: not measured)")
    args = parser.parse_args()
    poses = scene(args.frames)
    config = KinematicsConfig(resamples=args.resamples)
    on = poses_on_grid(poses, config)
    covariance, lags = on_grid(poses.covariance, on.grid, np.nan), on_grid(poses.lag_covariance, on.grid, np.nan)
    print(f"{args.frames} frames, {len(poses.hands)} hands, {args.resamples} draws")
    timed = {}
    for kind, lag in (("white", None), ("correlated", lags)):
        timed[kind] = best_of(args.repeat, lambda: noise_draws(on.joints, on.measured, covariance, on.grid.dt, config, lag))
    print(f"noise_draws: white {timed['white']:.3f} s, correlated {timed['correlated']:.3f} s, "
          f"ratio {timed['correlated'] / timed['white']:.1f}")  # fmt: skip
    whole = {"white": [], "correlated": []}
    lag_covariance = poses.lag_covariance
    for _ in range(2):  # alternating, the best of two each: the machine is shared
        for kind in whole:
            poses.lag_covariance = None if kind == "white" else lag_covariance
            start = time.perf_counter()
            kinematics(poses, config)
            whole[kind].append(time.perf_counter() - start)
    whole = {kind: min(times) for kind, times in whole.items()}
    print(f"kinematics(): white {whole['white']:.2f} s, correlated {whole['correlated']:.2f} s, "
          f"ratio {whole['correlated'] / whole['white']:.3f}")  # fmt: skip

    truth = hand_poses(wrist_path())
    true = kinematics(truth, KinematicsConfig(resamples=0))
    for q in (Q / 4, Q, 4 * Q):
        bias = kinematics(smoothed(truth, SIGMA, q, seed=None), KinematicsConfig(resamples=0))
        noisy = kinematics(smoothed(truth, SIGMA, q, seed=2000), KinematicsConfig(resamples=100))
        shifts = ", ".join(
            f"{m} {wrist_row(bias, m).value - wrist_row(true, m).value:+.5f} "
            f"(interval half-width {(wrist_row(noisy, m).ci_high - wrist_row(noisy, m).ci_low) / 2:.5f})"
            for m in COVERED
        )
        print(f"smoother's bias, q = {q:g} m^2: {shifts}")
    if args.rule_seeds:
        print(interval_rules(truth, true, args.rule_seeds))


def interval_rules(truth, true, seeds: int) -> str:
    """The share of ``seeds`` smoothed estimates of ``truth`` whose 95% interval holds the truth's
    value, by the basic bootstrap interval and by the percentile interval of the same draws."""
    metrics = (*COVERED, "rms_acceleration", "peak_speed", "ldlj", "sparc")
    hits = {"basic": dict.fromkeys(metrics, 0), "percentile": dict.fromkeys(metrics, 0)}
    for seed in range(seeds):
        result = kinematics(smoothed(truth, SIGMA, Q, seed=2000 + seed), KinematicsConfig(resamples=60, seed=seed))
        for m in metrics:
            row, value = wrist_row(result, m), wrist_row(true, m).value
            hits["basic"][m] += row.ci_low <= value <= row.ci_high
            # The draws' quantiles, recovered from the basic interval's reflection about the value.
            hits["percentile"][m] += 2 * row.value - row.ci_high <= value <= 2 * row.value - row.ci_low
    return "\n".join(
        f"coverage by the {rule} interval over {seeds} seeds: " + ", ".join(f"{m} {n / seeds:.2f}" for m, n in shares.items())
        for rule, shares in hits.items()
    )


if __name__ == "__main__":
    main()
