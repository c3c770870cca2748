"""Batch against aniposelib's sequence optimiser and the published per-frame one, side by side.

    python -m venv /tmp/aniposelib-venv && /tmp/aniposelib-venv/bin/pip install aniposelib==0.8.0
    OPENBLAS_NUM_THREADS=1 python bench/bench_aniposelib.py --aniposelib-python /tmp/aniposelib-venv/bin/python
    ... --frames 60 --reps 1 --no-write       # a quick look

aniposelib (Anipose's library, the open tool users compare against) smooths a whole sequence
with CameraGroup.triangulate_optim: a first DLT per frame, then one scipy least-squares over
every point of every frame with a soft-L1 reprojection loss, a temporal smoothness term on the
points' differences and constant-length limb constraints. It runs in a virtual environment of
its own (bench/aniposelib_worker.py; its opencv-contrib-python, numba and jax stay out of
handgraph's), fed the same detections as a file; its wall time is the optimiser's own, measured
inside the worker, after a first call that also compiles its numba functions.

Measures, in one run on one machine, on bench_core.py's recording (12 cameras, 2 hands, 2 px
noise, 3% confident gross outliers, 5% dropouts): wall time and MPJPE of batch, of the reference
(estimators/reference.py, the published per-frame L-BFGS-B) and of aniposelib under its
defaults (``optim_points``' scale_smooth 4, scale_length 2, reproj_error_threshold 15 px,
n_deriv_smooth 1; a plain first DLT), with the detections under anipose's score threshold left
out, in repetitions, each method in turn (medians); and the cost per point of its RANSAC first DLT. The two hands are one
42-joint skeleton to aniposelib, each hand's 20 bones its constraints. It prints a table and
rewrites its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import NOISE  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.io import write_rig_toml  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.simulation import hand_motion, observe, ring_rig  # noqa: E402
from handgraph.estimators.skeleton import BONES, NUM_JOINTS  # noqa: E402

WORKER = Path(__file__).resolve().parent / "aniposelib_worker.py"
# anipose's triangulation.score_threshold: its detections below it are left out (NaN).
SCORE_THRESHOLD = 0.5
ANIPOSELIB = "aniposelib (its sequence optimiser)"
# Points whose RANSAC triangulation is timed: it tries every subset of the views (2^C), so a
# whole recording of 12 cameras is out of reach; these few tell its cost per point.
RANSAC_POINTS = 4


def aniposelib_input(detections) -> tuple[np.ndarray, np.ndarray]:
    """[C, T, H * 21, 2] aniposelib's points (NaN where missing or under the score threshold)
    and [H * 20, 2] its constraints: each hand's bones, the hands one skeleton after the other."""
    points = np.where((detections.confidence >= SCORE_THRESHOLD)[..., None], detections.keypoints, np.nan)
    T, C, H = points.shape[:3]
    points = points.transpose(1, 0, 2, 3, 4).reshape(C, T, H * NUM_JOINTS, 2)
    constraints = np.concatenate([np.asarray(BONES) + h * NUM_JOINTS for h in range(H)])
    return points, constraints


def run_aniposelib(python: str, rig_path: Path, names, points, constraints, calls: int, workdir: Path, task: str = "optim"):
    """-> ([T, H * 21, 3] aniposelib's points of its last call, [calls] each call's wall s);
    ``task`` "ransac": its RANSAC triangulation of RANSAC_POINTS points alone (no points)."""
    source, result = workdir / "points.npz", workdir / "result.npz"
    np.savez(source, names=np.array(names), points=points, constraints=constraints, calls=calls, task=task, ransac_points=RANSAC_POINTS)
    subprocess.run([python, str(WORKER), str(rig_path), str(source), str(result)], check=True, stdout=subprocess.DEVNULL)
    out = np.load(result)
    return out["points3d"], out["seconds"]


