"""A stream's per-frame cost with its motion noise learnt (the default) beside a fixed one.

bench_core.py's recording (12 cameras x 2 hands, 2 px noise, 3% outliers, 5% dropouts), 600
frames through an IncrementalSmoother with the default config (sigma_velocity learnt over the
warm-up: fits after 30, 90 and 300 frames) and with sigma_velocity 0.5, alternating ``--rounds``
times; per frame the quicker round's CPU time (time.process_time). It prints, and writes to
docs/benchmarks.md, the percentiles before and after the warm-up and the fit frames' times.

    python bench/bench_stream_warmup.py [--frames 600] [--rounds 2] [--no-write]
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
from handgraph.estimators.incremental import MOTION_REFITS, IncrementalSmoother  # noqa: E402
from handgraph.estimators.simulation import hand_motion, observe, ring_rig  # noqa: E402

NOISE = dict(noise_px=2.0, outlier_fraction=0.03, dropout=0.05)  # as bench_core.py
CONFIGS = {"learnt (default)": EstimatorConfig(), "fixed 0.5 m/s": EstimatorConfig(sigma_velocity=0.5)}


def frame_ms(rig, detections, config) -> np.ndarray:
    """[T] CPU milliseconds of each ``add``."""
    smoother = IncrementalSmoother(rig, config, detections.hands)
    out = []
    for i in range(len(detections)):
        frame = detections.frame(i)
        started = time.process_time()
        smoother.add(frame)
        out.append((time.process_time() - started) * 1e3)
    return np.array(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    rig = ring_rig(12)
    detections = observe(rig, hand_motion(args.frames, seed=0), seed=0, **NOISE)
    fits = [k * EstimatorConfig().bone_warmup_frames for k in MOTION_REFITS]
    warm = fits[-1]
    rounds = {label: [] for label in CONFIGS}
    for _ in range(args.rounds):
        for label, config in CONFIGS.items():
            rounds[label].append(frame_ms(rig, detections, config))
    lines = [
        f"| config | frames 100-{warm - 1} p50 / p99 ms | frames {warm}-{args.frames - 1} p50 / p99 ms | frames {', '.join(map(str, fits))} ms |",
        "|---|---:|---:|---:|",
    ]
    for label, runs in rounds.items():
        ms = np.min(runs, axis=0)
        before, after = ms[100:warm], ms[warm:]
        at_fits = ", ".join(f"{ms[f - 1]:.1f}" for f in fits)  # the fit runs in the add of the f-th frame
        lines.append(
            f"| {label} | {np.percentile(before, 50):.2f} / {np.percentile(before, 99):.2f} "
            f"| {np.percentile(after, 50):.2f} / {np.percentile(after, 99):.2f} | {at_fits} |"
        )
    print("\n".join(lines))
    if args.no_write:
        return
    body = (
        "## A stream's cost with its motion noise learnt\n\n"
        f"`{command_line()}` on {machine()}: bench_core.py's recording (12 cameras x 2 hands), {args.frames} frames, "
        f"CPU time per frame, the quicker of {args.rounds} alternating rounds frame by frame. The learnt sigma is fitted in "
        f"the {', '.join(map(str, fits))}th adds and frozen after; the ranges count frames from 0, so the last fit's "
        "frame is the first range's last. The fits' frames are the only ones it costs: the 300-frame fit takes one "
        "frame past a 30 fps interval (33 ms).\n\n" + "\n".join(lines)
    )
    write_section("bench_stream_warmup", body)


if __name__ == "__main__":
    main()
