"""Batch speed against the published per-frame optimiser, and batch accuracy before and after.

    python bench/bench_batch_speed.py --baseline e7bab91            # about 10 minutes on 2 shared cores
    python bench/bench_batch_speed.py --baseline e7bab91 --levels L0 --reps 1 --no-write   # a look
    python bench/bench_batch_speed.py --baseline 58754da --also 7992f91    # one more revision's speed row

Measures, in one run on one machine:
1. 300 frames x 12 cameras x 2 hands (bench_core.py's recording: 2 px noise, 3% outliers, 5%
   dropouts): whole-call wall time and this process's CPU time of the reference optimiser
   (estimators/reference.py: the published method, per frame and hand L-BFGS-B on
   reprojection, smoothness and shape), of batch (this tree, one process and two worker
   processes, as bench_core.py) and of the baseline revision's batch, in alternating repetitions (medians), with
   MPJPE beside each (and of the ``--also`` revisions' batch, speed rows only);
2. batch MPJPE at every simulated level (L0-L5, 300 frames, seed 0) for the baseline and this
   tree, with their wall times and the largest difference of their joints (``--variants``:
   also L1 under other batch configurations, covariances included).
The baseline is a git revision's whole estimators package, loaded beside this tree's
(compare_core.py). Absolute times drift by tens of percent on a shared machine: read the ratios
within this run. It prints a table and rewrites its section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_core import Core, load_baseline  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

LEVEL_NAMES = ("L0", "L1", "L2", "L3", "L4", "L5")


def mpjpe_mm(poses, truth: np.ndarray) -> float:
    """Mean error over the joints the method reports, [T, H, 21, 3] truth in metres."""
    error = np.linalg.norm(poses.joints - truth, axis=-1) * 1000
    mask = poses.valid & np.isfinite(error)
    return float(error[mask].mean())


def timed(call):
    """-> (result, wall s, this process's CPU s)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = call()
    return result, time.perf_counter() - wall, time.process_time() - cpu


def speed_rows(cores: list[Core], frames: int, reps: int, others: list[Core] = ()) -> list[dict]:
    """Each run's median wall and CPU time over ``reps`` alternating repetitions, and MPJPE;
    ``others``: more baselines, their batch timed beside."""
    baseline, tree = cores
    runs = [
        ("reference (published per-frame optimiser)", tree, "reference", {}),
        ("batch, this tree", tree, "batch", {}),
        ("batch, this tree, 2 windows on 2 workers", tree, "batch", {"batch_window": 165, "batch_overlap": 30, "workers": 2}),
    ] + [(f"batch, {core.label}", core, "batch", {}) for core in [baseline, *others]]
    recordings = {id(core): core.recording(12, frames, 0) for core in [*cores, *others]}
    for core in [*cores, *others]:  # warm imports and caches
        rig, _, detections = recordings[id(core)]
        core.estimate(rig, detections.slice(0, 5), method="batch")
    samples = {label: [] for label, *_ in runs}
    errors = {}
    for rep in range(reps):
        for label, core, method, changes in runs if rep % 2 == 0 else runs[::-1]:
            rig, truth, detections = recordings[id(core)]
            config = core.config(**changes)
            poses, wall, cpu = timed(lambda: core.estimate(rig, detections, method=method, config=config))
            samples[label].append((wall, cpu))
            errors[label] = mpjpe_mm(poses, truth)
            print(f"  rep {rep} {label:45s} {wall:6.2f} s wall {cpu:6.2f} s CPU {errors[label]:.3f} mm", file=sys.stderr)
    return [
        {
            "label": label,
            "wall_s": float(np.median([w for w, _ in samples[label]])),
            "cpu_s": float(np.median([c for _, c in samples[label]])),
            "mpjpe_mm": errors[label],
        }
        for label, *_ in runs
    ]


# --variants: batch configurations scored on L1 besides the defaults (what else the solver
# takes: heavy-tailed temporal kernels, constant position, another kernel, the single-view
# options, no palm prior, covariances).
VARIANTS = (
    {"temporal_kernel": "student_t"},
    {"temporal_kernel": "mixture"},
    {"motion_model": "constant_position"},
    {"robust_kernel": "cauchy"},
    {"single_view_bridge_frames": 0},
    {"single_view_end_frames": 3},
    {"shape_prior": False},
    {"compute_covariance": True},
)


def level_rows(cores: list[Core], packages: list[str], levels: list[str], frames: int, variants=()) -> list[dict]:
    """Batch on each simulated level (and on L1 with each of ``variants``' config changes), each
    package on its own simulator's recording (same seed); with the largest difference of the
    two estimates' joints (and covariances, where computed)."""
    rows = []
    for name, changes in [(name, {}) for name in levels] + [("L1", changes) for changes in variants]:
        label = ", ".join([name] + [f"{field}={value}" for field, value in changes.items()])
        row = {"level": label}
        estimates = []
        for core, package in zip(cores, packages):
            simulation = importlib.import_module(f"{package}.simulation")
            evaluate = importlib.import_module(f"{package}.metrics").evaluate
            seq = simulation.simulate_operating_room(name, frames, seed=0)
            config = core.config(**changes)
            poses, wall, cpu = timed(lambda: core.estimate(seq.rig, seq.detections, method="batch", config=config))
            row[core.label] = (evaluate(poses, seq.truth_poses())["mpjpe_mm"], wall, cpu)
            estimates.append(poses)
            print(f"  {label} {core.label:20s} {row[core.label][0]:.6f} mm {wall:6.2f} s wall {cpu:6.2f} s CPU", file=sys.stderr)
        old, new = estimates
        row["joints_mm"] = float(np.nanmax(np.abs(new.joints - old.joints))) * 1000
        if new.covariance is not None:
            row["covariance_rel"] = float(np.nanmax(np.abs(new.covariance - old.covariance)) / np.nanmax(np.abs(old.covariance)))
        rows.append(row)
    return rows


def render(
    speed: list[dict], levels: list[dict], cores: list[Core], frames: int, reps: int, command: str, loads: tuple[float, float],
    others: list[Core] = (),
) -> str:
    baseline, tree = (core.label for core in cores)
    reference = speed[0]
    lines = ["## Batch speed against the reference optimiser", ""]
    threads = os.environ.get("OPENBLAS_NUM_THREADS")
    lines.append(
        f"Command: `{f'OPENBLAS_NUM_THREADS={threads} ' if threads else ''}{command}` ({machine()}; load average "
        f"{loads[0]:.1f} before, {loads[1]:.1f} after). {frames} frames x 12 cameras x 2 hands, bench_core.py's recording; "
        f"medians of {reps} alternating repetitions of each whole `estimate()` call. CPU is this process's "
        "(the 2-worker row's solves run in its workers, so its CPU is not comparable). Batch's window "
        "is 300 frames by default: one window, one process."
    )
    lines += ["", "| method | wall s | CPU s | wall / reference's | MPJPE mm | MPJPE / reference's |", "|---|---:|---:|---:|---:|---:|"]
    for row in speed:
        lines.append(
            f"| {row['label']} | {row['wall_s']:.2f} | {row['cpu_s']:.2f} | {row['wall_s'] / reference['wall_s']:.2f} | "
            f"{row['mpjpe_mm']:.3f} | {row['mpjpe_mm'] / reference['mpjpe_mm']:.2f} |"
        )
    batch = speed[1]
    met = batch["wall_s"] <= reference["wall_s"] and batch["mpjpe_mm"] <= 0.5 * reference["mpjpe_mm"]
    old = next(row for row in speed if row["label"].endswith(baseline))
    lines += [
        "",
        f"Target (batch wall time at most 1.0x the reference's, MPJPE at most half): **{'met' if met else 'missed'}** "
        f"({batch['wall_s'] / reference['wall_s']:.2f}x, MPJPE {batch['mpjpe_mm'] / reference['mpjpe_mm']:.2f}x). "
        + " ".join(
            f"Batch against {row['label'][len('batch, '):]}: {batch['wall_s'] / row['wall_s']:.2f}x its wall time, "
            f"{batch['cpu_s'] / row['cpu_s']:.2f}x its CPU time."
            for row in [old] + [row for row in speed if any(row["label"].endswith(core.label) for core in others)]
        ),
    ]
    if levels:
        lines += ["", f"### Batch at every level ({frames} frames, seed 0)", ""]
        lines += [
            f"| level | MPJPE mm, {baseline} | MPJPE mm, {tree} | difference mm | largest joint difference mm | wall s, {baseline} | wall s, {tree} | CPU s, {baseline} | CPU s, {tree} |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for row in levels:
            (e0, w0, c0), (e1, w1, c1) = row[baseline], row[tree]
            joints = f"{row['joints_mm']:.1e}" + (f" (covariance {row['covariance_rel']:.1e} relative)" if "covariance_rel" in row else "")
            lines.append(f"| {row['level']} | {e0:.3f} | {e1:.3f} | {e1 - e0:+.1e} | {joints} | {w0:.2f} | {w1:.2f} | {c0:.2f} | {c1:.2f} |")
        worse = [row["level"] for row in levels if round(row[tree][0], 3) > round(row[baseline][0], 3)]
        lines += ["", "Accuracy equal or better on every level: " + ("**yes**." if not worse else f"**no** ({', '.join(worse)})")]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, help="git revision whose batch to compare with")
    parser.add_argument("--also", nargs="*", default=[], metavar="REVISION", help="more revisions whose batch to time beside (speed rows only)")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--levels", nargs="*", default=list(LEVEL_NAMES), choices=LEVEL_NAMES, help="levels to score (none: skip)")
    parser.add_argument("--variants", action="store_true", help="also score L1 under each of VARIANTS' config changes")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    if args.reps < 1 or args.frames < 10:
        parser.error("--reps must be at least 1 and --frames at least 10")
    command = command_line()
    if args.baseline in args.also:
        parser.error("--also lists the --baseline revision")
    loaded = os.getloadavg()[0]
    cores = [load_baseline(args.baseline), Core("this tree", "handgraph.estimators")]
    others = [load_baseline(revision, f"handgraph_baseline{i + 2}") for i, revision in enumerate(args.also)]
    packages = ["handgraph_baseline.estimators", "handgraph.estimators"]
    speed = speed_rows(cores, args.frames, args.reps, others)
    levels = level_rows(cores, packages, args.levels, args.frames, VARIANTS if args.variants else ())
    section = render(speed, levels, cores, args.frames, args.reps, command, (loaded, os.getloadavg()[0]), others)
    print(section)
    if not args.no_write:
        write_section("bench_batch_speed", section)


if __name__ == "__main__":
    main()
