"""`handgraph eval`: score 3D estimates (and optionally 2D detections) against ground truth.

The metrics are those of handgraph.estimators.metrics (docs/metrics.md).
"""

from __future__ import annotations

import json
import math

from handgraph.estimators.io import read_detections, read_poses, read_rig
from handgraph.estimators.identity_metrics import DEFAULT_GATE_MM
from handgraph.estimators.metrics import check_truth_covers, evaluate, excluded_joints_label, format_table, joint_mask

from .errors import UsageError
from .options import positive_number


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "eval",
        help="score 3D estimates and 2D detections against ground truth",
        description=(
            "Score 3D hand estimates against 3D ground truth (MPJPE, PCK3D); with --rig and --truth-2d "
            "also their reprojections against 2D ground truth (MRE, PCK2D, COCO AP), and with "
            "--detections the 2D detections themselves (MJE, COCO AP). With several people (hands "
            "that name a person) the hands are matched per frame and identity metrics are added "
            "(recall, false hands, identity switches, IDF1, side errors). See docs/metrics.md."
        ),
    )
    parser.add_argument("--poses", required=True, help="estimated 3D poses: .jsonl or .npz")
    parser.add_argument("--truth", required=True, help="ground-truth 3D poses: .jsonl or .npz")
    parser.add_argument("--rig", help="calibration, to project the estimates (needed with --truth-2d)")
    parser.add_argument("--truth-2d", dest="truth_2d", help="ground-truth 2D keypoints: detections .jsonl or .npz")
    parser.add_argument("--detections", help="2D detections to score against --truth-2d: .jsonl or .npz")
    parser.add_argument(
        "--joint-mask",
        dest="joint_mask",
        default="all",
        help="joints that count: 'all' (default), 'paper' (no wrist, no thumb CMC) or indices to exclude, e.g. 0,1,5",
    )
    parser.add_argument(
        "--matching",
        choices=("auto", "slots", "identity"),
        default="auto",
        help="how estimated hands meet true ones: by hand slot, or per frame within --gate-mm with identity "
        "metrics; auto (default): identity where the estimate or the truth names people",
    )
    parser.add_argument(
        "--gate-mm",
        dest="gate_mm",
        type=positive_number,
        default=DEFAULT_GATE_MM,
        help=f"identity matching: the largest mean joint error of a match, mm (default {DEFAULT_GATE_MM:g})",
    )
    parser.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    parser.add_argument("--fps", type=positive_number, help="frame rate for 2D frames without a 'time'")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object instead of a table")
    parser.set_defaults(func=run)


def _strict_json(value):
    """NaN and infinities (undefined metrics) become null, so the output is standard JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _check_coverage(args, estimate, truth, truth_2d, detections) -> None:
    """Refuse a truth cut short (an interrupted `handgraph simulate`, say): scored on the frames
    it has, it would give figures that look complete."""
    pairs = [(estimate, truth, f"--truth {args.truth}", f"--poses {args.poses}")]
    if truth_2d is not None:
        pairs.append((estimate, truth_2d, f"--truth-2d {args.truth_2d}", f"--poses {args.poses}"))
    if detections is not None:
        pairs.append((detections, truth_2d, f"--truth-2d {args.truth_2d}", f"--detections {args.detections}"))
    for scored, reference, what, of in pairs:
        try:
            check_truth_covers(scored.frames, reference.frames, what, of)
        except ValueError as error:  # check_truth_covers' own refusal, naming both files
            raise UsageError(str(error)) from None


def run(args) -> int:
    if args.truth_2d is not None and args.rig is None:
        raise UsageError("--truth-2d needs --rig (the 2D metrics project the estimates into the cameras)")
    if args.rig is not None and args.truth_2d is None:
        raise UsageError("--rig needs --truth-2d (the 2D ground truth to compare the reprojections with)")
    if args.detections is not None and args.truth_2d is None:
        raise UsageError("--detections needs --truth-2d (and --rig)")
    try:
        mask = joint_mask(args.joint_mask)
    except ValueError as error:  # joint_mask() checks the --joint-mask text; its message quotes it
        raise UsageError(str(error)) from None
    estimate = read_poses(args.poses)
    truth = read_poses(args.truth)
    rig = truth_2d = detections = None
    if args.rig is not None:
        rig = read_rig(args.rig, units=args.units)
        truth_2d = read_detections(args.truth_2d, cameras=rig.names, fps=args.fps)
        if args.detections is not None:
            detections = read_detections(args.detections, cameras=rig.names, fps=args.fps)
    _check_coverage(args, estimate, truth, truth_2d, detections)
    if detections is not None and not detections.assigned:
        raise UsageError(
            f"--detections {args.detections}: these detections carry no identities (track null); "
            "scoring them by hand slot does not apply"
        )
    identity = {"auto": None, "slots": False, "identity": True}[args.matching]
    results = evaluate(
        estimate, truth, rig=rig, truth_2d=truth_2d, detections=detections, mask=mask,
        identity=identity, gate_mm=args.gate_mm,
    )  # fmt: skip
    results["joint_mask"] = f"{args.joint_mask} ({excluded_joints_label(mask)})"
    if args.json:
        print(json.dumps({key: _strict_json(value) for key, value in results.items()}, allow_nan=False))
    else:
        print(format_table(results))
    return 0
