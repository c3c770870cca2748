"""`handgraph import-openpose`: OpenPose JSON folders (one per camera) as handgraph detections.

Which folder is which rig camera: the i-th folder is the rig's i-th camera (in the rig file's
order) unless ``--cameras`` names each folder's camera, in the same order as ``--folders``. By
order, a folder named after another rig camera (``<camera>`` or ``<camera>_json``) is refused.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from handgraph.estimators.io import read_openpose, read_rig, write_detections

from .errors import UsageError
from .options import positive_number
from .outputs import check_output

DEFAULT_FPS = 30.0


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "import-openpose",
        help="convert OpenPose JSON folders (one per camera) to handgraph detections",
        description=(
            "Convert the per-camera, per-frame JSON files that OpenPose writes (and Pose2Sim and other rtmlib-based "
            "tools, in the same layout) to handgraph detections. Every person of a view is kept: the hands have no "
            "identity (\"track\": null) and carry their person's index in that view's \"people\" list as \"body\"; "
            "handgraph smooth associates them across views and time. Frames are matched across cameras by the "
            "number that ends each file name. See docs/formats.md, \"OpenPose JSON import\"."
        ),
    )
    parser.add_argument("--folders", nargs="+", required=True, metavar="FOLDER", help="one folder of JSON files per camera")
    parser.add_argument("--rig", required=True, help="the recording's calibration (.toml, .yaml or .json)")
    parser.add_argument("--out", required=True, help="detections .jsonl or .npz (its folder is created)")
    parser.add_argument(
        "--cameras",
        nargs="+",
        metavar="NAME",
        help="the rig camera of each folder, in the order of --folders (default: the rig's cameras in order, one per folder)",
    )
    parser.add_argument(
        "--fps", type=positive_number, default=DEFAULT_FPS, help=f"frame rate: time = frame / fps (default {DEFAULT_FPS:g})"
    )
    parser.add_argument(
        "--single-person",
        action="store_true",
        help="write the hands as one person's left and right hand (the file's sides trusted); refused where a view "
        "has more than one person with hand points",
    )
    parser.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    parser.set_defaults(func=run)


def folder_cameras(folders: list[str], cameras: list[str] | None, rig_names: tuple[str, ...]) -> dict[str, str]:
    """camera name -> folder: by --cameras where given, else by order (folder i is rig camera i)."""
    resolved = [Path(folder).resolve() for folder in folders]
    repeated = sorted({folder for folder, path in zip(folders, resolved) if resolved.count(path) > 1})
    if repeated:
        raise UsageError(f"--folders: {', '.join(repeated)} given more than once; give each camera its own folder")
    if cameras is None:
        if len(folders) != len(rig_names):
            raise UsageError(
                f"--folders: {len(folders)} folders for a rig of {len(rig_names)} cameras ({', '.join(rig_names)}); "
                "give one folder per rig camera, in the rig's order, or name each folder's camera with --cameras"
            )
        _check_names_agree_with_order(folders, rig_names)
        return dict(zip(rig_names, folders))
    if len(cameras) != len(folders):
        raise UsageError(f"--cameras: {len(cameras)} names for {len(folders)} folders; name one camera per folder, in order")
    unknown = [name for name in cameras if name not in rig_names]
    if unknown:
        raise UsageError(f"--cameras: {unknown[0]!r} is not a camera of the rig (cameras: {', '.join(rig_names)})")
    repeated = sorted({name for name in cameras if cameras.count(name) > 1})
    if repeated:
        raise UsageError(f"--cameras: {', '.join(repeated)} named more than once; give each folder its own camera")
    return dict(zip(cameras, folders))


def _check_names_agree_with_order(folders: list[str], rig_names: tuple[str, ...]) -> None:
    """A folder named after another rig camera (``cam10_json`` in cam2's place) means the folders
    came in another order than the rig's, as a shell's sorted ``*_json`` gives them: refused,
    since pairing by place would mix the cameras up without a word."""
    for folder, camera in zip(folders, rig_names):
        named = Path(folder).name.removesuffix("_json")
        if named in rig_names and named != camera:
            raise UsageError(
                f"--folders: {folder} is named after camera {named!r} but is in the place of camera {camera!r}; "
                f"give the folders in the rig's order ({', '.join(rig_names)}) or name each folder's camera with --cameras"
            )


def run(args) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in (".jsonl", ".npz"):
        raise UsageError(f"--out must end in .jsonl or .npz, got {out.name!r}")
    check_output(out, [args.rig, *args.folders])
    rig = read_rig(args.rig, units=args.units)
    folders = folder_cameras(args.folders, args.cameras, rig.names)
    with tqdm(desc="import-openpose", unit="file", file=sys.stderr, disable=None, leave=False) as bar:

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        imported = read_openpose(folders, rig.names, args.fps, single_person=args.single_person, progress=progress)
    detections = imported.detections
    out.parent.mkdir(parents=True, exist_ok=True)
    write_detections(detections, out)
    print(f"{args.out}: {summary(imported, args.fps)}")
    if not args.single_person and imported.most_people == 1:
        print("every view has at most one person with hands: --single-person would write them as one person's left and right hand")
    return 0


def summary(imported, fps: float) -> str:
    """One line: frames, cameras, hands seen, people per view, files missing."""
    detections = imported.detections
    seen = np.any(detections.confidence > 0, axis=-1)  # [T, C, H]
    gaps = [f"{camera} {len(frames)}" for camera, frames in imported.missing_files.items() if frames]
    return (
        f"{len(detections)} frames at {fps:g} fps, {len(imported.missing_files)} of {len(detections.cameras)} cameras; "
        f"{int(seen.sum())} 2D hands in {int(np.any(seen, axis=(1, 2)).sum())} frames, up to {imported.most_people} "
        f"{'person' if imported.most_people == 1 else 'people'} with hands in one view"
        + (f"; frames without a file (nothing seen): {', '.join(gaps)}" if gaps else "")
    )
