"""`handgraph detect` and `handgraph run`: the front end on synchronised videos, then (run) the 3D estimate.

A model that cannot be installed is one line with exit status 1 (EXIT_UNAVAILABLE). The front
end's warnings (a video that cuts the clip short, a camera that does not fit its calibration)
are printed as they come; a camera far off its calibration is refused with exit status 2 once
the detections are written, unless --allow-inconsistent.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from handgraph.clients.frontend.errors import FrontEndInputError, FrontEndWarning
from handgraph.clients.frontend.model_store import ModelStoreError
from handgraph.clients.frontend.pipeline import TRACKERS, build_front_end, check_videos, detect
from handgraph.clients.frontend.video import MultiVideo, open_videos
from handgraph.estimators.io import read_rig, write_detections, write_poses
from handgraph.estimators.methods import METHODS

from .errors import EXIT_UNAVAILABLE, UsageError, flag_usage_error
from .estimate import METHODS_EPILOG, add_covariance_argument, add_remote_arguments, check_server, estimate_with_progress, estimator_config, remote_where
from .outputs import POSES_OUT_HELP, check_output, check_poses_format

_VIDEO_HELP = "one video file (or folder of images) per camera, in the rig's camera order"


# ---------------------------------------------------------------------------------------------
# Options


def add_video_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """--videos, --rig, --units and --offsets: the synchronised videos and their calibration
    (``required=False``: optional, for a command that can do without videos)."""
    parser.add_argument("--videos", nargs="+", required=required, metavar="VIDEO", help=_VIDEO_HELP)
    parser.add_argument("--rig", required=required, help="calibration: anipose/Pose2Sim/caliscope .toml or OpenCV .yaml/.json")
    parser.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    parser.add_argument(
        "--offsets", nargs="+", type=int, metavar="N", help="frames to skip at the start of each video to synchronise them (default: 0 ...)"
    )


def open_input_videos(args, stride: int = 1, max_frames: int | None = None, fps: float | None = None) -> MultiVideo:
    """The videos of :func:`add_video_arguments`; an option out of range is named by its flag."""
    try:
        return open_videos(args.videos, args.offsets, stride, max_frames, fps)
    except FrontEndInputError as error:
        raise flag_usage_error(error) from None


def _add_detect_arguments(parser: argparse.ArgumentParser) -> None:
    add_video_arguments(parser)
    parser.add_argument("--stride", type=int, default=1, help="use every N-th frame (default: 1)")
    parser.add_argument("--max-frames", type=int, help="stop after this many frames")
    parser.add_argument("--fps", type=float, help="frame rate (default: the videos'; image folders: 30)")
    parser.add_argument(
        "--min-confidence", type=float, default=0.1, help="drop joints less confident than this (default: 0.1)"
    )
    parser.add_argument(
        "--people",
        type=int,
        default=1,
        metavar="N",
        help="find up to N people per view and write their hands without identities (track null, with view_track and "
        "body) for the association; default 1: the most confident person, hands left and right (docs/frontend.md)",
    )
    add_model_arguments(parser)
    parser.add_argument(
        "--allow-inconsistent",
        action="store_true",
        help="go on when a camera's detections are far off its calibration (videos in the wrong order?); "
        "the default refuses, after writing the detections",
    )


def add_model_arguments(parser: argparse.ArgumentParser, threads_default: str = "one per core") -> None:
    """The front end's models and tracker options (read back by :func:`front_end_from_args`);
    ``threads_default`` says in --threads' help what the command does without it."""
    models = parser.add_argument_group(
        "models", "the published pipeline's ONNX models (default: MediaPipe's, installed on first use)"
    )
    models.add_argument("--person-model", metavar="ONNX", help="person detector: YOLO11, YOLOX or RTMDet (.onnx)")
    models.add_argument(
        "--person-type", choices=("auto", "yolo11", "yolox", "rtmdet"), default="auto", help="which detector --person-model is (default: from the file)"
    )
    models.add_argument("--pose-model", metavar="ONNX", help="whole-body pose: RTMPose / RTMW / DWPose, 133 keypoints (.onnx)")
    models.add_argument("--hand-model", metavar="ONNX", help="hand keypoints: RTMPose hand, 21 keypoints (.onnx)")
    models.add_argument(
        "--tracker",
        default="landmarks",
        metavar="NAME",
        help="landmarks (default: the hand model propagates the box, palm re-detection), mil (OpenCV), kcf or csrt "
        "(opencv-contrib), or MODULE:FUNCTION returning a new tracker with init(image, box) and update(image)",
    )
    models.add_argument("--no-redetect", action="store_true", help="do not look for lost hands with the palm detector")
    models.add_argument("--no-side-check", action="store_true", help="do not let the other views correct a view's left/right")
    models.add_argument("--providers", choices=("cpu", "cuda"), default="cpu", help="onnxruntime providers (default: cpu)")
    models.add_argument("--threads", type=int, help=f"onnxruntime threads per model (default: {threads_default})")


