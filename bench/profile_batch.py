"""Where one batch estimate's time goes: its stages, cProfile's top entries, and for comparison
GTSAM's own Levenberg-Marquardt on the window's whole graph (projection factors included: the
path batch took before bulk_lm.py), with its per-iteration summary (linearise against solve).

    OPENBLAS_NUM_THREADS=1 python bench/profile_batch.py [--frames 300] [--top 25]
    OPENBLAS_NUM_THREADS=1 python bench/profile_batch.py --baseline REV [--reps 5]   # the preparation
        # and its robust DLT beside a revision's, alternating (medians), then exit

On bench_core.py's recording (12 cameras x 2 hands; compare_core.py). Prints only.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import pstats
import sys
import time
from pathlib import Path

import gtsam
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_core import BASELINE_PACKAGE, Core, load_baseline, mpjpe_mm  # noqa: E402

from handgraph.estimators import batch  # noqa: E402
from handgraph.estimators.initialisation import initial_values  # noqa: E402
from handgraph.estimators.prepare import prepare_recording  # noqa: E402


def preparation_side_by_side(baseline: str, frames: int, reps: int) -> None:
    """Prints the median wall time of prepare_recording and of its robust DLT
    (triangulate_observations) for the revision's package and this tree's, alternating, each on
    its own simulator's recording (the same seed), and the largest difference of their DLT
    points and motion sigmas."""
    cores = [load_baseline(baseline), Core("this tree", "handgraph.estimators")]
    packages = [f"{BASELINE_PACKAGE}.estimators", "handgraph.estimators"]
    times = {core.label: {"prepare": [], "dlt": []} for core in cores}
    outputs = {}
    for _ in range(reps):
        for core, package in zip(cores, packages):
            prepare = importlib.import_module(f"{package}.prepare")
            rig, _, detections = core.recording(12, frames, 0)
            config = core.config()
            started = time.perf_counter()
            prepared = prepare.prepare_recording(rig, detections, config)
            times[core.label]["prepare"].append(time.perf_counter() - started)
            observations = prepared.observations
            started = time.perf_counter()
            prepare.triangulate_observations(rig, observations.pixels, observations.confidence, config)
            times[core.label]["dlt"].append(time.perf_counter() - started)
            outputs[core.label] = prepared
    old, new = (outputs[core.label] for core in cores)
    for stage in ("prepare", "dlt"):
        medians = [float(np.median(times[core.label][stage])) for core in cores]
        print(f"{stage:8s} {cores[0].label} {medians[0]:.3f} s, {cores[1].label} {medians[1]:.3f} s: ratio {medians[1] / medians[0]:.2f}")
    moved = np.nanmax(np.abs(new.triangulation.points - old.triangulation.points))
    sigmas = np.max(np.abs(new.motion_sigmas / old.motion_sigmas - 1))
    print(f"largest difference: DLT points {moved:.2e} m, motion sigmas {sigmas:.2e} (relative)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--top", type=int, default=25, help="cProfile entries to print")
    parser.add_argument("--baseline", default=None, help="a git revision: time the preparation beside its, then exit")
    parser.add_argument("--reps", type=int, default=5, help="alternating repetitions with --baseline")
    args = parser.parse_args()
    if args.baseline:
        preparation_side_by_side(args.baseline, args.frames, args.reps)
        return
    core = Core("this tree", "handgraph.estimators")
    rig, truth, detections = core.recording(12, args.frames, 0)
    config = core.config()
    core.estimate(rig, detections.slice(0, 5), method="batch")  # warm imports and caches
    started = time.perf_counter()
    poses = core.estimate(rig, detections, method="batch", config=config)
    print(f"whole estimate {time.perf_counter() - started:.2f} s, MPJPE {mpjpe_mm(poses, truth):.3f} mm")
    for key in ("prepare_s", "build_s", "solve_s", "report_s", "factors", "iterations"):
        print(f"  {key}: {poses.info[key]}")
    profile = cProfile.Profile()
    profile.enable()
    core.estimate(rig, detections, method="batch", config=config)
    profile.disable()
    pstats.Stats(profile).sort_stats("tottime").print_stats(args.top)
    # The one window's whole graph under GTSAM's optimiser, with its per-iteration summary.
    prepared = prepare_recording(rig, detections, config)
    tri = prepared.triangulation
    init, filled = initial_values(tri.points, tri.valid, prepared.present, prepared.links, detections.hands, prepared.bone_lengths)
    problem = batch.BatchSmoother(rig, config)._window(prepared, init, filled, 0, args.frames)
    graph, values, _ = batch.build_graph(problem)
    params = batch.lm_params(config)
    params.setVerbosityLM("SUMMARY")
    gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


if __name__ == "__main__":
    main()
