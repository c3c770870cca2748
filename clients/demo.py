"""`handgraph demo`: a synthetic multi-camera sequence through every estimator.

Simulates two articulated hands above a table filmed by a ring of 4K cameras, with pixel noise
and a few confident gross outliers, then prints each method's accuracy against the truth and
its speed. Everything is measured in this run; nothing is quoted.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from handgraph.estimators.calibration import write_rig_toml
from handgraph.estimators.formats import write_detections, write_poses
from handgraph.estimators.pipeline import estimate
from handgraph.estimators.simulation import simulate
from handgraph.estimators.types import Poses

DEMO_METHODS = ("dlt", "robust-dlt", "incremental", "batch")


def truth_poses(sim) -> Poses:
    T, H = sim.truth.shape[:2]
    return Poses(
        frames=sim.detections.frames,
        times=sim.detections.times,
        joints=sim.truth,
        valid=np.ones((T, H, 21), bool),
        views=np.zeros((T, H, 21), int),
        reprojection_error=np.full((T, H, 21), np.nan),
        hands=sim.hands,
    )


def accuracy(poses: Poses, truth: np.ndarray) -> dict:
    """MPJPE (mm) over the joints a method reports, and the share of joints it reports."""
    error = np.linalg.norm(poses.joints - truth, axis=-1) * 1000.0
    reported = poses.valid & np.isfinite(error)
    return {
        "mpjpe_mm": float(np.mean(error[reported])) if np.any(reported) else float("nan"),
        "p95_mm": float(np.percentile(error[reported], 95)) if np.any(reported) else float("nan"),
        "coverage": float(reported.mean()),
    }


def run_demo(frames: int = 300, cameras: int = 12, seed: int = 0, out_dir: Path | None = None, stream=sys.stdout):
    sim = simulate(frames, cameras, noise_px=2.0, outlier_fraction=0.03, dropout=0.05, seed=seed)
    print(
        f"Simulated {frames} frames at 30 fps, {cameras} cameras 2160x3840, 2 hands; "
        "2 px noise, 3% confident outliers, 5% dropouts.",
        file=stream,
    )
    rows = []
    results = {}
    for method in DEMO_METHODS:
        poses = estimate(sim.rig, sim.detections, method=method)
        results[method] = poses
        figures = accuracy(poses, sim.truth)
        wall = poses.info["wall_s"]
        latency = ""
        if method == "incremental":
            latency = f"{poses.info['latency_ms_p50']:.1f} / {poses.info['latency_ms_p99']:.1f}"
        rows.append((method, figures["mpjpe_mm"], figures["p95_mm"], figures["coverage"] * 100, wall, frames / wall, latency))
    header = f"{'method':<12} {'MPJPE mm':>9} {'p95 mm':>8} {'coverage %':>11} {'wall s':>7} {'frames/s':>9} {'p50/p99 ms':>12}"
    print(header, file=stream)
    print("-" * len(header), file=stream)
    for method, mpjpe, p95, coverage, wall, fps, latency in rows:
        print(f"{method:<12} {mpjpe:9.2f} {p95:8.2f} {coverage:11.1f} {wall:7.2f} {fps:9.0f} {latency:>12}", file=stream)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_rig_toml(sim.rig, out_dir / "rig.toml")
        write_detections(sim.detections, out_dir / "detections.jsonl")
        write_poses(truth_poses(sim), out_dir / "truth.jsonl")
        for method, poses in results.items():
            write_poses(poses, out_dir / f"poses_{method}.jsonl")
        print(f"wrote rig.toml, detections.jsonl, truth.jsonl and poses_<method>.jsonl to {out_dir}", file=stream)
    return results
