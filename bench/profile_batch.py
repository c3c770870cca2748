"""Where one batch estimate's time goes: its stages, cProfile's top entries, and for comparison
GTSAM's own Levenberg-Marquardt on the window's whole graph (projection factors included: the
path batch took before bulk_lm.py), with its per-iteration summary (linearise against solve).

    OPENBLAS_NUM_THREADS=1 python bench/profile_batch.py [--frames 300] [--top 25]

On bench_core.py's recording (12 cameras x 2 hands; compare_core.py). Prints only.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import gtsam

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_core import Core, mpjpe_mm  # noqa: E402

from handgraph.estimators import batch  # noqa: E402
from handgraph.estimators.initialisation import initial_values  # noqa: E402
from handgraph.estimators.prepare import prepare_recording  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--top", type=int, default=25, help="cProfile entries to print")
    args = parser.parse_args()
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
