"""Ablation of the factor graph's terms on simulated data: prints a table and writes its
section of docs/benchmarks.md.

    python bench/ablation_core.py [--no-write]

Each row adds one term to the one before: projections only, + temporal (constant velocity),
+ bone lengths, + palm-shape prior. Two rigs: 3 cameras with 4 px noise (where priors must
carry the estimate) and 12 cameras with 2 px noise and 3% outliers (where the views do).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import command_line, machine, write_section  # noqa: E402

from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.methods import estimate
from handgraph.estimators.simulation import hand_motion, observe, ring_rig

STEPS = [
    ("robust DLT (per frame)", None),
    ("projections only", dict(motion_model="none", bone_sigma=0.0, shape_prior=False)),
    ("+ temporal", dict(bone_sigma=0.0, shape_prior=False)),
    ("+ bone lengths", dict(shape_prior=False)),
    ("+ palm shape prior (default)", dict()),
]


def main() -> None:
    cases = [("3 cameras, 4 px", 3, dict(noise_px=4.0)), ("12 cameras, 2 px, 3% outliers", 12, dict(noise_px=2.0, outlier_fraction=0.03))]
    data = []
    for _, cameras, noise in cases:
        rig = ring_rig(cameras)
        truth = hand_motion(150, seed=5)
        data.append((rig, truth, observe(rig, truth, seed=5, **noise)))
    lines = [
        "## Ablation of the factor graph's terms",
        "",
        f"Command: `{command_line()}` ({machine()}). 150 simulated frames, two hands; batch solver; "
        "each row adds one term to the row before. MPJPE over the joints reported (coverage in brackets).",
        "",
        "| terms | " + " | ".join(name for name, _, _ in cases) + " |",
        "|---|" + "---:|" * len(cases),
    ]
    for label, changes in STEPS:
        cells = []
        for rig, truth, detections in data:
            if changes is None:
                poses = estimate(rig, detections, method="robust-dlt")
            else:
                poses = estimate(rig, detections, method="batch", config=EstimatorConfig(**changes))
            error = np.linalg.norm(poses.joints - truth, axis=-1)[poses.valid] * 1000
            cells.append(f"{error.mean():.2f} mm ({poses.valid.mean() * 100:.0f}%)")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    body = "\n".join(lines)
    print(body)
    if "--no-write" not in sys.argv:
        write_section("ablation_core", body)


if __name__ == "__main__":
    main()
