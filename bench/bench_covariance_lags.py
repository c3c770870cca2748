"""How many lag covariances do the motion metrics' draws need, per covariance kind?

    python bench/bench_covariance_lags.py [--levels L1 L2] [--frames 60] [--seeds 0 1] [--no-write]

The kinematics module draws each joint's error as a Gaussian Markov chain of order L whose lag
0..L moments are the file's (estimators/kinematics/uncertainty.py), each joint on its own. For
one simulated recording per level and seed, batch solves one window covering it; from that
window's dense system (hand 0's block: H, and G its projections' share) the bench forms each
kind's dense covariance (posterior H^-1, sampling H^-1 G H^-1, debiased M G M^T with
M = 2 H^-1 - H^-1 G H^-1) and, for orders L = 2, 4, 6, the covariance of the chain built from
that covariance's lags 0..L (exactly: the chain's linear map applied to the identity), then
compares the two on linearised metrics of the estimate: the wrist's mean x position, the mean
grip aperture (thumb tip to index tip), the index PIP's mean flexion angle, all over the
recording, and the wrist's path length. Printed: the chain's standard deviation of each over the
dense one's (1: the draws spread that metric as the estimate's error does), and, "joints
together", the dense covariance with every cross-joint block dropped (what drawing each joint
on its own costs, whatever the order).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gtsam
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.batch import BatchSmoother, solve_window, window_bounds, window_system  # noqa: E402
from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.factors import joint_key  # noqa: E402
from handgraph.estimators.initialisation import initial_values  # noqa: E402
from handgraph.estimators.kinematics.uncertainty import markov_chain  # noqa: E402
from handgraph.estimators.prepare import prepare_recording  # noqa: E402
from handgraph.estimators.simulation import simulate_operating_room  # noqa: E402
from handgraph.estimators.skeleton import NUM_JOINTS  # noqa: E402

ORDERS = (2, 4, 6)
KINDS = ("posterior", "sampling", "debiased")
WRIST, THUMB_TIP, INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP = 0, 4, 5, 6, 7, 8


def dense_from_band(band: np.ndarray) -> np.ndarray:
    """A symmetric matrix [n, n] from LAPACK's upper banded storage [w + 1, n]."""
    w, n = band.shape[0] - 1, band.shape[1]
    dense = np.zeros((n, n))
    for d in range(w + 1):
        i = np.arange(n - d)
        dense[i, i + d] = dense[i + d, i] = band[w - d, d:]
    return dense


def solved_window(level: str, frames: int, seed: int):
    """(joints [T, 21, 3] of hand 0, its index map (t, j) -> first row in the dense block,
    {kind: dense covariance of hand 0's block}) of one window covering the recording."""
    seq = simulate_operating_room(level, frames, seed=seed)
    config = EstimatorConfig(batch_window=10**6)
    prepared = prepare_recording(seq.rig, seq.detections, config)
    tri = prepared.triangulation
    init, filled = initial_values(tri.points, tri.valid, prepared.present, prepared.links, seq.detections.hands, prepared.bone_lengths)
    ((a, b),) = window_bounds(len(seq.detections), config.batch_window, config.batch_overlap)
    problem = BatchSmoother(seq.rig, config)._window(prepared, init, filled, a, b)
    if not problem.present[:, 0].all():
        raise SystemExit(f"{level} seed {seed}: hand 0 is not in every frame; pick another seed or fewer frames")
    joints, _, _ = solve_window(problem)
    W, H = problem.present.shape
    values = gtsam.Values()
    rank = np.full((W, H), -1)
    rank[problem.present] = np.arange(np.count_nonzero(problem.present))
    for t, h in zip(*np.nonzero(problem.present)):
        for j in range(NUM_JOINTS):
            values.insert(joint_key(t, h, j, H), joints[t, h, j])
    system = window_system(problem, values)
    position = system.position[rank[:, 0][:, None] * NUM_JOINTS + np.arange(NUM_JOINTS)]  # [T, 21], hand 0 first in band order
    m = int(position.max()) + 3
    information = dense_from_band(system.band)[:m, :m]
    projections = dense_from_band(system.projection_band())[:m, :m]
    inverse = np.linalg.inv(information)
    sandwich = inverse @ projections @ inverse
    M = 2 * inverse - sandwich
    return joints[:, 0], position, {"posterior": inverse, "sampling": sandwich, "debiased": M @ projections @ M.T}


