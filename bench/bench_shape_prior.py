"""The bone-length and palm priors' strength against batch MPJPE (issue 12, deliverable 2).

Batch, with its learnt motion noise (the default), on the scenes of bench_motion_noise.py (L0-L2
at half, their own and twice their speed, and the detector variants), with ``bone_sigma`` and
``palm_sigma`` both at each value of a sweep. It prints, and writes to docs/benchmarks.md, the
MPJPE of each and each value's ratio to the default's (4 mm).

    python bench/bench_shape_prior.py --frames 150
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_motion_noise import SPEEDS, mpjpe_mm, scenes  # noqa: E402
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig  # noqa: E402
from handgraph.estimators.methods import estimate  # noqa: E402

SIGMAS_MM = (2.0, 4.0, 8.0)
DEFAULT_MM = EstimatorConfig().bone_sigma * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    started = time.perf_counter()
    rows = []
    for name, sequence in scenes(("L0", "L1", "L2"), SPEEDS, args.frames, args.seed, detectors=True):
        errors = {}
        for sigma_mm in SIGMAS_MM:
            config = EstimatorConfig(bone_sigma=sigma_mm / 1000, palm_sigma=sigma_mm / 1000)
            errors[sigma_mm] = mpjpe_mm(estimate(sequence.rig, sequence.detections, "batch", config), sequence.truth)
        rows.append((name, errors))
        print(f"{name:20s} " + "  ".join(f"{s:g} mm: {e:.3f}" for s, e in errors.items()), flush=True)
    head = "| scene | " + " | ".join(f"{s:g} mm" for s in SIGMAS_MM) + " | " + " | ".join(f"{s:g} / {DEFAULT_MM:g}" for s in SIGMAS_MM if s != DEFAULT_MM) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(SIGMAS_MM) - 1)]
    for name, errors in rows:
        ratios = [errors[s] / errors[DEFAULT_MM] for s in SIGMAS_MM if s != DEFAULT_MM]
        lines.append(f"| {name} | " + " | ".join(f"{errors[s]:.2f}" for s in SIGMAS_MM) + " | " + " | ".join(f"{r:.3f}" for r in ratios) + " |")
    ratios = {s: np.array([errors[s] / errors[DEFAULT_MM] for _, errors in rows]) for s in SIGMAS_MM if s != DEFAULT_MM}
    summary = "; ".join(f"{s:g} mm against {DEFAULT_MM:g} mm: ratio {r.min():.3f} to {r.max():.3f}, mean {r.mean():.3f}" for s, r in ratios.items())
    table = "\n".join(lines)
    print("\n" + table + "\n\n" + summary + f"\n{time.perf_counter() - started:.0f} s")
    if args.no_write:
        return
    body = (
        "## Bone-length and palm prior strength\n\n"
        f"`{command_line()}` on {machine()}: {args.frames} frames per scene, seed {args.seed}, the scenes of "
        "bench_motion_noise.py; batch with its learnt motion noise, `bone_sigma` and `palm_sigma` both at each value. "
        "MPJPE (mm), and each value's ratio to the default's:\n\n" + table + f"\n\n{summary}."
    )
    write_section("bench_shape_prior", body)


if __name__ == "__main__":
    main()
