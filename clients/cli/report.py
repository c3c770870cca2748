"""`handgraph report`: one self-contained HTML page of a poses file's motion metrics (the
metrics table with intervals, speed and grip profiles with the movements marked, a 3D view to
rotate and scrub, and with --videos and --rig a frame of each camera with the hands drawn over
it). The page is built by :mod:`handgraph.clients.report`; this module reads the inputs,
checks them and writes the file. docs/kinematics.md, "Report".
"""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from handgraph.clients.report import build_report, camera_frames
from handgraph.clients.report.frames import fullest_frame
from handgraph.estimators.io import read_poses, read_rig
from handgraph.estimators.io.atomic import atomic_open

from .detect import add_video_arguments, open_input_videos
from .errors import UsageError
from .kinematics import add_metric_arguments, metric_config
from .outputs import check_output


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "report",
        help="one self-contained HTML report of the motion metrics, profiles and a 3D view (for educators)",
        description=(
            "Write one HTML file that needs nothing else to be viewed (no network): the motion metrics of "
            "`handgraph kinematics` with their confidence intervals and definitions, each hand's wrist speed and "
            "grip aperture over time with its movements and idle periods marked, a 3D view of the hands to rotate "
            "and scrub through time, and with --videos and --rig one frame of each camera with the estimated hands "
            "drawn over it. See docs/kinematics.md."
        ),
    )
    parser.add_argument("--poses", required=True, help="3D poses: .jsonl or .npz (e.g. from handgraph smooth)")
    add_video_arguments(parser, required=False)
    add_metric_arguments(parser)
    parser.add_argument("--out", required=True, help="the HTML file to write (its folder is created)")
    parser.set_defaults(func=run)


def _camera_pictures(args, poses) -> list:
    """The overlay frames of --videos and --rig (none without them), checked against each other."""
    if args.videos is None and args.rig is None:
        if args.offsets:
            raise UsageError("--offsets needs --videos and --rig")
        return []
    if args.rig is None:
        raise UsageError("--videos needs --rig (the calibration that places the hands in the images)")
    if args.videos is None:
        raise UsageError("--rig needs --videos (one per camera of the rig)")
    rig = read_rig(args.rig, units=args.units)
    if len(args.videos) != len(rig):
        raise UsageError(f"{len(args.videos)} videos for a rig of {len(rig)} cameras ({', '.join(rig.names)}): give one per camera, in the rig's order")
    row = fullest_frame(poses)
    with open_input_videos(args) as videos:
        frame = int(poses.frames[row])
        if frame >= videos.length:
            raise UsageError(f"the poses' frame {frame} is past the videos' end (frame {videos.length - 1}, after --offsets)")
        return camera_frames(poses, rig, videos.cameras, row)


def run(args) -> int:
    if args.resamples < 0:
        raise UsageError(f"--resamples must be >= 0, got {args.resamples}")
    out = check_output(args.out, [args.poses, args.rig, *(args.videos or [])])
    if out.suffix.lower() not in (".html", ".htm"):
        raise UsageError(f"--out must end in .html, got {out.name!r}")
    poses = read_poses(args.poses)
    if not len(poses):
        raise UsageError(f"--poses {args.poses}: no frames")
    config = metric_config(args)
    cameras = _camera_pictures(args, poses)
    with tqdm(total=config.resamples, desc="noise draws", unit="draw", file=sys.stderr, disable=None, leave=False) as bar:
        page = build_report(poses, config, title=Path(args.poses).name, cameras=cameras, progress=lambda n: bar.update(n - bar.n))
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(out, encoding="utf-8") as stream:
        stream.write(page)
    print(f"{out}: report of {len(poses.hands)} hand(s), {len(poses)} frames, {len(cameras)} camera frame(s), {len(page.encode()) / 1e6:.2f} MB")
    return 0
