"""The motion-noise learner's cost against a git revision's, side by side in one run.

Each scene of bench_motion_noise.py is simulated and triangulated once (the working tree's
prepare_recording); then the revision's and the working tree's ``hand_motion_sigmas`` learn
every hand's sigma from the same DLT tracks, in alternating repetitions: batch's
sigma_acceleration (cross-validated) and a stream's sigma_velocity fit (the likelihood, on all
the frames, as a stream's last warm-up fit). It prints the CPU seconds per hand of each and the
largest relative difference between their learnt values, and writes them to docs/benchmarks.md.

    python bench/bench_motion_learner.py --baseline 6b11142 [--frames 300] [--reps 2] [--no-write]
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_motion_noise import scenes  # noqa: E402
from compare_core import BASELINE_PACKAGE, load_baseline  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators import motion_noise  # noqa: E402
from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.prepare import prepare_recording  # noqa: E402

LEVELS = ("L0", "L1", "L2")
SPEEDS = {"slower": 0.5, "as level": 1.0, "faster": 2.0}


def batch_sigmas(module, config_class, hand_tracks) -> np.ndarray:
    """[H] batch's learnt sigma_acceleration (cross-validated)."""
    return module.hand_motion_sigmas(*hand_tracks, "constant_velocity", config_class(sigma_acceleration=None))


def stream_sigmas(module, config_class, hand_tracks) -> np.ndarray:
    """[H] a stream's sigma_velocity fit (the likelihood) on all the frames."""
    points, valid, times, links, present = hand_tracks
    model = "constant_position"
    return np.array([
        module.learn_motion_sigma(points[:, h], valid[:, h], times, links[:, h], present[:, h], model, module.DEFAULT_SIGMA[model], module.sigma_bounds(model))
        for h in range(present.shape[1])
    ])


LEARNT = (("batch sigma_acceleration", batch_sigmas), ("stream sigma_velocity", stream_sigmas))


def tracks(frames: int, seed: int) -> dict:
    """{scene: (points, valid, times, links, present)} the robust DLT of every scene."""
    out = {}
    for name, sequence in scenes(LEVELS, SPEEDS, frames, seed, detectors=True):
        prepared = prepare_recording(sequence.rig, sequence.detections, EstimatorConfig(sigma_acceleration=5.0))
        tri = prepared.triangulation
        times = np.array([frame.time for frame in sequence.detections])
        out[name] = (tri.points, tri.valid, times, prepared.links, prepared.present)
    return out


def learn(module, config_class, data: dict, learner) -> tuple[float, dict]:
    """(CPU seconds, {scene: [H] sigmas}) of one package's learner over every scene."""
    started = time.process_time()
    sigmas = {name: learner(module, config_class, hand_tracks) for name, hand_tracks in data.items()}
    return time.process_time() - started, sigmas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, help="the git revision to compare against")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    baseline = load_baseline(args.baseline)
    packages = {
        f"baseline `{args.baseline}`": (importlib.import_module(f"{BASELINE_PACKAGE}.estimators.motion_noise"), baseline.config),
        "working tree": (motion_noise, EstimatorConfig),
    }
    data = tracks(args.frames, args.seed)
    hands = sum(hand_tracks[0].shape[1] for hand_tracks in data.values())
    rows = []
    for what, learner in LEARNT:
        seconds = {label: [] for label in packages}
        learnt = {}
        for _ in range(args.reps):
            for label, (module, config_class) in packages.items():
                spent, learnt[label] = learn(module, config_class, data, learner)
                seconds[label].append(spent / hands)
        (base_label, base), (tree_label, tree) = seconds.items()
        difference = max(
            float(np.max(np.abs(learnt[tree_label][name] / learnt[base_label][name] - 1.0))) for name in data
        )
        rows.append((what, np.median(base), np.median(tree), difference))
        print(f"{what}: {np.median(base):.3f} s -> {np.median(tree):.3f} s per hand; learnt values differ by at most {difference:.2%}", flush=True)
    if args.no_write:
        return
    base_label = next(iter(packages))
    lines = [
        f"| learnt | {base_label} CPU s per hand | working tree CPU s per hand | ratio | largest difference of the learnt values |",
        "|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {what} | {b:.3f} | {t:.3f} | **{t / b:.2f}** | {d:.2%} |" for what, b, t, d in rows]
    body = (
        "## The motion-noise learner's cost\n\n"
        f"`{command_line()}` on {machine()}: the {len(data)} scenes of bench_motion_noise.py at {args.frames} frames "
        f"({hands} hands), each triangulated once; the revision's and the working tree's learners alternate on the same "
        f"DLT tracks, {args.reps} repetitions, medians of the CPU time per hand.\n\n" + "\n".join(lines)
    )
    write_section("bench_motion_learner", body)


if __name__ == "__main__":
    main()
