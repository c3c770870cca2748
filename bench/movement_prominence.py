"""How movement_minimum_prominence was chosen (docs/kinematics.md, "Prominent movement ends"): on
analytic minimum-jerk reaches with white noise, not on the simulator.

    python bench/movement_prominence.py                  # ~1 minute on 2 cores
    python bench/movement_prominence.py --seeds 8 --fractions 0 0.05

For each pair of reaches (there and back, 1 s rests; duration and distance below), each noise
level and each candidate fraction of the movement's peak speed, the wrist's whole-recording LDLJ
and SPARC over noisy copies (fixed seeds) against the clean reaches' own: the largest and the
mean absolute differences, and whether every copy counts the two movements. Fraction 0 makes every
speed minimum a movement's end (above the idle speed; below it every minimum is one anyway).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "estimators" / "kinematics"))
from kinematic_scenes import hand_poses, reaches  # noqa: E402

from handgraph.estimators.kinematics import KinematicsConfig, kinematics  # noqa: E402

REACHES = ((1.0, 0.3), (2.0, 0.1), (4.0, 0.3))  # (duration s, distance m)
NOISE_M = (0.0003, 0.001)
FPS = 30.0


def whole_recording(wrist: np.ndarray, fraction: float) -> tuple[float, float, float]:
    """(movement_count, ldlj, sparc) of the wrist over the whole recording."""
    rows = kinematics(hand_poses(wrist, fps=FPS), KinematicsConfig(resamples=0, movement_minimum_prominence=fraction)).rows
    end = max(r.window_end_s for r in rows)
    found = {r.metric: r.value for r in rows if r.point == "wrist" and r.window_start_s == rows[0].window_start_s and r.window_end_s == end}
    return found["movement_count"], found.get("ldlj", np.nan), found.get("sparc", np.nan)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=24)
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.0, 0.02, 0.05, 0.1])
    args = parser.parse_args()
    print("| reach | noise | fraction | both movements counted | LDLJ off: max, mean | SPARC off: max, mean |")
    print("|---|---|---:|---|---|---|")
    for duration, distance in REACHES:
        clean = reaches(2, FPS, distance=distance, duration_s=duration, rest_s=1.0)
        _, clean_ldlj, clean_sparc = whole_recording(clean, KinematicsConfig().movement_minimum_prominence)
        for sigma in NOISE_M:
            noisy = [clean + np.random.default_rng(seed).normal(0.0, sigma, clean.shape) for seed in range(args.seeds)]
            for fraction in args.fractions:
                found = np.array([whole_recording(wrist, fraction) for wrist in noisy])
                ldlj, sparc = np.abs(found[:, 1] - clean_ldlj), np.abs(found[:, 2] - clean_sparc)
                print(
                    f"| {duration:g} s, {100 * distance:g} cm | {1000 * sigma:g} mm | {fraction:g} | {'yes' if np.all(found[:, 0] == 2) else 'no'} "
                    f"| {np.nanmax(ldlj):.2f}, {np.nanmean(ldlj):.2f} | {np.nanmax(sparc):.3f}, {np.nanmean(sparc):.3f} |"
                )  # fmt: skip


if __name__ == "__main__":
    main()
