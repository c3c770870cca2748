"""Can batch's smoothing bias be estimated and removed from the derivative metrics? (issue 14
item 1: the intervals of RMS acceleration, RMS jerk and LDLJ miss the truth because batch's
estimate is smoother than the truth, a bias no noise draw holds.)

    python bench/bench_smoothing_bias.py                          # L1 L2 L4, seeds 0 1, 150 frames
    python bench/bench_smoothing_bias.py --levels L1 --seeds 0 --draws 0 --no-write

In the linearised model of a window, x_hat = H^-1 (G x + noise) with H the window's Gauss-Newton
information at the solution and G the projections' share (posterior.py), so E[x_hat] - x =
-H^-1 Q x, Q = H - G the priors' information. For each recording the bench solves batch's
window itself (batch.solve_window; one window: --frames at most batch_window) and, from the
system at the solution (batch.window_system), estimates that bias in two ways:
- ``temporal``: b = -H^-1 Q_t x_hat, Q_t the temporal factors' information (linear factors:
  their residual is Q_t's rows times x);
- ``all priors``: b = -H^-1 J^T r(x_hat), r the whitened residuals of every factor but the
  projections (temporal, bone and palm ranges, fallback priors, joint limits) and J their
  Jacobian: the same for the temporal factors, and for the bone ranges, which pull towards a
  length rather than towards 0, the linearisation about the solution (H - G = J^T J);
and the debiased estimate x_tilde = x_hat - b (one banded solve each). On L0-L2, where the solved
hand slots are the truth's, also ``oracle, temporal``: x_hat - b with b = -H^-1 Q_t x from the
truth x, the bias the linear model gives batch, which the plug-in can at best reach. And
``debiased twice, temporal``: x_hat - b - A b with A = H^-1 Q_t, since x_tilde's own bias is
-A^2 x (a second step of the same correction; its noise (I + A + A^2) times batch's). It compares x_hat and
each x_tilde with the truth: per point (wrist, fingertips) the whole recording's path length,
peak speed, RMS acceleration and jerk, LDLJ and SPARC (the kinematics module's, values only),
and per joint the rms error and the rms of the error's second differences over frames (how
much noise the less smooth estimate lets through).

With ``--draws`` N > 0 it also scores 95% basic intervals [2 m - q_hi, 2 m - q_lo] (q the
2.5% / 97.5% quantiles of the metric over N noise draws) centred on each estimate: x_hat's noise
H^-1 G^(1/2) z (z standard normal per joint, G's 3x3 blocks; the sampling covariances
H^-1 G H^-1) and x_tilde's (I + H^-1 Q) H^-1 G^(1/2) z, x_tilde being linear in x_hat.

On L3-L5 the detections are associated first (as estimate() does) and each estimated track is
scored as the true hand it is matched to in most frames (bench_kinematics.on_true_hands).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import gtsam
import numpy as np
from scipy import linalg

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from bench_kinematics import on_true_hands  # noqa: E402
from bench_kinematics_coverage import whole_recording  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.batch import BatchSmoother, solve_window, window_bounds, window_keys, window_system  # noqa: E402
from handgraph.estimators.bulk_lm import BandedSystem  # noqa: E402
from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.initialisation import initial_values  # noqa: E402
from handgraph.estimators.kinematics import KinematicsConfig  # noqa: E402
from handgraph.estimators.multiperson import assign_detections, config_for_hands, needs_association  # noqa: E402
from handgraph.estimators.prepare import prepare_recording  # noqa: E402
from handgraph.estimators.results import poses_from_solution  # noqa: E402
from handgraph.estimators.simulation import CREW_LEVELS, simulate_operating_room  # noqa: E402
from handgraph.estimators.types import Poses  # noqa: E402

METRICS = ("path_length", "peak_speed", "rms_acceleration", "rms_jerk", "ldlj", "sparc")
TEMPORAL, ALL_PRIORS, TWICE, ORACLE = "debiased, temporal", "debiased, all priors", "debiased twice, temporal", "oracle, temporal"
ESTIMATES = ("batch", TEMPORAL, ALL_PRIORS, TWICE, ORACLE)
VALUES_ONLY = KinematicsConfig(resamples=0)


@dataclasses.dataclass
class Window:
    """One recording's batch window solved, with its system at the solution, and the truth.

    poses: batch's estimate as estimate() reports it (its own hand slots; on the truth's
    through :meth:`with_offset`).
    present: [T, H] the solved (frame, hand) pairs; points [N, 3] their joints in key order."""

    poses: Poses
    present: np.ndarray
    points: np.ndarray
    system: BandedSystem  # loaded at the solution, banded
    factor: np.ndarray  # H's upper banded Cholesky factor
    crew: bool
    truth: Poses

    def _order(self) -> np.ndarray:
        """[3N] each key-order dimension's index in the band's order."""
        return (self.system.position[:, None] + np.arange(3)).ravel()

    def in_band(self, v: np.ndarray) -> np.ndarray:
        """[N, 3] (key order) -> [n] in the band's order, or [D, N, 3] -> [n, D]."""
        out = np.empty((self.system.n, *v.shape[:-2]))
        out[self._order()] = v.reshape(-1, 3 * len(self.points)).T.reshape(out.shape)
        return out

    def in_keys(self, u: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`in_band`: [n] -> [N, 3], [n, D] -> [D, N, 3]."""
        picked = u[self._order()]
        return picked.T.reshape(*u.shape[1:], len(self.points), 3)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """H^-1 rhs, rhs [n] or [n, D] in the band's order."""
        return linalg.cho_solve_banded((self.factor, False), rhs, check_finite=False)

    def with_offset(self, offset: np.ndarray) -> Poses:
        """batch's estimate with ``offset`` [N, 3] (key order) added to its solved joints."""
        joints = self.poses.joints.copy()
        joints[self.present] += offset.reshape(-1, *joints.shape[2:])
        poses = dataclasses.replace(self.poses, joints=joints)
        return on_true_hands(poses, self.truth) if self.crew else poses


def solved_window(level: str, frames: int, seed: int) -> Window:
    """Batch's window of one simulated recording."""
    seq = simulate_operating_room(level, frames, seed=seed)
    truth = seq.truth_poses()
    config, detections = EstimatorConfig(), seq.detections
    if config.temporal_kernel != "gaussian":
        raise SystemExit("the bench reads the system without the temporal reweighting: temporal_kernel must be 'gaussian'")
    if needs_association(detections, config):  # as estimate() does
        detections = assign_detections(seq.rig, detections, config)
        config = config_for_hands(config, len(detections.hands)).replace(association="auto")
    prepared = prepare_recording(seq.rig, detections, config)
    tri = prepared.triangulation
    init, filled = initial_values(tri.points, tri.valid, prepared.present, prepared.links, detections.hands, prepared.bone_lengths)
    ((a, b),) = window_bounds(len(detections), config.batch_window, config.batch_overlap)
    problem = BatchSmoother(seq.rig, config)._window(prepared, init, filled, a, b)
    joints, _, _ = solve_window(problem)
    points = joints[problem.present].reshape(-1, 3)
    solution = gtsam.Values()
    for key, point in zip(window_keys(problem), points):
        solution.insert(key, point)
    system = window_system(problem, solution)
    poses = poses_from_solution(
        seq.rig, prepared.observations.detections, prepared.gated_confidence, joints, prepared.present, prepared.links,
        tri.threshold_px, config.interpolate_frames, bidirectional=True, single_view=prepared.single_view,
    )  # fmt: skip
    factor = linalg.cholesky_banded(system.band, lower=False, check_finite=False)
    return Window(poses, problem.present, points, system, factor, level in CREW_LEVELS, truth)


def biases(window: Window) -> dict[str, np.ndarray]:
    """{estimate: the bias estimate b [N, 3] (key order) it subtracts from batch's}."""
    system = window.system
    x = window.in_band(window.points)
    temporal = window.solve(-(system.linear_information @ x))
    # system.b holds the priors' whitened residuals negated (GTSAM's b = -error), J their Jacobian.
    every_prior = window.solve(system.J.T @ system.b)
    # The second step's bias -(A + A^2) x_hat, A = H^-1 Q_t: x_tilde's own bias is -A^2 x.
    twice = temporal + window.solve(system.linear_information @ temporal)
    found = {"batch": np.zeros_like(window.points)}
    found.update({name: window.in_keys(bias) for name, bias in ((TEMPORAL, temporal), (ALL_PRIORS, every_prior), (TWICE, twice))})
    if not window.crew:  # the truth's hands are the solved slots: the linear model's own bias, -H^-1 Q_t x
        true_points = window.truth.joints[window.present].reshape(-1, 3)
        found[ORACLE] = window.in_keys(window.solve(-(system.linear_information @ window.in_band(true_points))))
    return found


def noise_draws(window: Window, count: int, seed: int) -> dict[str, np.ndarray]:
    """{estimate: its noise [count, N, 3] (key order)}: batch's H^-1 G^(1/2) z and each debiased
    estimate's (I + H^-1 Q) times it, Q its bias's information (Q_t, or J^T J; twice:
    I + A + A^2, A = H^-1 Q_t)."""
    system = window.system
    values, vectors = np.linalg.eigh(system.G)  # [N, 3], [N, 3, 3]: G's blocks are positive semidefinite
    root = np.einsum("nij,nj,nkj->nik", vectors, np.sqrt(np.clip(values, 0, None)), vectors)
    z = np.random.default_rng(seed).standard_normal((count, len(window.points), 3))
    batch = window.solve(window.in_band(np.einsum("nij,dnj->dni", root, z)))  # [n, count]
    draws = {"batch": batch}
    for name, Q in ((TEMPORAL, system.linear_information), (ALL_PRIORS, (system.J.T @ system.J).tocsr())):
        draws[name] = batch + window.solve(Q @ batch)
    once = draws[TEMPORAL] - batch  # A n
    draws[TWICE] = draws[TEMPORAL] + window.solve(system.linear_information @ once)  # (I + A + A^2) n
    draws = {name: window.in_keys(d) for name, d in draws.items()}
    draws[ORACLE] = draws["batch"]  # x_hat - b(x): b(x) is no draw's
    return draws


def joint_errors(estimate: Poses, truth: Poses) -> tuple[np.ndarray, np.ndarray]:
    """Squared errors (m^2) of every valid joint [K] and of the error's second differences over
    frames [K']."""
    e = estimate.joints - truth.joints
    second = e[2:] - 2 * e[1:-1] + e[:-2]
    squares = [np.sum(d**2, axis=-1) for d in (e, second)]
    return tuple(s[np.isfinite(s)] for s in squares)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", choices=[f"L{i}" for i in range(6)], default=["L1", "L2", "L4"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--frames", type=int, default=150, help="at most batch_window (one window per recording)")
    parser.add_argument("--draws", type=int, default=50, help="noise draws per interval (0: no intervals)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    if not 3 <= args.frames <= EstimatorConfig().batch_window:
        parser.error(f"--frames must be within [3, {EstimatorConfig().batch_window}] (batch_window: one window per recording), got {args.frames}")
    if args.draws == 1 or args.draws < 0:
        parser.error(f"--draws must be 0 (no intervals) or at least 2, got {args.draws}")
    signed = {name: {} for name in ESTIMATES}  # estimate -> (level, metric) -> [(v - t) / |t|]
    absolute = {name: {m: [] for m in METRICS} for name in ESTIMATES}
    covered = {name: {} for name in ESTIMATES}  # estimate -> (level, metric) -> [truth inside the interval]
    squares = {name: {} for name in ESTIMATES}  # estimate -> level -> ([e^2], [second difference^2])
    for level in args.levels:
        for seed in args.seeds:
            window = solved_window(level, args.frames, seed)
            truth = window.truth
            true_values = whole_recording(truth, VALUES_ONLY)
            draws = noise_draws(window, args.draws, seed) if args.draws else {}
            for name, bias in biases(window).items():  # the oracle on L0-L2 only
                estimate = window.with_offset(-bias)
                for store, new in zip(squares[name].setdefault(level, ([], [])), joint_errors(estimate, truth)):
                    store.append(new)
                values = whole_recording(estimate, VALUES_ONLY)
                drawn = [whole_recording(window.with_offset(noise - bias), VALUES_ONLY) for noise in draws.get(name, [])]
                for key, (value, _, _) in values.items():
                    t = true_values.get(key, (np.nan,))[0]
                    if key[3] not in METRICS or not (np.isfinite(t) and np.isfinite(value)):
                        continue
                    absolute[name][key[3]].append(abs(value - t))
                    if t != 0:
                        signed[name].setdefault((level, key[3]), []).append((value - t) / abs(t))
                    samples = np.array([d.get(key, (np.nan,))[0] for d in drawn])
                    if drawn and np.all(np.isfinite(samples)):
                        low, high = np.quantile(samples, [0.025, 0.975])
                        covered[name].setdefault((level, key[3]), []).append(2 * value - high <= t <= 2 * value - low)
            print(f"  {level} seed {seed} done", file=sys.stderr)

    def pooled(name, metric):
        return np.concatenate([v for (_, m), v in signed[name].items() if m == metric] + [np.zeros(0)])

    def median_share(values):
        return f"{np.median(values):+.2%}, {np.mean(values > 0):.0%}" if len(values) else "n/a"

    def share(name, metric, levels):
        flags = [f for level in levels for f in covered[name].get((level, metric), [])]
        return f"{np.mean(flags):.0%}" if flags else "n/a"

    names = [n for n in ESTIMATES if signed[n]]  # the oracle where a level has it
    bias_lines = [
        "| metric | points | " + " | ".join(f"{n}: median (v - t)/\\|t\\|, share above, median \\|v - t\\|" for n in names) + " |",
        "|---|---:|" + "---:|" * len(names),
    ]
    for metric in METRICS:
        cells = " | ".join(f"{median_share(pooled(n, metric))}, {np.median(absolute[n][metric]):.3g}" for n in names)
        bias_lines.append(f"| {metric} | {len(absolute['batch'][metric])} | {cells} |")
    level_metrics = ("rms_acceleration", "rms_jerk", "ldlj")
    level_lines = [
        "| level | estimate | " + " | ".join(f"{m}: median, share above" for m in level_metrics) + " |",
        "|---|---|" + "---:|" * len(level_metrics),
    ]
    for level in args.levels:
        for n in names:
            if level in squares[n]:
                cells = " | ".join(median_share(np.array(signed[n].get((level, m), []))) for m in level_metrics)
                level_lines.append(f"| {level} | {n} | {cells} |")
    noise_lines = [
        "| level | " + " | ".join(f"{n}: rms error, rms second difference (mm)" for n in names) + " |",
        "|---|" + "---:|" * len(names),
    ]
    for level in args.levels:
        cells = []
        for n in names:
            if level not in squares[n]:
                cells.append("n/a")
                continue
            e2, d2 = (np.concatenate(parts) for parts in squares[n][level])
            cells.append(f"{1e3 * np.sqrt(e2.mean()):.3f}, {1e3 * np.sqrt(d2.mean()):.3f}")
        noise_lines.append(f"| {level} | " + " | ".join(cells) + " |")
    coverage_lines = []
    if args.draws:
        coverage_lines = [
            f"95% basic intervals from {args.draws} noise draws, centred on each estimate: the share of points whose truth they cover "
            "(batch's draws are its sampling covariances' noise, x_tilde's the same noise through (I + H^-1 Q); the oracle's "
            "batch's, on L0-L2 only):",
            "",
            "| metric | " + " | ".join(f"{n}: covers" for n in names) + " |",
            "|---|" + "---:|" * len(names),
            *(f"| {m} | " + " | ".join(share(n, m, args.levels) for n in names) + " |" for m in METRICS),
            "",
            "The same per level:",
            "",
            "| level | estimate | " + " | ".join(f"{m}: covers" for m in METRICS) + " |",
            "|---|---|" + "---:|" * len(METRICS),
            *(
                f"| {level} | {n} | " + " | ".join(share(n, m, [level]) for m in METRICS) + " |"
                for level in args.levels
                for n in names
                if level in squares[n]
            ),
            "",
        ]
    body = "\n".join(
        [
            "## Batch's smoothing bias: estimated and removed",
            "",
            f"Command: `{command_line()}` ({machine()}). Levels {' '.join(args.levels)}, seeds {' '.join(map(str, args.seeds))}, "
            f"{args.frames} frames each (one batch window); every point (wrist, fingertips) of every hand over the whole recording. "
            "'batch': its estimate x_hat; 'debiased': x_tilde = x_hat - b, b = -H^-1 Q_t x_hat (temporal) or -H^-1 J^T r(x_hat) "
            "(all priors); 'debiased twice': x_hat + A x_hat + A^2 x_hat, A = H^-1 Q_t; 'oracle': x_hat + H^-1 Q_t x from the truth x "
            "(L0-L2 only; bench/bench_smoothing_bias.py's docstring). Per metric, the median relative error (v - t) / |t|, the share "
            "of points above the truth, and the median |v - t| (the metric's unit, docs/kinematics.md):",
            "",
            *bias_lines,
            "",
            "Per level, the derivative metrics' median relative error and share above the truth:",
            "",
            *level_lines,
            "",
            "Per joint (every valid joint of every frame), the rms error against the truth and the rms of the error's second "
            "differences over frames:",
            "",
            *noise_lines,
            "",
            *coverage_lines,
        ]
    )
    print(body)
    if not args.no_write:
        write_section("bench_smoothing_bias", body)


if __name__ == "__main__":
    main()
