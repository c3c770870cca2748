"""What batch's misses of the motion-metric targets are (docs/benchmarks.md, "Motion metrics at
seeds 0-2, before and after"): for each wrist of each level, where batch and the truth read the
segmentation's thresholds differently.

    python bench/kinematics_misses.py --seed 2 --poses-cache /tmp/kin      # the estimates of bench_kinematics
    python bench/kinematics_misses.py --levels L3 --seed 1

Per wrist it prints (only what differs):
- movement counts that differ, with each speed extremum that lies on either side of the start
  speed (peaks) or the end speed (dips) in truth and batch: a threshold straddle;
- movements counted alike whose bounds differ by more than 5 frames;
- the frames whose idle state differs, how many lie in the half window at a segment's ends (where
  the Savitzky-Golay fit is one-sided), and how far the two speeds are apart there.
Speeds are in cm/s. It reads and fills the same --poses-cache as bench/bench_kinematics.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from bench_kinematics import CONFIG, level_poses  # noqa: E402

from handgraph.estimators.kinematics import motion  # noqa: E402
from handgraph.estimators.kinematics.trajectory import point_track, poses_on_grid, runs, smoothing_window  # noqa: E402
from handgraph.estimators.simulation import CREW_LEVELS  # noqa: E402
from handgraph.estimators.types import hand_labels  # noqa: E402

WRIST = 0
BOUND_FRAMES = 5  # movement bounds further apart than this are reported


def straddles(truth: np.ndarray, batch: np.ndarray, threshold: float, peaks: bool) -> list[str]:
    """The speed extrema [N] (peaks or dips) of either where truth and batch lie on either side of
    ``threshold`` (m/s), as 'frame: truth / batch'."""
    found = []
    for i in range(1, len(truth) - 1):
        for speed in (truth, batch):
            window = speed[i - 1 : i + 2]
            if not np.all(np.isfinite(window)) or not np.isfinite(truth[i] + batch[i]):
                continue
            extremum = speed[i] >= window.max() if peaks else speed[i] <= window.min()
            if extremum and (truth[i] < threshold) != (batch[i] < threshold):
                found.append(f"{i}: {100 * truth[i]:.2f} / {100 * batch[i]:.2f}")
    return list(dict.fromkeys(found))


def wrist_report(truth_track, batch_track, dt: float) -> list[str]:
    """Lines on where the two wrists' segmentation and idle states differ."""
    lines = []
    ts, bs = truth_track.speed, batch_track.speed
    mt = motion.movements(ts, truth_track.in_segment, dt, CONFIG)
    mb = motion.movements(bs, batch_track.in_segment, dt, CONFIG)
    if len(mt) != len(mb):
        dips = straddles(ts, bs, CONFIG.movement_off_speed, peaks=False)
        peaks = straddles(ts, bs, CONFIG.movement_on_speed, peaks=True)
        lines.append(
            f"movements: truth {len(mt)}, batch {len(mb)}; dips across the end speed (frame: truth / batch) "
            f"{', '.join(dips) or 'none'}; peaks across the start speed {', '.join(peaks) or 'none'}"
        )
    else:
        moved = [(t, b) for t, b in zip(mt, mb) if max(abs(t[0] - b[0]), abs(t[1] - b[1])) > BOUND_FRAMES]
        if moved:
            lines.append("movement bounds (truth, batch): " + ", ".join(f"{tuple(map(int, t))} {tuple(map(int, b))}" for t, b in moved))
    both = truth_track.in_segment & batch_track.in_segment
    differ = np.flatnonzero(((ts < CONFIG.idle_speed) != (bs < CONFIG.idle_speed)) & both)
    if len(differ):
        half = smoothing_window(CONFIG, dt) // 2
        ends = [int(a) for a, b in runs(batch_track.in_segment) for a in (a, b - half)]
        at_ends = sum(any(0 <= i - e < half for e in ends) for i in differ)
        gap = 100 * np.max(np.abs(ts[differ] - bs[differ]))
        off = 100 * np.max(np.maximum(np.abs(ts[differ] - CONFIG.idle_speed), np.abs(bs[differ] - CONFIG.idle_speed)))
        lines.append(
            f"idle frames: truth {int(np.sum(ts[truth_track.in_segment] < CONFIG.idle_speed))}, batch "
            f"{int(np.sum(bs[batch_track.in_segment] < CONFIG.idle_speed))}; {len(differ)} differ, {at_ends} of them in a "
            f"segment's end half windows; speeds there up to {gap:.2f} apart and {off:.2f} from the idle speed"
        )  # fmt: skip
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levels", nargs="+", default=["L0", "L1", "L2", *CREW_LEVELS])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", type=Path, default=None, help="estimator config (TOML or JSON); default: the defaults")
    parser.add_argument("--poses-cache", type=Path, default=None, help="the folder of bench/bench_kinematics.py --poses-cache")
    args = parser.parse_args()
    for level in args.levels:
        truth, estimates, fps = level_poses(level, args.frames, args.seed, args.config, args.poses_cache)
        dt = 1.0 / fps
        on_grid = {name: poses_on_grid(poses, CONFIG) for name, poses in (("truth", truth), ("batch", estimates["batch"]))}
        for k, (slot, label) in enumerate(zip(truth.hands, hand_labels(truth.hands))):
            label = label if slot.person is None else f"p{slot.person} {label}"
            tracks = [point_track(g.joints[:, k, WRIST], g.measured[:, k, WRIST], dt, CONFIG) for g in on_grid.values()]
            for line in wrist_report(*tracks, dt):
                print(f"{level} {label}: {line}")


if __name__ == "__main__":
    main()
