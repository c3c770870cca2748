"""`handgraph smooth`: 3D hands from multi-view 2D detections, in-process or on a server.

A camera whose detections do not fit the rig (estimators/consistency.py) is a warning on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from handgraph.estimators.consistency import check_consistency
from handgraph.estimators.io import read_detections, read_rig, write_poses
from handgraph.estimators.methods import METHODS
from handgraph.estimators.multiperson import assign_detections, needs_association
from handgraph.estimators.types import hand_names

from .estimate import METHODS_EPILOG, add_covariance_argument, add_remote_arguments, check_server, estimate_with_progress, estimator_config
from .options import positive_number
from .outputs import POSES_OUT_HELP, check_output, check_poses_format

def add_parser(sub) -> None:
    parser = sub.add_parser(
        "smooth",
        help="estimate 3D hands from multi-view 2D detections",
        description="Estimate 3D hands from multi-view 2D detections, in-process.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=METHODS_EPILOG,
    )
    parser.add_argument("--rig", required=True, help="calibration: anipose/Pose2Sim/caliscope .toml or OpenCV .yaml/.json")
    parser.add_argument("--detections", required=True, help="2D detections: .jsonl or .npz (docs/formats.md)")
    parser.add_argument("--out", required=True, help=POSES_OUT_HELP)
    parser.add_argument("--method", choices=sorted(METHODS), default="batch", help="estimator (default: batch)")
    parser.add_argument("--config", help="estimator configuration, .toml or .json (see EstimatorConfig)")
    parser.add_argument("--fps", type=positive_number, help="frame rate for frames without a 'time'")
    parser.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    parser.add_argument("--workers", type=int, help="processes for batch windows (default: from config, 1)")
    add_covariance_argument(parser)
    parser.add_argument(
        "--association",
        choices=("auto", "always", "never"),
        help="associate the hands across views and time: auto (default) where the file gives no track ids, always "
        "(a file's sides then only the detector's labels: a swapped view is recovered), never (each hand slot is one hand)",
    )
    add_remote_arguments(parser)
    parser.set_defaults(func=run)


def summary(poses) -> str:
    """One line on the estimate: frames, each hand's frames, valid joints, reprojection error, time."""
    if not poses.hands or not np.any(poses.valid):
        return f"{len(poses)} frames; no hand could be estimated (none was seen by enough views); {poses.info.get('wall_s', float('nan')):.2f} s"
    valid = poses.valid
    present = np.any(valid, axis=-1)
    with np.errstate(invalid="ignore"):
        reprojection = np.nanmedian(poses.reprojection_error) if np.any(valid) else float("nan")
    hands = ", ".join(f"{name} in {int(present[:, h].sum())} frames" for h, name in enumerate(hand_names(poses.hands)))
    return (
        f"{len(poses)} frames; {hands}; {valid.mean() * 100:.1f}% of joints valid; "
        f"median reprojection error {reprojection:.2f} px (to the detections); {poses.info.get('wall_s', float('nan')):.2f} s"
    )


def run(args) -> int:
    out = Path(args.out)
    check_poses_format(out)
    check_output(out, [args.rig, args.detections, args.config, args.token_file, args.tls_ca, args.tls_cert, args.tls_key])
    check_server(args)
    rig = read_rig(args.rig, units=args.units)
    detections = read_detections(args.detections, cameras=rig.names, fps=args.fps)
    config = estimator_config(args)
    if args.association is not None:
        config = config.replace(association=args.association)
    # The choice travels in the detections, so that a server (which associates detections
    # without identities) does what the in-process estimate would.
    if config.association == "always":
        detections = dataclasses.replace(detections, assigned=False)  # its slots only side labels
    elif config.association == "never":
        detections = dataclasses.replace(detections, assigned=True)  # each slot one hand
    # The camera check compares each hand across views, so it needs the hands' identities.
    checked = assign_detections(rig, detections, config) if needs_association(detections, config) else detections
    for line in check_consistency(rig, checked).messages():
        print(f"handgraph smooth: warning: {line}", file=sys.stderr)
    poses = estimate_with_progress(args, rig, detections, config)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_poses(poses, out)
    print(f"{out}: {summary(poses)}")
    return 0
