"""What iSAM2 does per frame of the 3-person, 12-camera stream, by motion prior and threshold.

bench_stream.py's crew stream (AssociatingSmoother on bench_association.py's ring, L1 motion
and detector, occlusion), with the learnt motion noise (the default) and with sigma_velocity
0.5 m/s, at each ``--thresholds`` (iSAM2's relinearisation threshold, m). Per frame, summed over
the hands' iSAM2 updates: the variables relinearised and re-eliminated (ISAM2Result), which
are deterministic, and the CPU time of the add and of the updates (time.process_time), which
is not (one pass each, the configurations in turn: compare the counts, read the times as a
rough guide). Frames from 10 on; the slowest frames are listed with their counts.

    python bench/bench_stream_work.py [--frames 300] [--thresholds 0.0005 0.002] [--no-write]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "bench"), str(ROOT / "tests" / "estimators")]
from multi_person import THREE_PEOPLE, observe_people, surgeons  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators import incremental  # noqa: E402
from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.multiperson import AssociatingSmoother  # noqa: E402
from handgraph.estimators.simulation import GOPRO_FOCAL_PX, GOPRO_SIZE, LEVELS, SITE, ring_rig  # noqa: E402

PRIORS = {"learnt (default)": {}, "fixed 0.5 m/s": {"sigma_velocity": 0.5}}


class _CountingISAM2:
    """An iSAM2 that keeps each update's ISAM2Result counts and CPU time in ``log``."""

    def __init__(self, isam, log: list):
        self._isam, self._log = isam, log

    def update(self, *args):
        started = time.process_time()
        result = self._isam.update(*args)
        self._log.append((result.getVariablesRelinearized(), result.getVariablesReeliminated(), time.process_time() - started))
        return result

    def __getattr__(self, name):
        return getattr(self._isam, name)


def per_frame(scene_frames, rig, config) -> np.ndarray:
    """[T, 4] per frame: add ms, update ms, variables relinearised, variables re-eliminated."""
    log: list = []
    new_isam = incremental.IncrementalSmoother._new_isam
    incremental.IncrementalSmoother._new_isam = lambda smoother: _CountingISAM2(new_isam(smoother), log)
    try:
        smoother, rows = AssociatingSmoother(rig, config), []
        for frame in scene_frames:
            log.clear()
            started = time.process_time()
            smoother.add(frame)
            added = time.process_time() - started
            counts = np.array(log).reshape(-1, 3).sum(axis=0)
            rows.append((added * 1e3, counts[2] * 1e3, counts[0], counts[1]))
    finally:
        incremental.IncrementalSmoother._new_isam = new_isam
    return np.array(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.0005, 0.002])
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    rig = ring_rig(12, radius=1.5, height=1.6, target=tuple(SITE), size=GOPRO_SIZE, focal_px=GOPRO_FOCAL_PX)
    level = LEVELS["L1"]
    scene = observe_people(surgeons(THREE_PEOPLE, args.frames, level.scene), level.detector, seed=15, occlude=True, rig=rig)
    lines = [
        "| motion prior | threshold mm | relinearised / frame | re-eliminated / frame | add p50 / p99 / max ms | update mean ms | slowest frames (index: ms, relinearised) |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for threshold in args.thresholds:
        for label, prior in PRIORS.items():
            rows = per_frame(scene.frames, rig, EstimatorConfig(relinearize_threshold=threshold, **prior))
            steady = rows[10:]
            slowest = ", ".join(f"{10 + i}: {steady[i, 0]:.0f}, {steady[i, 2]:.0f}" for i in np.argsort(steady[:, 0])[::-1][:3])
            lines.append(
                f"| {label} | {threshold * 1e3:g} | {steady[:, 2].mean():.0f} | {steady[:, 3].mean():.0f} | "
                f"{np.percentile(steady[:, 0], 50):.1f} / {np.percentile(steady[:, 0], 99):.1f} / {steady[:, 0].max():.1f} | "
                f"{steady[:, 1].mean():.1f} | {slowest} |"
            )
            print(lines[-1], flush=True)
    if args.no_write:
        return
    body = (
        "## A stream's per-frame work and its motion prior\n\n"
        f"`{command_line()}` on {machine()}: bench_stream.py's 3-person, 12-camera stream, {args.frames} frames, "
        "frames from 10 on; counts summed over the six hands' iSAM2 updates of a frame (deterministic), "
        "times one pass each on a shared machine (bench/bench_stream_work.py's docstring).\n\n" + "\n".join(lines)
    )
    write_section("bench_stream_work", body)


if __name__ == "__main__":
    main()
