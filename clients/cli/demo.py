"""`handgraph demo`: a simulated operating-room sequence through every estimator.

Simulates a surgeon's two hands filmed by 12 GoPro-class 4K cameras at a complexity level,
runs every estimator, prints the published metrics and the speed of each, and writes the
recording, the estimates, an overlay image of one camera and a 3D trajectory plot. Everything
is measured in this run; nothing is quoted.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from handgraph.clients.rendering import busiest_view, crop_to_content, overlay_image, trajectory_plot, with_caption, write_overlay
from handgraph.estimators.io import write_poses
from handgraph.estimators.metrics import evaluate
from handgraph.estimators.simulation import simulate_operating_room, write_sequence
from handgraph.estimators.methods import estimate

from .errors import UsageError
from .outputs import check_output

DEMO_METHODS = ("dlt", "robust-dlt", "reference", "incremental", "batch")


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "demo",
        help="simulate an operating-room sequence and compare the estimators on it",
        description=(
            "Simulate a surgeon's hands filmed by 12 4K cameras (docs/simulation.md), run every "
            "estimator, print the published metrics and speed, and write an overlay image and a 3D "
            "trajectory plot."
        ),
    )
    parser.add_argument("--level", choices=("L0", "L1", "L2"), default="L1", help="complexity level (default L1)")
    parser.add_argument("--frames", type=int, default=150, help="frames to simulate (default 150)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    parser.add_argument("--out", default="handgraph-demo", help="folder for the files and pictures (created; default ./handgraph-demo)")
    parser.add_argument("--no-reference", action="store_true", help="skip the (slow) published reference method")
    parser.set_defaults(func=run)


def run(args) -> int:
    if args.frames < 2:
        raise UsageError(f"--frames must be at least 2, got {args.frames}")
    out = check_output(args.out, kind="folder")
    run_demo(frames=args.frames, level=args.level, seed=args.seed, out_dir=out, reference=not args.no_reference)
    return 0


def run_demo(frames: int = 150, level: str = "L1", seed: int = 0, out_dir: Path | None = None, reference: bool = True, stream=sys.stdout):
    """Simulate ``frames`` (at least 2) at ``level``, print every method's metrics and speed on
    ``stream``, and write the files and pictures into ``out_dir`` (None: none); {method: Poses}."""
    sequence = simulate_operating_room(level, frames, seed=seed)
    info = sequence.info
    print(
        f"Simulated {level} ({sequence.level.description}): {frames} frames at 30 fps, 12 cameras 2160x3840, "
        f"{info['hidden_share'] * 100:.0f}% of joint views occluded, {info['observed_share'] * 100:.0f}% detected.",
        file=stream,
    )
    truth = sequence.truth_poses()
    methods = [m for m in DEMO_METHODS if reference or m != "reference"]
    header = f"{'method':<12} {'MPJPE mm':>9} {'MRE px':>7} {'mPCK2D':>7} {'mPCK3D':>7} {'coverage %':>11} {'wall s':>7} {'frames/s':>9}"
    print(header, file=stream)
    print("-" * len(header), file=stream)
    results = {}
    for method in methods:
        started = time.perf_counter()
        poses = estimate(sequence.rig, sequence.detections, method=method)
        wall = time.perf_counter() - started
        results[method] = poses
        m = evaluate(poses, truth, rig=sequence.rig, truth_2d=sequence.truth_2d)
        print(
            f"{method:<12} {m['mpjpe_mm']:9.2f} {m['mre_px']:7.2f} {m['mpck2d']:7.1f} {m['mpck3d']:7.1f} "
            f"{m['coverage_3d']:11.1f} {wall:7.2f} {frames / wall:9.0f}",
            file=stream,
        )
    if out_dir is not None:
        paths = write_sequence(sequence, out_dir)
        for method, poses in results.items():
            write_poses(poses, out_dir / f"poses_{method}.jsonl")
        near = [name for name in sequence.rig.names if name.startswith("near")]  # the hands are large there
        camera, frame_index = busiest_view(sequence.detections, near)
        picture = overlay_image(sequence.rig, camera, frame_index, sequence.detections, results["batch"], scale=1.0)
        caption = [
            f"{camera}, frame {frame_index}",
            "dots: detections sized by confidence (orange left, red right)",
            "white: the batch 3D estimate, projected",
        ]
        overlay = write_overlay(out_dir / f"overlay_{camera}.png", with_caption(crop_to_content(picture), caption))
        plot = trajectory_plot(out_dir / "trajectory.png", {k: results[k] for k in ("robust-dlt", "batch")}, truth=sequence.truth)
        print(
            f"wrote {', '.join(p.name for p in paths.values())}, poses_<method>.jsonl, {overlay.name} "
            f"(detections as dots sized by confidence, the batch estimate as a white skeleton) and {plot.name} to {out_dir}",
            file=stream,
        )
    return results