def _tracker(spec: str):
    if spec in TRACKERS:
        return spec
    module_name, _, attribute = spec.partition(":")
    if not module_name or not attribute:
        raise UsageError(f"--tracker must be one of {', '.join(TRACKERS)} or MODULE:FUNCTION, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as error:
        raise UsageError(f"--tracker {spec}: cannot import it ({error})") from None
    if not callable(factory):
        raise UsageError(f"--tracker {spec}: is not callable (it must return a new tracker per track)")
    return factory


def front_end_from_args(args, hand_precision: str = "fp32"):
    """The FrontEnd of :func:`add_model_arguments`' options; a bad one is a UsageError.
    hand_precision: build_front_end's (``live --hand-precision``; offline detect keeps fp32)."""
    for option in ("person_model", "pose_model", "hand_model"):
        path = getattr(args, option)
        if path and not Path(path).is_file():
            raise UsageError(f"--{option.replace('_', '-')} {path}: no such file")
    try:
        return build_front_end(
            args.person_model,
            args.pose_model,
            args.hand_model,
            person_type=args.person_type,
            tracker=_tracker(args.tracker),
            redetect=not args.no_redetect,
            providers=args.providers,
            threads=args.threads,
            hand_precision=hand_precision,
        )
    except FrontEndInputError as error:
        raise flag_usage_error(error) from None


@contextlib.contextmanager
def front_end_warnings(command: str):
    """The front end's warnings as 'handgraph COMMAND: warning: ...' lines on stderr, as they come."""
    with warnings.catch_warnings():
        warnings.simplefilter("always", FrontEndWarning)
        default = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, FrontEndWarning):
                print(f"handgraph {command}: warning: {message}", file=sys.stderr)
            else:
                default(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        yield


def _detect(args, rig):
    """(detections, report, the rig as it recorded the videos: check_videos)."""
    if not 0.0 <= args.min_confidence <= 1.0:
        raise UsageError(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    if args.people < 1:
        raise UsageError(f"--people must be 1 or more, got {args.people}")
    with front_end_warnings(args.command), open_input_videos(args, args.stride, args.max_frames, args.fps) as videos:
        # Before loading any model: a wrong video is a quick error. A rescaled video's camera
        # has its intrinsics scaled: the detections are in its pixels, and so is the estimate.
        rig = check_videos(videos, rig)
        front_end = front_end_from_args(args)
        report: dict = {}
        detections = detect(
            videos,
            rig,
            front_end,
            min_confidence=args.min_confidence,
            side_check=not args.no_side_check,
            people=args.people,
            report=report,
        )
    return detections, report, rig


def _detect_summary(detections, report: dict) -> str:
    T, C = len(detections), len(detections.cameras)
    seen = ", ".join(f"{side} in {count} of {T * C} views" for side, count in report["hands_seen"].items())
    total = report["timings_s"]["total"]
    people = f"up to {report['people']} people per view, {report['hands']} hands; " if "people" in report else ""
    return (
        f"{T} frames x {C} cameras; {people}{seen}; {report['tracks']} tracks; "
        f"{total:.1f} s ({T / total if total > 0 else float('nan'):.2f} frames/s)"
    )


def _refuse_far_off(args, rig, report: dict, written: Path) -> None:
    """UsageError (one line, exit status 2) when a camera is far off its calibration, unless
    --allow-inconsistent; the warnings above gave each camera's figure."""
    far = [camera.name for camera in report["fit"].misfits if camera.verdict == "far off"]
    if far and not args.allow_inconsistent:
        raise UsageError(
            f"{'cameras' if len(far) > 1 else 'camera'} {', '.join(map(repr, far))} {'are' if len(far) > 1 else 'is'} far off "
            "the rig's calibration (see the warnings): "
            f"are the videos in the rig's order ({', '.join(rig.names)})? The detections are in {written}; "
            "--allow-inconsistent goes on"
        )


def _models_unavailable(command: str, error: Exception) -> int:
    print(f"handgraph {command}: error: {error}", file=sys.stderr)
    return EXIT_UNAVAILABLE


# ---------------------------------------------------------------------------------------------
# detect, run


def _inputs(args) -> list:
    """The files detect and run read: checked against their outputs."""
    return [args.rig, *args.videos, args.person_model, args.pose_model, args.hand_model]


def run_detect(args) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in (".jsonl", ".npz"):
        raise UsageError(f"--out must end in .jsonl or .npz, got {out.name!r}")
    check_output(out, _inputs(args))
    rig = read_rig(args.rig, units=args.units)
    try:
        detections, report, rig = _detect(args, rig)
    except ModelStoreError as error:
        return _models_unavailable("detect", error)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_detections(detections, out)
    print(f"{out}: {_detect_summary(detections, report)}")
    _refuse_far_off(args, rig, report, out)
    return 0


def run_detect_then_smooth(args) -> int:
    out = Path(args.out)
    check_poses_format(out)
    detections_out = Path(args.detections_out) if args.detections_out else out.with_name(out.stem + ".detections.jsonl")
    if detections_out.suffix.lower() not in (".jsonl", ".npz"):
        raise UsageError(f"--detections-out must end in .jsonl or .npz, got {detections_out.name!r}")
    inputs = _inputs(args) + [args.config, args.token_file, args.tls_ca, args.tls_cert, args.tls_key]
    check_output(out, inputs)
    check_output(detections_out, inputs, option="--detections-out", outputs={"--out": out})  # both, before any work
    check_server(args)
    rig = read_rig(args.rig, units=args.units)
    config = estimator_config(args)
    if args.people > config.max_people:
        raise UsageError(
            f"--people {args.people}: the estimator follows at most max_people = {config.max_people} people "
            "(raise it with --config)"
        )
    try:
        detections, report, rig = _detect(args, rig)
    except ModelStoreError as error:
        return _models_unavailable("run", error)
    out.parent.mkdir(parents=True, exist_ok=True)
    detections_out.parent.mkdir(parents=True, exist_ok=True)
    write_detections(detections, detections_out)
    print(f"{detections_out}: {_detect_summary(detections, report)}")
    _refuse_far_off(args, rig, report, detections_out)
    started = time.perf_counter()
    where = remote_where(args)
    poses = estimate_with_progress(args, rig, detections, config)
    write_poses(poses, out)
    valid = poses.valid
    with np.errstate(invalid="ignore"):
        error = float(np.nanmedian(poses.reprojection_error[valid])) if valid.any() else float("nan")
    print(
        f"{out}: {len(poses)} frames; {valid.mean() * 100:.1f}% of joints valid; median reprojection error {error:.2f} px (to the detections); "
        f"{time.perf_counter() - started:.1f} s ({args.method}{where})"
    )
    return 0


# ---------------------------------------------------------------------------------------------
# Registration


def add_parsers(sub) -> None:
    """Add detect and run to the `handgraph` command's subparsers."""
    parser = sub.add_parser(
        "detect",
        help="2D hand keypoints of every camera from synchronised videos",
        description=(
            "Find each camera's hands in synchronised videos: person, body pose, keyframes, hand tracking forward and "
            "backward, 21 hand keypoints per hand (docs/frontend.md). Writes detections for `handgraph smooth`."
        ),
    )
    _add_detect_arguments(parser)
    parser.add_argument("--out", required=True, help="detections: .jsonl or .npz (docs/formats.md; its folder is created)")
    parser.set_defaults(func=run_detect)

    parser = sub.add_parser(
        "run",
        help="from synchronised videos to 3D hands: detect, then smooth",
        description="Detect the hands in every video, then estimate 3D hands (in-process, or on a server with --server).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=METHODS_EPILOG,
    )
    _add_detect_arguments(parser)
    parser.add_argument("--out", required=True, help=POSES_OUT_HELP)
    parser.add_argument("--detections-out", help="where the 2D detections go (default: OUT's name + .detections.jsonl)")
    parser.add_argument("--method", choices=sorted(METHODS), default="batch", help="estimator (default: batch)")
    parser.add_argument("--config", help="estimator configuration, .toml or .json (see EstimatorConfig)")
    parser.add_argument("--workers", type=int, help="processes for batch windows (default: from config, 1)")
    add_covariance_argument(parser)
    add_remote_arguments(parser)
    parser.set_defaults(func=run_detect_then_smooth)
