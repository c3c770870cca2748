"""The motion noise learnt from the data against a sweep of fixed values (issue 12).

For each simulated scene (L0, L1, L2, each at its own speed and at half and twice that speed:
``simulate_operating_room(speed=...)``), batch (constant velocity: sigma_acceleration) and incremental (constant
position: sigma_velocity) run with every fixed sigma of a sweep and with the sigma learnt per
hand (motion_noise.py). It prints, and writes to docs/benchmarks.md, the learnt values, the MPJPE
of each, the best fixed value, and whether learnt is within 5% of the best and no worse than
today's default.

    python bench/bench_motion_noise.py           # the full sweep (about 20 minutes on 2 cores)
    python bench/bench_motion_noise.py --quick   # fewer frames, scenes and values (no write)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import DEFAULT_SIGMA_ACCELERATION, DEFAULT_SIGMA_VELOCITY, EstimatorConfig  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.simulation import simulate_operating_room  # noqa: E402

# What each method sweeps: its motion model's field, the fixed values and today's default.
SWEEPS = {
    "batch": ("sigma_acceleration", (0.5, 1.0, 2.0, 3.5, 5.0, 10.0, 20.0, 50.0), DEFAULT_SIGMA_ACCELERATION),
    "incremental": ("sigma_velocity", (0.05, 0.1, 0.2, 0.35, 0.5, 1.0, 2.0), DEFAULT_SIGMA_VELOCITY),
}
QUICK_SWEEPS = {
    "batch": ("sigma_acceleration", (1.0, 2.0, 5.0, 20.0), DEFAULT_SIGMA_ACCELERATION),
    "incremental": ("sigma_velocity", (0.1, 0.2, 0.5, 2.0), DEFAULT_SIGMA_VELOCITY),
}
SPEEDS = {"slower": 0.5, "as level": 1.0, "faster": 2.0}
TARGET = 1.05  # learnt within 5% of the best fixed value


def mpjpe_mm(poses, truth: np.ndarray) -> float:
    error = np.linalg.norm(poses.joints - truth, axis=-1) * 1000
    mask = poses.valid & np.isfinite(error)
    return float(error[mask].mean())


def scene(level_name: str, speed: float, frames: int, seed: int):
    return simulate_operating_room(level_name, frames=frames, seed=seed, speed=speed)


def run_scene(sequence, method: str, sweep) -> dict:
    field, values, default = sweep
    fixed = {}
    for value in values:
        poses = estimate(sequence.rig, sequence.detections, method, EstimatorConfig(**{field: value}))
        fixed[value] = mpjpe_mm(poses, sequence.truth)
    if default not in fixed:
        poses = estimate(sequence.rig, sequence.detections, method, EstimatorConfig(**{field: default}))
        fixed[default] = mpjpe_mm(poses, sequence.truth)
    poses = estimate(sequence.rig, sequence.detections, method, EstimatorConfig(**{field: None}))
    best = min(fixed, key=fixed.get)
    return {
        "learnt_sigmas": poses.info["motion_sigmas"],
        "learnt": mpjpe_mm(poses, sequence.truth),
        "fixed": fixed,
        "best": best,
        "default": fixed[default],
    }


def table(method: str, sweep, rows: dict) -> str:
    field, values, default = sweep
    head = f"| scene | learnt {field} (per hand) | learnt MPJPE | best fixed (MPJPE) | default {default:g} | learnt / best | met |"
    lines = [head, "|" + "---|" * 7]
    for name, r in rows.items():
        ratio = r["learnt"] / r["fixed"][r["best"]]
        met = ratio <= TARGET and r["learnt"] <= r["default"]
        sigmas = ", ".join(f"{s:.3g}" for s in r["learnt_sigmas"])
        lines.append(
            f"| {name} | {sigmas} | {r['learnt']:.2f} mm | {r['best']:g} ({r['fixed'][r['best']]:.2f} mm) "
            f"| {r['default']:.2f} mm | {ratio:.3f} | {'yes' if met else 'no'} |"
        )
    sweep_head = "| scene | " + " | ".join(f"{v:g}" for v in values) + " |"
    lines += ["", f"MPJPE (mm) of each fixed {field}:", "", sweep_head, "|" + "---|" * (len(values) + 1)]
    for name, r in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{r['fixed'][v]:.2f}" for v in values) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="100 frames, L0 and L1 at two speeds, fewer values; no write")
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    frames = args.frames or (100 if args.quick else 300)
    levels = ("L0", "L1") if args.quick else ("L0", "L1", "L2")
    speeds = {k: v for k, v in SPEEDS.items() if not args.quick or k != "slower"}
    sweeps = QUICK_SWEEPS if args.quick else SWEEPS
    started = time.perf_counter()
    results = {method: {} for method in sweeps}
    for level_name in levels:
        for variant, speed in speeds.items():
            sequence = scene(level_name, speed, frames, args.seed)
            name = f"{level_name} {variant}"
            for method, sweep in sweeps.items():
                results[method][name] = run_scene(sequence, method, sweep)
                r = results[method][name]
                print(f"{method:12s} {name:12s} learnt {r['learnt_sigmas']} -> {r['learnt']:.2f} mm; best fixed "
                      f"{r['best']:g} {r['fixed'][r['best']]:.2f} mm; default {r['default']:.2f} mm", flush=True)
    sections = []
    for method, sweep in sweeps.items():
        sections.append(f"**{method}** ({sweep[0]}):\n\n" + table(method, sweep, results[method]))
        print("\n" + sections[-1])
    met = all(
        r["learnt"] / r["fixed"][r["best"]] <= TARGET and r["learnt"] <= r["default"] for rows in results.values() for r in rows.values()
    )
    print(f"\ntarget met on every scene and method: {met}; {time.perf_counter() - started:.0f} s")
    if args.quick or args.no_write:
        return
    body = (
        "## Motion noise learnt from the data\n\n"
        f"`{command_line()}` on {machine()}: {frames} frames per scene, seed {args.seed}, the operating-room "
        "simulator at L0-L2, each at its own speed and at half (`slower`) and twice (`faster`) that "
        "(`simulate_operating_room(speed=...)`). Learnt: the config's sigma null, learnt per hand by the marginal likelihood "
        "of the motion model on the robust-DLT tracks (docs/estimation.md). Target: learnt MPJPE within 5% "
        "of the sweep's best and no worse than the default.\n\n" + "\n\n".join(sections)
        + f"\n\nTarget met on every scene and method: **{'yes' if met else 'no'}**."
    )
    write_section("bench_motion_noise", body)


if __name__ == "__main__":
    main()
