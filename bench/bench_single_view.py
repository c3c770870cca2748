"""Hands seen by one camera: what batch gains by bridging them, and what it costs in error.

    python bench/bench_single_view.py              # the report (a few minutes on 2 cores)
    python bench/bench_single_view.py --no-write   # print only

On the real caliscope recording: hand-frames with estimated joints against weighted DLT's, the
held-out-camera error (estimate from 3 cameras, project into the 4th) over every joint and over
the single-view joints alone, and how far the joints of frames seen by 2 views move, for a sweep
of single_view_bridge_frames and single_view_end_frames. On the simulator (L1, L2, L4): the
coverage gained and the error of the bridged joints. Writes its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.io import read_caliscope_holistic, read_rig  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.metrics import evaluate  # noqa: E402
from handgraph.estimators.simulation import simulate_operating_room  # noqa: E402

CALISCOPE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "caliscope-4cam"
# (single_view_bridge_frames, single_view_end_frames); the first is today's estimate.
SWEEP = [(0, 0), (5, 0), (10, 0), (5, 5)]


def held_out(rig, detections, config) -> tuple[list[float], float, float]:
    """Per camera: the median distance (px) between the joints estimated from the other cameras
    projected into it and its detections; and the medians over the single-view joints and the
    others, pooled over the cameras."""
    per_camera, single, multi = [], [], []
    for c, name in enumerate(rig.names):
        others = [n for n in rig.names if n != name]
        poses = estimate(rig.subset(others), detections.select_cameras(others), method="batch", config=config)
        distance = np.linalg.norm(rig[name].project(poses.joints) - detections.keypoints[:, c], axis=-1)
        seen = (detections.confidence[:, c] > 0) & poses.valid & np.isfinite(distance)
        per_camera.append(float(np.median(distance[seen])))
        bridged = seen & poses.single_view[..., None]
        single.append(distance[bridged])
        multi.append(distance[seen & ~bridged])
    single = np.concatenate(single)
    return per_camera, float(np.median(single)) if single.size else np.nan, float(np.median(np.concatenate(multi)))


NEAR_FRAMES = 10


def movement(base, poses, near: bool) -> str:
    """How far the joints of frames seen by 2 views moved from ``base`` (mm: median / 99th
    percentile / max), within NEAR_FRAMES frames of a single-view frame of their hand or not."""
    T = len(poses)
    distance_to_bridge = np.full(poses.single_view.shape, np.inf)
    for t, h in zip(*np.nonzero(poses.single_view)):
        distance_to_bridge[:, h] = np.minimum(distance_to_bridge[:, h], np.abs(np.arange(T) - t))
    close = (distance_to_bridge <= NEAR_FRAMES) == near
    both = base.valid & poses.valid & (~poses.single_view & close)[..., None]
    d = np.linalg.norm(poses.joints - base.joints, axis=-1)[both] * 1000
    return f"{np.median(d):.2f} / {np.percentile(d, 99):.1f} / {d.max():.1f}" if d.size else "-"


def real_recording() -> list[str]:
    rig = read_rig(CALISCOPE / "calibration.toml")
    detections = read_caliscope_holistic(CALISCOPE / "detections_holistic.csv", rig.names)
    dlt = estimate(rig, detections, method="dlt")
    dlt_frames = int(dlt.valid.any(axis=-1).sum())
    lines = [
        f"caliscope's 4-webcam recording ({len(detections)} frames, 2 hands). Hand-frames: those with at least one "
        f"valid joint; weighted DLT has {dlt_frames}. Held-out: each camera left out in turn, the estimate from the "
        "other 3 projected into it, median distance to its detections (px), per camera and their median; "
        "then pooled over the 4 runs for the single-view joints (of those runs) and the others. Moved: how far "
        "the joints of frames seen by 2 views moved from today's estimate (0, 0), median / 99th percentile / max, "
        f"within {NEAR_FRAMES} frames of a single-view frame of their hand and further.",
        "",
        "| bridge, end frames | hand-frames | vs DLT | single-view | held-out px (per camera) | held-out single-view / others px | moved mm, near | moved mm, further | wall s |",
        "|---|---:|---:|---:|---|---|---|---|---:|",
    ]
    base = None
    for gap, end in SWEEP:
        config = EstimatorConfig(single_view_bridge_frames=gap, single_view_end_frames=end)
        started = time.perf_counter()
        poses = estimate(rig, detections, method="batch", config=config)
        wall = time.perf_counter() - started
        frames = int(poses.valid.any(axis=-1).sum())
        per_camera, single, multi = held_out(rig, detections, config)
        if base is None:
            base, moved = poses, "- | -"
        else:
            moved = " | ".join(movement(base, poses, near) for near in (True, False))
        lines.append(
            f"| {gap}, {end} | {frames} | {100 * (frames / dlt_frames - 1):+.1f} % | {int(poses.single_view.sum())} | "
            + " / ".join(f"{v:.1f}" for v in per_camera)
            + f" (median {np.median(per_camera):.1f}) | {single:.1f} / {multi:.1f} | {moved} | {wall:.1f} |"
        )
        print(lines[-1], file=sys.stderr)
    return lines


def simulator(levels, frames: int, seed: int, settings) -> list[str]:
    lines = [
        f"The simulator ({frames} frames, seed {seed}, its 12 cameras and the same scenes with only the first 4): "
        "the single-view hand-frames, coverage (share of true joints estimated), MPJPE over every estimated joint and "
        "over the single-view joints alone, for today's estimate (0, 0) and the bridged one.",
        "",
        "| level | cameras | bridge, end frames | single-view hand-frames | coverage % | MPJPE mm | single-view MPJPE mm |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for name in levels:
        seq = simulate_operating_room(name, frames, seed=seed)
        truth = seq.truth_poses()
        for cameras in (len(seq.rig), 4):
            names = list(seq.rig.names[:cameras])
            rig, detections = seq.rig.subset(names), seq.detections.select_cameras(names)
            for gap, end in settings:
                config = EstimatorConfig(single_view_bridge_frames=gap, single_view_end_frames=end)
                poses = estimate(rig, detections, method="batch", config=config)
                figures = evaluate(poses, truth)
                single = "-"
                if poses.single_view.any():
                    only = poses.valid & poses.single_view[..., None]
                    bridged = type(poses)(poses.frames, poses.times, poses.joints, only, poses.views,
                                          poses.reprojection_error, poses.hands, single_view=poses.single_view)  # fmt: skip
                    single = f"{evaluate(bridged, truth)['mpjpe_mm']:.2f}"
                lines.append(
                    f"| {name} | {cameras} | {gap}, {end} | {int(poses.single_view.sum())} | {figures['coverage_3d']:.1f} | "
                    f"{figures['mpjpe_mm']:.2f} | {single} |"
                )
                print(lines[-1], file=sys.stderr)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150, help="simulated frames per level")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true", help="print the section, leave docs/benchmarks.md alone")
    args = parser.parse_args()
    body = [
        "## Hands seen by one camera",
        "",
        f"Command: `{command_line()}` ({machine()}; 2 shared cores, so wall times vary). Method batch, default "
        "config but for single_view_bridge_frames and single_view_end_frames (each row's pair).",
        "",
    ]
    if (CALISCOPE / "calibration.toml").exists():
        body += real_recording()
    else:
        body += [f"The caliscope recording is not at {CALISCOPE}; its table is skipped."]
    body += [""] + simulator(("L1", "L2", "L4"), args.frames, args.seed, [(0, 0), (5, 0)])
    text = "\n".join(body)
    print(text)
    if not args.no_write:
        write_section("bench_single_view", text)


if __name__ == "__main__":
    main()