def mpjpe_mm(joints: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Mean error (mm) over the joints reported valid and finite, and their share (%)."""
    error = np.linalg.norm(joints - truth, axis=-1) * 1000
    mask = valid & np.isfinite(error)
    return float(error[mask].mean()), float(100 * mask.mean())


def measure(python: str, frames: int, reps: int, seed: int) -> tuple[list[dict], float]:
    """Each method's median wall s, MPJPE and share of joints estimated; and aniposelib's RANSAC
    triangulation's wall s per point."""
    rig = ring_rig(12)
    truth = hand_motion(frames, seed=seed)
    detections = observe(rig, truth, seed=seed, **NOISE)
    T, H = truth.shape[:2]
    points, constraints = aniposelib_input(detections)
    estimate(rig, detections.slice(0, 5), method="batch")  # warm imports and caches
    samples: dict[str, list[float]] = {}
    figures: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        rig_path = workdir / "rig.toml"
        write_rig_toml(rig, rig_path)
        for rep in range(reps):
            for method in ("batch", "reference"):
                started = time.perf_counter()
                poses = estimate(rig, detections, method=method)
                samples.setdefault(method, []).append(time.perf_counter() - started)
                figures[method] = mpjpe_mm(poses.joints, poses.valid, truth)
            # The first call also compiles aniposelib's numba functions: time the second.
            joints, seconds = run_aniposelib(python, rig_path, rig.names, points, constraints, 2, workdir)
            samples.setdefault(ANIPOSELIB, []).append(float(seconds[-1]))
            joints = joints.reshape(T, H, NUM_JOINTS, 3)
            figures[ANIPOSELIB] = mpjpe_mm(joints, np.isfinite(joints).all(axis=-1), truth)
            print(f"  rep {rep}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in samples.items()), file=sys.stderr)
        ransac = run_aniposelib(python, rig_path, rig.names, points, constraints, 2, workdir, task="ransac")[1][-1] / RANSAC_POINTS
    rows = [
        {"label": label, "wall_s": float(np.median(walls)), "mpjpe_mm": figures[label][0], "coverage": figures[label][1]}
        for label, walls in samples.items()
    ]
    return rows, float(ransac)


def render(rows: list[dict], ransac_s: float, frames: int, reps: int, command: str) -> str:
    reference = next(r for r in rows if r["label"] == "reference")
    names = {"batch": "batch (handgraph)", "reference": "reference (published per-frame optimiser)"}
    lines = [
        "## Batch against aniposelib's sequence optimiser",
        "",
        f"Command: `{command}` ({machine()}). {frames} frames x 12 cameras x 2 hands, bench_core.py's recording; "
        f"medians of {reps} repetitions, each method in turn. aniposelib 0.8.0 `CameraGroup.triangulate_optim` with its defaults "
        f"(a plain first DLT; detections under anipose's score threshold {SCORE_THRESHOLD} left out), in a process of its own; its time is "
        "the optimiser's own call, after a first that compiled its numba functions (batch's and the reference's are "
        "whole `estimate()` calls).",
        "",
        "| method | wall s | wall / reference's | MPJPE mm | MPJPE / reference's | joints estimated % |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {names.get(row['label'], row['label'])} | {row['wall_s']:.2f} | {row['wall_s'] / reference['wall_s']:.2f} | "
            f"{row['mpjpe_mm']:.3f} | {row['mpjpe_mm'] / reference['mpjpe_mm']:.2f} | {row['coverage']:.1f} |"
        )
    points = frames * 2 * NUM_JOINTS
    lines += [
        "",
        f"aniposelib's RANSAC first DLT (`init_ransac=True`) was not run whole: it triangulates every subset of a "
        f"point's views (2^12 here) in Python, {ransac_s:.2f} s per point in this run ({RANSAC_POINTS} points timed "
        f"after a first call), so the recording's {points} points would take about {ransac_s * points / 3600:.1f} hours.",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--aniposelib-python", required=True, help="the python of a virtual environment with aniposelib installed")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    rows, ransac_s = measure(args.aniposelib_python, args.frames, args.reps, args.seed)
    section = render(rows, ransac_s, args.frames, args.reps, command_line())
    print(section)
    if not args.no_write:
        write_section("bench_aniposelib", section)


if __name__ == "__main__":
    main()
