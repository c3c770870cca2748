"""The estimation core against a git revision's, side by side in one run.

Absolute times on shared machines drift by tens of percent between minutes, so a change to
estimators/ is judged by ratios: the revision's whole `estimators` package (extracted with
`git archive` and imported under another name, so both live in one process) and the working
tree's run the same simulated recording with the same methods, in alternating repetitions,
and the medians are compared. Both packages simulate the recording with their own simulator
from the same seed; the accuracy figures, and whether the two estimates are bit for bit the
same, are printed beside the times, so a change that moved the numbers shows as well as one
that moved the speed.

    python bench/compare_core.py --baseline 168dffc [--cameras 12] [--frames 300] [--reps 3] [--no-write]
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402


REPO = Path(__file__).resolve().parents[1]
NOISE = dict(noise_px=2.0, outlier_fraction=0.03, dropout=0.05)  # as bench_core.py
WARMUP_FRAMES = 100  # bone-length warm-up and first re-roots, left out of the latency figures
BASELINE_PACKAGE = "handgraph_baseline"
METHODS = ("dlt", "robust-dlt", "batch", "incremental")


class Core:
    """One revision's estimators: its simulator, its entry point and its streaming smoother."""

    def __init__(self, label: str, package: str):
        self.label = label
        load = lambda name: importlib.import_module(f"{package}.{name}")  # noqa: E731
        self.simulation = load("simulation")
        self.config = load("config").EstimatorConfig
        self.incremental = load("incremental").IncrementalSmoother
        # The entry point was estimators/pipeline.py before it became methods.py.
        try:
            self.estimate = load("methods").estimate
        except ModuleNotFoundError:
            self.estimate = load("pipeline").estimate

    def recording(self, cameras: int, frames: int, seed: int):
        rig = self.simulation.ring_rig(cameras)
        truth = self.simulation.hand_motion(frames, seed=seed)
        return rig, truth, self.simulation.observe(rig, truth, seed=seed, **NOISE)


def load_baseline(revision: str, package: str = BASELINE_PACKAGE) -> Core:
    """The revision's estimators package, importable as ``package``.estimators (another name
    for each revision loaded beside it)."""
    root = Path(tempfile.mkdtemp(prefix="handgraph-baseline-"))
    archive = subprocess.run(
        ["git", "archive", f"--prefix={package}/", revision, "estimators"], cwd=REPO, check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    sys.path.insert(0, str(root))  # the package is a namespace package there
    return Core(f"baseline {revision}", f"{package}.estimators")


def mpjpe_mm(poses, truth) -> float:
    error = np.linalg.norm(poses.joints - truth, axis=-1) * 1000
    return float(error[poses.valid & np.isfinite(error)].mean())


def run_method(core: Core, recording, method: str) -> tuple[float, float, np.ndarray]:
    """(seconds, MPJPE mm, joints [T, H, 21, 3]) of one method over the whole recording."""
    rig, truth, detections = recording
    started = time.perf_counter()
    poses = core.estimate(rig, detections, method=method, config=core.config())
    return time.perf_counter() - started, mpjpe_mm(poses, truth), poses.joints


def stream_ms(core: Core, recording) -> np.ndarray:
    """Per-frame milliseconds of the streaming smoother, after its warm-up."""
    rig, _, detections = recording
    smoother = core.incremental(rig, core.config(), detections.hands)
    times = []
    for i in range(len(detections)):
        frame = detections.frame(i)
        started = time.perf_counter()
        smoother.add(frame)
        times.append(time.perf_counter() - started)
    return np.array(times[WARMUP_FRAMES:]) * 1000.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, help="git revision to compare with")
    parser.add_argument("--cameras", type=int, default=12)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--stream-frames", type=int, default=600)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()
    cores = [load_baseline(args.baseline), Core("working tree", "handgraph.estimators")]
    recordings = {core.label: core.recording(args.cameras, args.frames, args.seed) for core in cores}
    streams = {core.label: core.recording(args.cameras, args.stream_frames, args.seed + 7) for core in cores}
    for core in cores:  # warm imports and caches
        rig, truth, detections = recordings[core.label]
        core.estimate(rig, detections.slice(0, 5), method="batch", config=core.config())

    seconds = {(core.label, m): [] for core in cores for m in METHODS}
    accuracy: dict[tuple[str, str], float] = {}
    joints: dict[tuple[str, str], np.ndarray] = {}
    latency = {core.label: [] for core in cores}
    for rep in range(args.reps):
        for method in METHODS:
            for core in cores:
                wall, error, estimate = run_method(core, recordings[core.label], method)
                seconds[(core.label, method)].append(wall)
                accuracy[(core.label, method)], joints[(core.label, method)] = error, estimate
                print(f"rep {rep + 1} {method:12s} {core.label:20s}: {wall:.3f} s, MPJPE {error:.3f} mm", flush=True)
        for core in cores:
            ms = stream_ms(core, streams[core.label])
            latency[core.label].append((float(np.median(ms)), float(np.percentile(ms, 99))))
            print(f"rep {rep + 1} {'stream':12s} {core.label:20s}: p50 {latency[core.label][-1][0]:.2f} ms, p99 {latency[core.label][-1][1]:.2f} ms", flush=True)

    base, work = cores[0].label, cores[1].label
    rows = []
    for method in METHODS:
        b, w = np.median(seconds[(base, method)]), np.median(seconds[(work, method)])
        same = np.array_equal(joints[(base, method)], joints[(work, method)], equal_nan=True)
        rows.append(
            f"| {method} | {b:.3f} | {w:.3f} | **{w / b:.2f}** | {accuracy[(base, method)]:.3f} | {accuracy[(work, method)]:.3f} | {'yes' if same else 'no'} |"
        )
    for i, name in enumerate(("p50", "p99")):
        b = np.median([r[i] for r in latency[base]])
        w = np.median([r[i] for r in latency[work]])
        rows.append(f"| incremental per frame, {name} (ms) | {b:.2f} | {w:.2f} | **{w / b:.2f}** | | | |")
    table = "\n".join(rows)
    print(table)
    body = f"""
## The estimation core against a baseline revision

`{command_line()}` on {machine()}: {args.cameras} cameras x 2 hands, {args.frames} frames for the
methods and {args.stream_frames} for the per-frame latency (frames after the first {WARMUP_FRAMES}),
as bench_core.py (2 px noise, 3% outliers, 5% dropouts); the baseline's and the working tree's
estimators alternate, {args.reps} repetitions each; medians. Each package simulates the
recording with its own simulator from the same seed.

| method | baseline `{args.baseline}` s | working tree s | ratio | MPJPE mm, baseline | MPJPE mm, working tree | identical joints |
|---|---:|---:|---:|---:|---:|---|
{table}

A ratio within the spread between repetitions of one package is this machine's noise, not a change.
"""
    if not args.no_write:
        write_section("compare_core", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
