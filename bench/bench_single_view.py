"""Hands seen by one camera: what batch gains by bridging them, and what it costs in error.

    python bench/bench_single_view.py              # the report (a few minutes on 2 cores)
    python bench/bench_single_view.py --no-write   # print only

On the real caliscope recording: hand-frames with estimated joints and joint-frames against
weighted DLT's, the held-out-camera error (estimate from 3 cameras, project into the 4th) over
every joint, over the single-view joints (in gaps, at track ends) and over the joints DLT lacks,
and how far the joints of frames seen by 2 views move, for a sweep of single_view_bridge_frames
and single_view_end_frames. On the simulator (L1, L2, L4): the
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
from handgraph.estimators.prepare import prepare_observations  # noqa: E402
from handgraph.estimators.simulation import simulate_operating_room  # noqa: E402

CALISCOPE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "caliscope-4cam"
# (single_view_bridge_frames, single_view_end_frames); the first is today's estimate.
SWEEP = [(0, 0), (5, 0), (5, 5), (5, 10)]


def views_seen(rig, detections, config) -> np.ndarray:
    """[T, H, 21] how many views detected each joint (effective confidence > 0)."""
    return (prepare_observations(rig, detections, config).confidence > 0).sum(axis=1)


# The held-out pools: joints of single-view hand-frames and of the others; joints weighted DLT
# lacks (from the same cameras), by how many of those cameras saw them, and those it has.
POOLS = ("single-view", "gaps", "ends", "others", "lacks, 1 view", "lacks, 0 views", "lacks", "has")


def at_track_ends(poses, gap_frames: int) -> np.ndarray:
    """[T, H] the single-view hand-frames bridged at a track's end: not within a gap of at most
    ``gap_frames`` frames between hand-frames seen by 2 views."""
    multi = poses.valid.any(axis=-1) & ~poses.single_view
    ends = np.zeros_like(poses.single_view)
    for t, h in zip(*np.nonzero(poses.single_view)):
        before, after = np.flatnonzero(multi[:t, h]), t + 1 + np.flatnonzero(multi[t + 1 :, h])
        ends[t, h] = not (before.size and after.size and after[0] - before[-1] - 1 <= gap_frames)
    return ends


def held_out(rig, detections, config) -> tuple[list[float], dict[str, tuple[float, int]]]:
    """Per camera: the median distance (px) between the joints estimated from the other cameras
    projected into it and its detections; and per pool of POOLS, pooled over the cameras, the
    median distance and how many joints it holds."""
    per_camera, pools = [], {name: [] for name in POOLS}
    for c, name in enumerate(rig.names):
        others = [n for n in rig.names if n != name]
        rig_o, detections_o = rig.subset(others), detections.select_cameras(others)
        poses = estimate(rig_o, detections_o, method="batch", config=config)
        dlt = estimate(rig_o, detections_o, method="dlt", config=config).valid
        seen_by = views_seen(rig_o, detections_o, config)
        distance = np.linalg.norm(rig[name].project(poses.joints) - detections.keypoints[:, c], axis=-1)
        seen = (detections.confidence[:, c] > 0) & poses.valid & np.isfinite(distance)
        per_camera.append(float(np.median(distance[seen])))
        bridged = seen & poses.single_view[..., None]
        ends = at_track_ends(poses, config.single_view_bridge_frames)[..., None]
        masks = {
            "single-view": bridged, "gaps": bridged & ~ends, "ends": bridged & ends, "others": seen & ~bridged,
            "lacks, 1 view": seen & ~dlt & (seen_by == 1), "lacks, 0 views": seen & ~dlt & (seen_by == 0),
            "lacks": seen & ~dlt, "has": seen & dlt,
        }  # fmt: skip
        for pool, mask in masks.items():
            pools[pool].append(distance[mask])
    medians = {}
    for pool, parts in pools.items():
        values = np.concatenate(parts)
        medians[pool] = (float(np.median(values)) if values.size else np.nan, values.size)
    return per_camera, medians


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


def coverage_bound(dlt_valid: np.ndarray, seen_by: np.ndarray) -> str:
    """What bridging one-view frames could add to weighted DLT's hand-frames at most: the
    hand-frames DLT lacks by how many views saw the hand (0 or 1; 2+ where its fit failed), and
    the one-view ones by where they lie (in a gap between DLT's frames of the hand, or beyond its
    first or last) and how many frames from the nearest frame DLT has. dlt_valid, seen_by:
    [T, H, 21]."""
    has, views = dlt_valid.any(axis=-1), seen_by.max(axis=-1)
    lacks = ~has
    one = lacks & (views == 1)
    in_gap, distances = 0, []
    for t, h in zip(*np.nonzero(one)):
        frames = np.flatnonzero(has[:, h])
        if frames.size == 0:
            continue
        in_gap += bool(frames[0] < t < frames[-1])
        distances.append(int(np.abs(frames - t).min()))
    distances = np.array(distances)
    bins = ((1, 5), (6, 15), (16, 10**6))
    by_distance = ", ".join(
        f"{int(((distances >= a) & (distances <= b)).sum())} at {a}-{b} frames" if b < 10**6 else f"{int((distances >= a).sum())} at {a} or more"
        for a, b in bins
    )
    return (
        f"What bridging could add at most: weighted DLT lacks {int(lacks.sum())} hand-frames; no view saw the hand in "
        f"{int((lacks & (views == 0)).sum())}, one in {int(one.sum())} ({100 * one.sum() / has.sum():.1f} % of DLT's "
        f"{int(has.sum())}), 2 or more in {int((lacks & (views >= 2)).sum())}. Of the one-view ones {in_gap} lie in "
        f"gaps between frames DLT has, {int(one.sum()) - in_gap} beyond a track's first or last; by distance to the "
        f"nearest frame DLT has: {by_distance}."
    )


def real_recording() -> list[str]:
    rig = read_rig(CALISCOPE / "calibration.toml")
    detections = read_caliscope_holistic(CALISCOPE / "detections_holistic.csv", rig.names)
    dlt = estimate(rig, detections, method="dlt")
    dlt_frames, dlt_joints = int(dlt.valid.any(axis=-1).sum()), int(dlt.valid.sum())
    seen_by = views_seen(rig, detections, EstimatorConfig())
    hand_rows, joint_rows = [], []
    base = None
    for gap, end in SWEEP:
        config = EstimatorConfig(single_view_bridge_frames=gap, single_view_end_frames=end)
        started = time.perf_counter()
        poses = estimate(rig, detections, method="batch", config=config)
        wall = time.perf_counter() - started
        frames, joints = int(poses.valid.any(axis=-1).sum()), int(poses.valid.sum())
        lacks = poses.valid & ~dlt.valid
        per_camera, pools = held_out(rig, detections, config)
        if base is None:
            base, moved = poses, "- | -"
        else:
            moved = " | ".join(movement(base, poses, near) for near in (True, False))
        hand_rows.append(
            f"| {gap}, {end} | {frames} | {100 * (frames / dlt_frames - 1):+.1f} % | {int(poses.single_view.sum())} | "
            + " / ".join(f"{v:.1f}" for v in per_camera)
            + f" (median {np.median(per_camera):.1f}) | "
            + " / ".join(f"{pools[p][0]:.1f} ({pools[p][1]})" for p in ("single-view", "gaps", "ends", "others"))
            + f" | {moved} | {wall:.1f} |"
        )
        joint_rows.append(
            f"| {gap}, {end} | {joints} | {100 * (joints / dlt_joints - 1):+.1f} % | "
            f"{int((lacks & (seen_by >= 2)).sum())} / {int((lacks & (seen_by == 1)).sum())} / {int((lacks & (seen_by == 0)).sum())} | "
            + " / ".join(f"{pools[p][0]:.1f} ({pools[p][1]})" for p in ("lacks", "lacks, 1 view", "lacks, 0 views", "has"))
            + " |"
        )
        print(hand_rows[-1], joint_rows[-1], sep="\n", file=sys.stderr)
    return [
        f"caliscope's 4-webcam recording ({len(detections)} frames, 2 hands). Hand-frames: those with at least one "
        f"valid joint; weighted DLT has {dlt_frames}. Held-out: each camera left out in turn, the estimate from the "
        "other 3 projected into it, median distance to its detections (px), per camera and their median; "
        "then pooled over the 4 runs for the single-view joints (of those runs: all, those in gaps between frames seen by 2 "
        "views, those at a track's ends) and the others, with (in brackets) how many. Moved: how far "
        "the joints of frames seen by 2 views moved from today's estimate (0, 0), median / 99th percentile / max, "
        f"within {NEAR_FRAMES} frames of a single-view frame of their hand and further.",
        "",
        "| bridge, end frames | hand-frames | vs DLT | single-view | held-out px (per camera) | held-out px: single-view / gaps / ends / others | moved mm, near | moved mm, further | wall s |",
        "|---|---:|---:|---:|---|---|---|---|---:|",
        *hand_rows,
        "",
        f"The same runs counted in joint-frames (hand, frame, joint): weighted DLT estimates {dlt_joints}, the joints "
        "seen by 2 or more views with confidence. The joints batch estimates and DLT does not, by how many views "
        "detected them (2 or more: DLT's fit failed or left them out; 1; 0: held by the bone and palm priors and "
        "the motion alone). Held-out: as above, pooled over the 4 runs, for the joints the 3 cameras' DLT lacks "
        "(all, then by the views among the 3 that detected them) and those it has; (in brackets) how many.",
        "",
        "| bridge, end frames | joint-frames | vs DLT | DLT lacks, seen by 2+ / 1 / 0 views | held-out px: DLT lacks / of them 1 view / 0 views / DLT has |",
        "|---|---:|---:|---|---|",
        *joint_rows,
        "",
        coverage_bound(dlt.valid, seen_by),
    ]


def restricted(poses, valid: np.ndarray):
    """``poses`` with only the ``valid`` [T, H, 21] joints (to score a subset)."""
    return type(poses)(poses.frames, poses.times, poses.joints, poses.valid & valid, poses.views,
                       poses.reprojection_error, poses.hands, single_view=poses.single_view)  # fmt: skip


def simulator(levels, frames: int, seed: int, settings) -> list[str]:
    lines = [
        f"The simulator ({frames} frames, seed {seed}, its 12 cameras and the same scenes with only the first 4): "
        "the single-view hand-frames, coverage (share of true joints estimated), MPJPE over every estimated joint, "
        "over the joints today's estimate (0, 0) has too, and over the single-view joints alone.",
        "",
        "| level | cameras | bridge, end frames | single-view hand-frames | coverage % | MPJPE mm | on today's joints | single-view MPJPE mm |",
        "|---|---:|---|---:|---:|---:|---:|---:|",
    ]
    for name in levels:
        seq = simulate_operating_room(name, frames, seed=seed)
        truth = seq.truth_poses()
        for cameras in (len(seq.rig), 4):
            names = list(seq.rig.names[:cameras])
            rig, detections = seq.rig.subset(names), seq.detections.select_cameras(names)
            base = None
            for gap, end in settings:
                config = EstimatorConfig(single_view_bridge_frames=gap, single_view_end_frames=end)
                poses = estimate(rig, detections, method="batch", config=config)
                base = poses.valid if base is None else base
                figures = evaluate(poses, truth)
                on_base = evaluate(restricted(poses, base), truth)["mpjpe_mm"]
                single = "-"
                if poses.single_view.any():
                    single = f"{evaluate(restricted(poses, poses.single_view[..., None]), truth)['mpjpe_mm']:.2f}"
                lines.append(
                    f"| {name} | {cameras} | {gap}, {end} | {int(poses.single_view.sum())} | {figures['coverage_3d']:.1f} | "
                    f"{figures['mpjpe_mm']:.2f} | {on_base:.2f} | {single} |"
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
    body += [""] + simulator(("L1", "L2", "L4"), args.frames, args.seed, [(0, 0), (5, 0), (5, 5)])
    text = "\n".join(body)
    print(text)
    if not args.no_write:
        write_section("bench_single_view", text)


if __name__ == "__main__":
    main()
