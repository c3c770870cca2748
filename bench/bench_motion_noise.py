"""The motion noise learnt from the data against a sweep of fixed values (issue 12).

For each simulated scene (L0, L1, L2, each at its own speed and at half and twice that speed:
``simulate_operating_room(speed=...)``; and, lest the method fit our simulator, L1 and L2 with
another detector: twice or half the pixel noise, five times the gross outliers), batch (constant velocity: sigma_acceleration) and incremental (constant
position: sigma_velocity) run with every fixed sigma of a sweep and with the sigma learnt per
hand (motion_noise.py). It prints, and writes to docs/benchmarks.md, the learnt values, the MPJPE
of each, the best fixed value, and whether learnt is within 5% of the best and no worse than
the old fixed default (5 m/s^2 and 0.5 m/s; both are learnt by default now).

    python bench/bench_motion_noise.py           # the full sweep (about 20 minutes on 2 cores)
    python bench/bench_motion_noise.py --methods batch --frames 150   # batch alone, shorter scenes
    python bench/bench_motion_noise.py --quick   # fewer frames, scenes and values (no write)
    python bench/bench_motion_noise.py --methods batch --frames 150 --seeds 0 1 2   # each scene at 3 seeds
    python bench/bench_motion_noise.py --methods batch --frames 150 --values 5 --baseline main   # the learnt
        # rows with a revision's learner beside this tree's (prints only)
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_core import BASELINE_PACKAGE, load_baseline  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators import prepare  # noqa: E402
from handgraph.estimators.config import DEFAULT_SIGMA_ACCELERATION, DEFAULT_SIGMA_VELOCITY, EstimatorConfig  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402
from handgraph.estimators.simulation import level, simulate_operating_room  # noqa: E402

# What each method sweeps: its motion model's field, the fixed values and today's default.
SWEEPS = {
    "batch": ("sigma_acceleration", (0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0), DEFAULT_SIGMA_ACCELERATION),
    "incremental": ("sigma_velocity", (0.05, 0.1, 0.2, 0.35, 0.5, 1.0, 2.0), DEFAULT_SIGMA_VELOCITY),
}
QUICK_SWEEPS = {
    "batch": ("sigma_acceleration", (1.0, 2.0, 5.0, 20.0), DEFAULT_SIGMA_ACCELERATION),
    "incremental": ("sigma_velocity", (0.1, 0.2, 0.5, 2.0), DEFAULT_SIGMA_VELOCITY),
}
SPEEDS = {"slower": 0.5, "as level": 1.0, "faster": 2.0}
# Other detectors than the levels' (at the level's speed): name, level, DetectorModel changes.
DETECTOR_VARIANTS = (
    ("L1 2x pixel noise", "L1", {"noise_px": 10.0}),
    ("L1 5x outliers", "L1", {"gross_rate": 0.05}),
    ("L2 half pixel noise", "L2", {"noise_px": 2.5}),
)
TARGET = 1.05  # learnt within 5% of the best fixed value


def mpjpe_mm(poses, truth: np.ndarray) -> float:
    error = np.linalg.norm(poses.joints - truth, axis=-1) * 1000
    mask = poses.valid & np.isfinite(error)
    return float(error[mask].mean())


def scenes(levels, speeds, frames: int, seed: int, detectors: bool):
    """(name, sequence) of every scene: each level at each speed, then the detector variants."""
    for level_name in levels:
        for variant, speed in speeds.items():
            yield f"{level_name} {variant}", simulate_operating_room(level_name, frames=frames, seed=seed, speed=speed)
    for name, level_name, changes in DETECTOR_VARIANTS if detectors else ():
        spec = level(level_name)
        spec = dataclasses.replace(spec, detector=dataclasses.replace(spec.detector, **changes))
        yield name, simulate_operating_room(spec, frames=frames, seed=seed)


@contextlib.contextmanager
def learner(hand_motion_sigmas):
    """Batch's preparation learning its motion sigmas with ``hand_motion_sigmas`` (another
    revision's motion_noise.hand_motion_sigmas), the rest of the estimator this tree's."""
    own = prepare.hand_motion_sigmas
    prepare.hand_motion_sigmas = hand_motion_sigmas
    try:
        yield
    finally:
        prepare.hand_motion_sigmas = own


def run_scene(sequence, method: str, sweep, baseline=None) -> dict:
    """The sweep's MPJPE, the learnt sigmas and their MPJPE; with ``baseline`` (a revision's
    hand_motion_sigmas) also the learnt row with that learner ("baseline_sigmas", "baseline")."""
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
    row = {
        "learnt_sigmas": poses.info["motion_sigmas"],
        "learnt": mpjpe_mm(poses, sequence.truth),
        "fixed": fixed,
        "best": best,
        "default": fixed[default],
    }
    if baseline is not None:
        with learner(baseline):
            poses = estimate(sequence.rig, sequence.detections, method, EstimatorConfig(**{field: None}))
        row.update(baseline_sigmas=poses.info["motion_sigmas"], baseline=mpjpe_mm(poses, sequence.truth))
    return row


def table(method: str, sweep, rows: dict) -> str:
    field, values, default = sweep
    head = f"| scene | learnt {field} (per hand) | learnt MPJPE | best fixed (MPJPE) | fixed {default:g} (old default) | learnt / best | met |"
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
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="several seeds, each scene at each (rows named 'scene, seed N'); overrides --seed")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--methods", nargs="+", choices=tuple(SWEEPS), default=tuple(SWEEPS), help="which methods to sweep (default: both)")
    parser.add_argument("--scenes", nargs="+", default=None, help="only these scenes, by name (e.g. 'L2 faster'); implies --no-write")
    parser.add_argument("--values", nargs="+", type=float, default=None, help="only these fixed values (and the old default); implies --no-write")
    parser.add_argument("--baseline", default=None, help="a git revision: the learnt rows also with its motion-noise learner (4 decimals); implies --no-write")
    args = parser.parse_args()
    baseline = None
    if args.baseline:
        load_baseline(args.baseline)
        baseline = importlib.import_module(f"{BASELINE_PACKAGE}.estimators.motion_noise").hand_motion_sigmas
    frames = args.frames or (100 if args.quick else 300)
    levels = ("L0", "L1") if args.quick else ("L0", "L1", "L2")
    speeds = {k: v for k, v in SPEEDS.items() if not args.quick or k != "slower"}
    sweeps = {method: sweep for method, sweep in (QUICK_SWEEPS if args.quick else SWEEPS).items() if method in args.methods}
    if args.values:
        sweeps = {method: (field, tuple(args.values), default) for method, (field, _, default) in sweeps.items()}
    started = time.perf_counter()
    seeds = args.seeds or [args.seed]
    results = {method: {} for method in sweeps}
    for seed, (name, sequence) in ((seed, scene) for seed in seeds for scene in scenes(levels, speeds, frames, seed, detectors=not args.quick)):
        if args.scenes and name not in args.scenes:
            continue
        row = name if len(seeds) == 1 else f"{name}, seed {seed}"
        for method, sweep in sweeps.items():
            results[method][row] = run_scene(sequence, method, sweep, baseline)
            r = results[method][row]
            print(f"{method:12s} {row:28s} learnt {r['learnt_sigmas']} -> {r['learnt']:.4f} mm; best fixed "
                  f"{r['best']:g} {r['fixed'][r['best']]:.4f} mm; fixed {sweep[2]:g} {r['default']:.4f} mm", flush=True)
            if baseline is not None:
                print(f"{'':12s} {row:28s} {args.baseline}'s learner {r['baseline_sigmas']} -> {r['baseline']:.4f} mm "
                      f"(this tree's {100 * (r['learnt'] / r['baseline'] - 1):+.3f}%)", flush=True)
    sections = []
    for method, sweep in sweeps.items():
        sections.append(f"**{method}** ({sweep[0]}):\n\n" + table(method, sweep, results[method]))
        print("\n" + sections[-1])
    met = all(
        r["learnt"] / r["fixed"][r["best"]] <= TARGET and r["learnt"] <= r["default"] for rows in results.values() for r in rows.values()
    )
    print(f"\ntarget met on every scene and method: {met}; {time.perf_counter() - started:.0f} s")
    if args.quick or args.no_write or args.scenes or args.values or args.baseline:
        return
    body = (
        "## Motion noise learnt from the data\n\n"
        f"`{command_line()}` on {machine()}: {frames} frames per scene, seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}, the operating-room "
        "simulator at L0-L2, each at its own speed and at half (`slower`) and twice (`faster`) that "
        "(`simulate_operating_room(speed=...)`), then L1 and L2 with other detectors (`DETECTOR_VARIANTS`). Learnt: the "
        "config's sigma null (batch's default), per hand: batch by cross-validation on held-out DLT points after a "
        "Student-t fit of the DLT noise, streams by the marginal likelihood (docs/estimation.md). Target: learnt MPJPE "
        "within 5% of the sweep's best and no worse than the old fixed default.\n\n" + "\n\n".join(sections)
        + f"\n\nTarget met on every scene and method: **{'yes' if met else 'no'}**."
    )
    write_section("bench_motion_noise", body)


if __name__ == "__main__":
    main()