def linearised_metrics(x: np.ndarray, position: np.ndarray, m: int) -> dict[str, np.ndarray]:
    """{name: gradient [m]} of metrics of hand 0's joints x [T, 21, 3] at the estimate."""
    T = len(x)
    out = {}
    g = np.zeros(m)
    g[position[:, WRIST]] = 1.0 / T
    out["wrist mean x"] = g
    g = np.zeros(m)
    u = x[:, INDEX_TIP] - x[:, THUMB_TIP]
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    for t in range(T):
        g[position[t, INDEX_TIP] + np.arange(3)] += u[t] / T
        g[position[t, THUMB_TIP] + np.arange(3)] -= u[t] / T
    out["grip aperture mean"] = g

    def angle(p):
        a, b = p[INDEX_MCP] - p[INDEX_PIP], p[INDEX_DIP] - p[INDEX_PIP]
        return np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))

    g = np.zeros(m)
    for t in range(T):
        for j in (INDEX_MCP, INDEX_PIP, INDEX_DIP):
            for d in range(3):
                step = np.zeros((NUM_JOINTS, 3))
                step[j, d] = 1e-6
                g[position[t, j] + d] += (angle(x[t] + step) - angle(x[t] - step)) / 2e-6 / T
    out["index PIP flexion mean"] = g
    g = np.zeros(m)
    d = np.diff(x[:, WRIST], axis=0)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    for t in range(1, T):
        g[position[t, WRIST] + np.arange(3)] += d[t - 1]
        g[position[t - 1, WRIST] + np.arange(3)] -= d[t - 1]
    out["wrist path length"] = g
    return out


def chain_covariance(dense: np.ndarray, position: np.ndarray, order: int) -> np.ndarray:
    """The covariance [m, m] of the kinematics' draws from ``dense``'s marginals and lags 1..order
    (each joint its own chain, the joints independent)."""
    T = len(position)
    rows = position[..., None] + np.arange(3)  # [T, 21, 3]
    blocks = lambda t, s: dense[rows[t][:, :, None], rows[s][:, None, :]]  # noqa: E731  [21, 3, 3]
    covariance = np.stack([blocks(t, t) for t in range(T)])[:, None]  # [T, 1, 21, 3, 3]
    lags = np.full((T, 1, NUM_JOINTS, order, 3, 3), np.nan)
    for lag in range(1, order + 1):
        for t in range(lag, T):
            lags[t, 0, :, lag - 1] = blocks(t, t - lag)
    values, vectors = np.linalg.eigh(covariance)
    factor = vectors * np.sqrt(np.clip(values, 0.0, None))[..., None, :]
    chain = markov_chain(covariance, lags, np.ones((T, 1, NUM_JOINTS), bool), factor)
    # The linear map from the normals: drive every joint's chain with the identity at once.
    normals = np.zeros((3 * T, T, 1, NUM_JOINTS, 3))
    for t in range(T):
        for a in range(3):
            normals[3 * t + a, t, 0, :, a] = 1.0
    draws = chain.draw(normals)  # [3T, T, 1, 21, 3]: draws[r, t, 0, j, a] = L_j[(t, a), r]
    out = np.zeros_like(dense)
    for j in range(NUM_JOINTS):
        linear_map = draws[:, :, 0, j].reshape(3 * T, 3 * T).T
        index = rows[:, j].ravel()
        out[np.ix_(index, index)] = linear_map @ linear_map.T
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=["L1", "L2"])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    ratios = {}  # (kind, order or "joints together", metric) -> [sd ratio per recording]
    for level in args.levels:
        for seed in args.seeds:
            x, position, dense = solved_window(level, args.frames, seed)
            m = len(dense["posterior"])
            metrics = linearised_metrics(x, position, m)
            own_joint = np.zeros((m, m), bool)
            for j in range(NUM_JOINTS):
                index = (position[:, j][:, None] + np.arange(3)).ravel()
                own_joint[np.ix_(index, index)] = True
            for kind in KINDS:
                candidates = {f"order {order}": chain_covariance(dense[kind], position, order) for order in ORDERS}
                candidates["joints apart, every lag"] = np.where(own_joint, dense[kind], 0.0)
                for name, covariance in candidates.items():
                    for metric, g in metrics.items():
                        ratios.setdefault((kind, name, metric), []).append(float(np.sqrt(g @ covariance @ g / (g @ dense[kind] @ g))))
            print(f"  {level} seed {seed} done", file=sys.stderr)
    names = [f"order {order}" for order in ORDERS] + ["joints apart, every lag"]
    metric_names = list(metrics)
    lines = ["| kind | draws | " + " | ".join(metric_names) + " |", "|---|---|" + "---:|" * len(metric_names)]
    for kind in KINDS:
        for name in names:
            cells = " | ".join(
                f"{min(ratios[kind, name, metric]):.2f}-{max(ratios[kind, name, metric]):.2f}" for metric in metric_names
            )  # fmt: skip
            lines.append(f"| {kind} | {name} | {cells} |")
    body = "\n".join(
        [
            "## How many lags the draws need",
            "",
            f"Command: `{command_line()}` ({machine()}). Levels {' '.join(args.levels)}, seeds {' '.join(map(str, args.seeds))}, "
            f"{args.frames} frames, one batch window; hand 0's dense covariance of each kind against the covariance of the "
            "kinematics' draws from its lags (bench/bench_covariance_lags.py's docstring). Each cell: the draws' standard "
            "deviation of the linearised metric over the dense covariance's, smallest-largest over the recordings (1: right).",
            "",
            *lines,
        ]
    )
    print(body)
    if not args.no_write:
        write_section("covariance-lags", body)


if __name__ == "__main__":
    main()
