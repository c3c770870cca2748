"""`handgraph import-caliscope`: caliscope's MediaPipe Holistic detections as handgraph detections."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from handgraph.estimators.io import read_caliscope_holistic, read_rig, write_detections

from .errors import UsageError
from .outputs import check_output


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "import-caliscope",
        help="convert a caliscope detections_holistic.csv to handgraph detections",
        description="Convert caliscope's MediaPipe Holistic detections (long CSV) to handgraph detections.",
    )
    parser.add_argument("--csv", required=True, help="caliscope detections_holistic.csv")
    parser.add_argument("--rig", required=True, help="the recording's calibration (camera names cam_<port>)")
    parser.add_argument("--out", required=True, help="detections .jsonl or .npz (its folder is created)")
    parser.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    parser.set_defaults(func=run)


def run(args) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in (".jsonl", ".npz"):
        raise UsageError(f"--out must end in .jsonl or .npz, got {out.name!r}")
    check_output(out, [args.csv, args.rig])
    rig = read_rig(args.rig, units=args.units)
    detections = read_caliscope_holistic(args.csv, rig.names)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_detections(detections, out)
    seen = np.any(detections.confidence > 0, axis=(1, 3))  # [T, H]
    hands = ", ".join(f"{slot.label} in {int(seen[:, h].sum())} frames" for h, slot in enumerate(detections.hands))
    print(f"{args.out}: {len(detections)} frames, {len(detections.cameras)} cameras; {hands}")
    return 0
