"""The `handgraph` command line.

Every subcommand reports a bad input as one line on stderr and exits with status 2; the
estimation itself shows a progress bar on stderr and a short summary on stdout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from handgraph.clients.evaluate import add_parser as add_eval_parser
from handgraph.clients.frontend.commands import add_parsers as add_frontend_parsers
from handgraph.clients.remote import add_remote_arguments, estimate_with_progress
from handgraph.clients.serve_command import add_parser as add_serve_parser
from handgraph.clients.simulate_command import add_parser as add_simulate_parser
from handgraph.clients.client import ServiceError as RemoteError
from handgraph.estimators.camera import CalibrationError
from handgraph.estimators.config import ConfigError, EstimatorConfig, load_config
from handgraph.estimators.io import (
    FormatError,
    read_caliscope_holistic,
    read_detections,
    read_rig,
    write_detections,
    write_poses,
)
from handgraph.estimators.methods import METHODS

EXIT_USAGE = 2
EXIT_REMOTE = 1  # the server refused or failed the call


class UsageError(Exception):
    """A bad argument or input file: reported in one line, exit status 2."""


def _load_config(path: str | None) -> EstimatorConfig:
    return load_config(path) if path else EstimatorConfig()


def _summary(poses) -> str:
    if not poses.hands or not np.any(poses.valid):
        return f"{len(poses)} frames; no hand could be estimated (none was seen by enough views); {poses.info.get('wall_s', float('nan')):.2f} s"
    valid = poses.valid
    present = np.any(valid, axis=-1)
    with np.errstate(invalid="ignore"):
        reprojection = np.nanmedian(poses.reprojection_error) if np.any(valid) else float("nan")
    hands = ", ".join(f"{slot.label} in {int(present[:, h].sum())} frames" for h, slot in enumerate(poses.hands))
    return (
        f"{len(poses)} frames; {hands}; {valid.mean() * 100:.1f}% of joints valid; "
        f"median reprojection error {reprojection:.2f} px; {poses.info.get('wall_s', float('nan')):.2f} s"
    )


def cmd_smooth(args) -> int:
    rig = read_rig(args.rig, units=args.units)
    detections = read_detections(args.detections, cameras=rig.names, fps=args.fps)
    config = _load_config(args.config)
    if args.workers is not None:
        config = config.replace(workers=args.workers)
    out = Path(args.out)
    if out.suffix.lower() not in (".jsonl", ".npz", ".csv", ".trc"):
        raise UsageError(f"--out must end in .jsonl, .npz, .csv or .trc, got {out.name!r}")
    poses = estimate_with_progress(args, rig, detections, config)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_poses(poses, out)
    print(f"{out}: {_summary(poses)}")
    return 0


def cmd_import_caliscope(args) -> int:
    rig = read_rig(args.rig, units=args.units)
    detections = read_caliscope_holistic(args.csv, rig.names)
    write_detections(detections, args.out)
    seen = np.any(detections.confidence > 0, axis=(1, 3))  # [T, H]
    hands = ", ".join(f"{slot.label} in {int(seen[:, h].sum())} frames" for h, slot in enumerate(detections.hands))
    print(f"{args.out}: {len(detections)} frames, {len(detections.cameras)} cameras; {hands}")
    return 0


def cmd_demo(args) -> int:
    from handgraph.clients.demo import run_demo

    run_demo(frames=args.frames, level=args.level, seed=args.seed, out_dir=Path(args.out), reference=not args.no_reference)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handgraph",
        description="Multi-view 3D hand pose estimation with GTSAM factor graphs.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    smooth = sub.add_parser(
        "smooth",
        help="estimate 3D hands from multi-view 2D detections",
        description="Estimate 3D hands from multi-view 2D detections, in-process.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="methods:\n" + "\n".join(f"  {name:12s} {text}" for name, text in METHODS.items()),
    )
    smooth.add_argument("--rig", required=True, help="calibration: anipose/Pose2Sim/caliscope .toml or OpenCV .yaml/.json")
    smooth.add_argument("--detections", required=True, help="2D detections: .jsonl or .npz (docs/formats.md)")
    smooth.add_argument("--out", required=True, help="3D output: .jsonl, .npz, .csv or .trc")
    smooth.add_argument("--method", choices=sorted(METHODS), default="batch", help="estimator (default: batch)")
    smooth.add_argument("--config", help="estimator configuration, .toml or .json (see EstimatorConfig)")
    smooth.add_argument("--fps", type=float, help="frame rate for frames without a 'time'")
    smooth.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    smooth.add_argument("--workers", type=int, help="processes for batch windows (default: from config, 1)")
    add_remote_arguments(smooth)
    smooth.set_defaults(func=cmd_smooth)

    imp = sub.add_parser(
        "import-caliscope",
        help="convert a caliscope detections_holistic.csv to handgraph detections",
        description="Convert caliscope's MediaPipe Holistic detections (long CSV) to handgraph detections.",
    )
    imp.add_argument("--csv", required=True, help="caliscope detections_holistic.csv")
    imp.add_argument("--rig", required=True, help="the recording's calibration (camera names cam_<port>)")
    imp.add_argument("--out", required=True, help="detections .jsonl or .npz")
    imp.add_argument("--units", choices=("m", "mm"), default="m")
    imp.set_defaults(func=cmd_import_caliscope)

    demo = sub.add_parser(
        "demo",
        help="simulate an operating-room sequence and compare the estimators on it",
        description=(
            "Simulate a surgeon's hands filmed by 12 4K cameras (docs/simulation.md), run every "
            "estimator, print the published metrics and speed, and write an overlay image and a 3D "
            "trajectory plot."
        ),
    )
    demo.add_argument("--level", choices=("L0", "L1", "L2"), default="L1", help="complexity level (default L1)")
    demo.add_argument("--frames", type=int, default=150, help="frames to simulate (default 150)")
    demo.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    demo.add_argument("--out", default="handgraph-demo", help="folder for the files and pictures (default ./handgraph-demo)")
    demo.add_argument("--no-reference", action="store_true", help="skip the (slow) published reference method")
    demo.set_defaults(func=cmd_demo)

    add_simulate_parser(sub)
    add_eval_parser(sub)
    add_serve_parser(sub)
    add_frontend_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, CalibrationError, ConfigError, FormatError, ValueError) as error:
        print(f"handgraph {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except RemoteError as error:
        print(f"handgraph {args.command}: {error}", file=sys.stderr)
        return EXIT_REMOTE
    except FileNotFoundError as error:
        print(f"handgraph {args.command}: error: {error.filename}: no such file", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"handgraph {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
