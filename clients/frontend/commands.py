"""The front end's commands: ``handgraph detect``, ``run``, ``render``, ``models`` and ``sample-clip``.

Registered by clients/cli.py through :func:`add_parsers`. As every handgraph command, a bad
input is one line on stderr with exit status 2 (cli.main reports the errors raised here); a
model that cannot be installed (or the sample clip's photo that cannot be downloaded) is one
line with exit status 1.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np

EXIT_UNAVAILABLE = 1  # the models could not be had (no registry access, for example)

_VIDEO_HELP = "one video file (or folder of images) per camera, in the rig's camera order"


# ---------------------------------------------------------------------------------------------
# Options


def _add_video_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--videos", nargs="+", required=True, metavar="VIDEO", help=_VIDEO_HELP)
    parser.add_argument("--rig", required=True, help="calibration: anipose/Pose2Sim/caliscope .toml or OpenCV .yaml/.json")
    parser.add_argument("--units", choices=("m", "mm"), default="m", help="units of the rig's translations (default: m)")
    parser.add_argument(
        "--offsets", nargs="+", type=int, metavar="N", help="frames to skip at the start of each video to synchronise them (default: 0 ...)"
    )


def _add_detect_arguments(parser: argparse.ArgumentParser) -> None:
    _add_video_arguments(parser)
    parser.add_argument("--stride", type=int, default=1, help="use every N-th frame (default: 1)")
    parser.add_argument("--max-frames", type=int, help="stop after this many frames")
    parser.add_argument("--fps", type=float, help="frame rate (default: the videos'; image folders: 30)")
    parser.add_argument(
        "--min-confidence", type=float, default=0.1, help="drop joints less confident than this (default: 0.1)"
    )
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
    models.add_argument("--threads", type=int, help="onnxruntime threads per model (default: one per core)")


def _tracker(spec: str):
    from .pipeline import TRACKERS

    if spec in TRACKERS:
        return spec
    module_name, _, attribute = spec.partition(":")
    if not module_name or not attribute:
        raise ValueError(f"--tracker must be one of {', '.join(TRACKERS)} or MODULE:FUNCTION, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"--tracker {spec}: cannot import it ({error})") from None
    if not callable(factory):
        raise ValueError(f"--tracker {spec}: is not callable (it must return a new tracker per track)")  # noqa: TRY004  (exit 2)
    return factory


def _front_end(args):
    from .pipeline import build_front_end

    for option in ("person_model", "pose_model", "hand_model"):
        path = getattr(args, option)
        if path and not Path(path).is_file():
            raise ValueError(f"--{option.replace('_', '-')} {path}: no such file")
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
        )
    except FileNotFoundError as error:  # cli.main would print only the error's file name
        raise ValueError(str(error)) from None


def _detect(args, rig):
    from .pipeline import check_videos, detect
    from .video import open_videos

    if not 0.0 <= args.min_confidence <= 1.0:
        raise ValueError(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    videos = open_videos(args.videos, args.offsets, args.stride, args.max_frames, args.fps)
    with videos:
        check_videos(videos, rig)  # before loading any model: a wrong video is a quick error
        front_end = _front_end(args)
        report: dict = {}
        detections = detect(
            videos, rig, front_end, min_confidence=args.min_confidence, side_check=not args.no_side_check, report=report
        )
    return detections, report


def _detect_summary(detections, report: dict) -> str:
    T, C = len(detections), len(detections.cameras)
    seen = ", ".join(f"{side} in {count} of {T * C} views" for side, count in report["hands_seen"].items())
    total = report["timings_s"]["total"]
    return (
        f"{T} frames x {C} cameras; {seen}; {report['tracks']} tracks; "
        f"{total:.1f} s ({T / total if total > 0 else float('nan'):.2f} frames/s)"
    )


def _models_unavailable(command: str, error: Exception) -> int:
    print(f"handgraph {command}: error: {error}", file=sys.stderr)
    return EXIT_UNAVAILABLE


# ---------------------------------------------------------------------------------------------
# detect, run


def cmd_detect(args) -> int:
    from handgraph.estimators.io import read_rig, write_detections

    from .model_store import ModelStoreError

    out = Path(args.out)
    if out.suffix.lower() not in (".jsonl", ".npz"):
        raise ValueError(f"--out must end in .jsonl or .npz, got {out.name!r}")
    rig = read_rig(args.rig, units=args.units)
    try:
        detections, report = _detect(args, rig)
    except ModelStoreError as error:
        return _models_unavailable("detect", error)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_detections(detections, out)
    print(f"{out}: {_detect_summary(detections, report)}")
    return 0


def cmd_run(args) -> int:
    from handgraph.clients.remote import estimate_with_progress
    from handgraph.estimators.config import EstimatorConfig, load_config
    from handgraph.estimators.io import read_rig, write_detections, write_poses

    from .model_store import ModelStoreError

    out = Path(args.out)
    if out.suffix.lower() not in (".jsonl", ".npz", ".csv", ".trc"):
        raise ValueError(f"--out must end in .jsonl, .npz, .csv or .trc, got {out.name!r}")
    detections_out = Path(args.detections_out) if args.detections_out else out.with_name(out.stem + ".detections.jsonl")
    if detections_out.suffix.lower() not in (".jsonl", ".npz"):
        raise ValueError(f"--detections-out must end in .jsonl or .npz, got {detections_out.name!r}")
    rig = read_rig(args.rig, units=args.units)
    config = load_config(args.config) if args.config else EstimatorConfig()
    if args.workers is not None:
        config = config.replace(workers=args.workers)
    try:
        detections, report = _detect(args, rig)
    except ModelStoreError as error:
        return _models_unavailable("run", error)
    out.parent.mkdir(parents=True, exist_ok=True)
    detections_out.parent.mkdir(parents=True, exist_ok=True)
    write_detections(detections, detections_out)
    print(f"{detections_out}: {_detect_summary(detections, report)}")
    started = time.perf_counter()
    where = f" on {args.server}" if args.server else ""
    poses = estimate_with_progress(args, rig, detections, config)
    write_poses(poses, out)
    valid = poses.valid
    with np.errstate(invalid="ignore"):
        error = float(np.nanmedian(poses.reprojection_error[valid])) if valid.any() else float("nan")
    print(
        f"{out}: {len(poses)} frames; {valid.mean() * 100:.1f}% of joints valid; median reprojection error {error:.2f} px; "
        f"{time.perf_counter() - started:.1f} s ({args.method}{where})"
    )
    return 0


# ---------------------------------------------------------------------------------------------
# render


def _frame_selection(tokens: list[str] | None, frames: np.ndarray) -> np.ndarray:
    """Indices into ``frames`` (frame numbers) picked by tokens N or START:STOP[:STEP]."""
    if not tokens:
        return np.arange(len(frames))
    wanted: set[int] = set()
    for token in tokens:
        try:
            if ":" in token:
                parts = [int(p) if p else None for p in token.split(":")]
                if len(parts) > 3:
                    raise ValueError
                start, stop = parts[0] or 0, parts[1] if parts[1] is not None else int(frames.max()) + 1
                step = parts[2] if len(parts) == 3 and parts[2] else 1
                wanted.update(range(start, stop, step))
            else:
                wanted.add(int(token))
        except ValueError:
            raise ValueError(f"--frames {token!r}: expected a frame number N or a range START:STOP[:STEP]") from None
    picked = np.flatnonzero(np.isin(frames, sorted(wanted)))
    if not picked.size:
        raise ValueError(f"--frames {' '.join(tokens)}: none of these frames is in the detections (frames {frames[0]}..{frames[-1]})")
    return picked


def _aligned_poses(detections, poses):
    """Poses on exactly the detections' frames (NaN where the estimate has none)."""
    from handgraph.estimators.types import Poses

    T = len(detections)
    H = len(poses.hands) if poses is not None else 0
    joints = np.full((T, H, 21, 3), np.nan)
    valid = np.zeros((T, H, 21), bool)
    if poses is not None:
        rows = {int(f): i for i, f in enumerate(poses.frames)}
        for t, frame in enumerate(detections.frames):
            if int(frame) in rows:
                joints[t], valid[t] = poses.joints[rows[int(frame)]], poses.valid[rows[int(frame)]]
    hands = poses.hands if poses is not None else ()
    return Poses(detections.frames, detections.times, joints, valid, np.zeros((T, H, 21)), np.full((T, H, 21), np.nan), hands)


# BGR, as clients/plots.py draws them: detections in the hand's colour, the 3D estimate in white
_HAND_COLOURS = {"left": (30, 150, 255), "right": (60, 60, 230)}


def _pixel(point) -> tuple[int, int]:
    return int(np.rint(point[0])), int(np.rint(point[1]))


def _overlay(image: np.ndarray, camera, keypoints: np.ndarray, confidence: np.ndarray, sides, joints: np.ndarray) -> np.ndarray:
    """One camera's frame with its detections and the reprojected 3D skeleton.

    keypoints: [H, 21, 2] pixels, confidence: [H, 21], sides: [H]; joints: [H', 21, 3] metres
    (NaN: none). Lines and dots scale with each hand's size in the image, so small hands in
    large frames stay readable (clients/plots.py's overlay draws for 4K close-ups).
    """
    import cv2
    from handgraph.estimators.skeleton import BONES

    canvas = image.copy()
    for hand in joints:
        pixels = camera.project(hand)
        extent = np.nanmax(np.ptp(pixels, axis=0)) if np.isfinite(pixels).any() else 0.0
        width = int(np.clip(extent / 60, 1, 4))
        for a, b in BONES:
            if np.isfinite(pixels[[a, b]]).all():
                cv2.line(canvas, _pixel(pixels[a]), _pixel(pixels[b]), (235, 235, 235), width, cv2.LINE_AA)
    for points, conf, side in zip(keypoints, confidence, sides):
        seen = (conf > 0) & np.isfinite(points).all(axis=1)
        if not seen.any():
            continue
        extent = float(np.max(np.ptp(points[seen], axis=0))) if seen.sum() > 1 else 40.0
        colour = _HAND_COLOURS.get(side, (0, 255, 0))
        for a, b in BONES:
            if seen[a] and seen[b]:
                cv2.line(canvas, _pixel(points[a]), _pixel(points[b]), colour, 1, cv2.LINE_AA)
        for (u, v), c in zip(points[seen], conf[seen]):
            radius = int(np.rint(np.clip(extent / 40, 1.5, 8) * (0.5 + 0.5 * c)))
            cv2.circle(canvas, _pixel((u, v)), radius, colour, -1, cv2.LINE_AA)
    return canvas


def _label(image: np.ndarray, text: str) -> np.ndarray:
    import cv2

    scale = max(0.5, image.shape[1] / 1600)
    cv2.putText(image, text, (12, int(30 * scale) + 6), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(image, text, (12, int(30 * scale) + 6), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return image


def _skeleton_plot(path: Path, poses, title: str) -> Path | None:
    """A 3D picture of the hands at the frame where most joints are valid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from handgraph.estimators.skeleton import BONES

    if not len(poses) or not poses.valid.any():
        return None
    t = int(np.argmax(poses.valid.sum(axis=(1, 2))))
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(projection="3d")
    colours = {"left": "tab:orange", "right": "tab:red"}
    for h, slot in enumerate(poses.hands):
        joints = poses.joints[t, h]
        for a, b in BONES:
            if np.isfinite(joints[[a, b]]).all():
                ax.plot(*joints[[a, b]].T, color=colours.get(slot.side, "tab:blue"), linewidth=2)
        ax.scatter(*joints.T, s=8, color=colours.get(slot.side, "tab:blue"), label=slot.label)
    # equal scales on the three axes: hands are only readable undistorted
    points = poses.joints[t][poses.valid[t]]
    centre, half = (points.max(axis=0) + points.min(axis=0)) / 2, max(float(np.ptp(points, axis=0).max()) / 2, 0.05)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(f"{title}, frame {int(poses.frames[t])}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cmd_render(args) -> int:
    import cv2
    from handgraph.clients.plots import trajectory_plot
    from handgraph.estimators.io import read_detections, read_poses, read_rig
    from handgraph.estimators.methods import estimate

    from .video import open_videos

    rig = read_rig(args.rig, units=args.units)
    detections = read_detections(args.detections, cameras=rig.names)
    poses = read_poses(args.poses) if args.poses else None
    if args.scale <= 0:
        raise ValueError(f"--scale must be positive, got {args.scale}")
    picked = _frame_selection(args.frames, detections.frames)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    aligned = _aligned_poses(detections, poses)
    written: list[Path] = []
    with open_videos(args.videos, args.offsets, stride=1) as videos:
        if len(videos.cameras) != len(rig):
            raise ValueError(f"{len(videos.cameras)} videos for a rig of {len(rig)} cameras ({', '.join(rig.names)})")
        last = int(detections.frames[picked].max())
        if last >= videos.length:
            raise ValueError(f"the detections reach frame {last}, the videos (after --offsets) end at frame {videos.length - 1}")
        out.mkdir(parents=True, exist_ok=True)
        step = int(np.median(np.diff(detections.frames[picked]))) if len(picked) > 1 else 1
        fps = videos.fps / max(1, step)  # the detections' own rate (a detect --stride plays at its speed)
        for c, camera in enumerate(rig.names):
            writer = None
            target = out / f"{camera}.mp4" if args.format == "mp4" else out / camera
            for i in picked:
                frame = int(detections.frames[i])
                image = _overlay(
                    videos.cameras[c].frame(frame),
                    rig[camera],
                    detections.keypoints[i, c],
                    detections.confidence[i, c],
                    [slot.side for slot in detections.hands],
                    aligned.joints[i],
                )
                if args.scale != 1.0:
                    image = cv2.resize(image, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_AREA)
                image = _label(image, f"{camera}  frame {frame}")
                if args.format == "png":
                    target.mkdir(exist_ok=True)
                    path = target / f"{frame:06d}.png"
                    if not cv2.imwrite(str(path), image):
                        raise ValueError(f"{path}: could not be written")
                    continue
                if writer is None:
                    writer = cv2.VideoWriter(str(target), cv2.VideoWriter_fourcc(*"mp4v"), fps, (image.shape[1], image.shape[0]))
                    if not writer.isOpened():
                        raise ValueError(f"{target}: this OpenCV cannot write mp4 (no mp4v encoder); use --format png")
                writer.write(image)
            if writer is not None:
                writer.release()
            written.append(target)
    if poses is not None:
        estimate_3d, title = poses, "estimate"
    else:  # no estimate given: a quick per-frame triangulation of the detections
        estimate_3d, title = estimate(rig, detections, method="dlt"), "DLT of the detections"
    if estimate_3d.valid.any():
        written.append(trajectory_plot(out / "trajectory.png", {title: estimate_3d}))
        skeleton = _skeleton_plot(out / "skeleton.png", estimate_3d, title)
        if skeleton is not None:
            written.append(skeleton)
    print(f"{out}: {len(picked)} frames x {len(rig)} cameras ({args.format}); " + ", ".join(p.name for p in written))
    return 0


# ---------------------------------------------------------------------------------------------
# models


def cmd_models(args) -> int:
    from .model_store import cmd_models_install, cmd_models_list
    from .paper_fetch import cmd_models_fetch

    return {"install": cmd_models_install, "list": cmd_models_list, "fetch": cmd_models_fetch}[args.models_command](args)


def _add_models_parser(sub) -> None:
    from .model_store import (
        WHEEL_NAME,
        add_models_install_arguments,
        add_models_list_arguments,
    )
    from .paper_fetch import DEFAULT_PAPER_SET, PAPER_MODELS, default_paper_dir

    models = sub.add_parser(
        "models",
        help="install, list or fetch the front end's models",
        description="The front end's models: MediaPipe's (the offline default) and the published pipeline's.",
    )
    actions = models.add_subparsers(dest="models_command", metavar="ACTION")
    actions.required = True
    install = actions.add_parser(
        "install",
        help="download, check and convert the MediaPipe models",
        description=(
            f"pip download of {WHEEL_NAME} from the package registry, every file checked against a pinned sha256, "
            "converted to ONNX and cached (docs/frontend.md)."
        ),
    )
    add_models_install_arguments(install)
    listing = actions.add_parser("list", help="show what the model cache holds", description="Show what the model cache holds.")
    add_models_list_arguments(listing)
    fetch = actions.add_parser(
        "fetch",
        help="download the published pipeline's models (needs internet)",
        description="Download the published pipeline's ONNX models from OpenMMLab (needs internet; YOLO11 is exported by you).",
    )
    fetch.add_argument("--paper", action="store_true", help="the published pipeline's models (required)")
    fetch.add_argument("--dest", type=Path, help=f"folder for the files (default: {default_paper_dir()})")
    fetch.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        choices=[m.name for m in PAPER_MODELS],
        help=f"these models only (default: {' '.join(DEFAULT_PAPER_SET)}; also {', '.join(m.name for m in PAPER_MODELS if m.name not in DEFAULT_PAPER_SET)})",
    )
    fetch.add_argument("--force", action="store_true", help="download again even where the file exists")
    models.set_defaults(func=cmd_models)


def _add_sample_clip_parser(sub) -> None:
    from .sample_clip import add_sample_clip_arguments, cmd_sample_clip

    sample = sub.add_parser(
        "sample-clip",
        help="write a short 4-camera sample clip and its rig, to try `handgraph run` on",
        description=(
            "Film a real photo (bus.jpg of the ultralytics wheel, AGPL-3.0, fetched from the package registry with pip "
            "and cached; never shipped with handgraph) on a moving plane with 4 calibrated cameras: cam0.mp4 ... cam3.mp4, "
            "rig.toml and truth.json (docs/frontend.md)."
        ),
    )
    add_sample_clip_arguments(sample)
    sample.set_defaults(func=cmd_sample_clip)


# ---------------------------------------------------------------------------------------------
# Registration


def add_parsers(sub) -> None:
    """Add detect, run, render, models and sample-clip to the `handgraph` command's subparsers."""
    from handgraph.clients.remote import add_remote_arguments
    from handgraph.estimators.methods import METHODS

    detect = sub.add_parser(
        "detect",
        help="2D hand keypoints of every camera from synchronised videos",
        description=(
            "Find each camera's hands in synchronised videos: person, body pose, keyframes, hand tracking forward and "
            "backward, 21 hand keypoints per hand (docs/frontend.md). Writes detections for `handgraph smooth`."
        ),
    )
    _add_detect_arguments(detect)
    detect.add_argument("--out", required=True, help="detections: .jsonl or .npz (docs/formats.md)")
    detect.set_defaults(func=cmd_detect)

    run = sub.add_parser(
        "run",
        help="from synchronised videos to 3D hands: detect, then smooth",
        description="Detect the hands in every video, then estimate 3D hands (in-process, or on a server with --server).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="methods:\n" + "\n".join(f"  {name:12s} {text}" for name, text in METHODS.items()),
    )
    _add_detect_arguments(run)
    run.add_argument("--out", required=True, help="3D output: .jsonl, .npz, .csv or .trc")
    run.add_argument("--detections-out", help="where the 2D detections go (default: OUT's name + .detections.jsonl)")
    run.add_argument("--method", choices=sorted(METHODS), default="batch", help="estimator (default: batch)")
    run.add_argument("--config", help="estimator configuration, .toml or .json (see EstimatorConfig)")
    run.add_argument("--workers", type=int, help="processes for batch windows (default: from config, 1)")
    add_remote_arguments(run)
    run.set_defaults(func=cmd_run)

    render = sub.add_parser(
        "render",
        help="overlay videos or images of detections and 3D hands, and a 3D plot",
        description=(
            "Draw each camera's detections (dots sized by confidence) and the reprojected 3D skeleton (with --poses) "
            "over its video, and plot the 3D hands (from --poses, else a per-frame DLT of the detections)."
        ),
    )
    _add_video_arguments(render)
    render.add_argument("--detections", required=True, help="2D detections: .jsonl or .npz")
    render.add_argument("--poses", help="3D estimate (.jsonl or .npz from smooth or run) to reproject")
    render.add_argument("--out", required=True, help="folder for the pictures")
    render.add_argument("--format", choices=("mp4", "png"), default="mp4", help="one mp4 per camera, or a folder of PNGs per camera (default: mp4)")
    render.add_argument("--frames", nargs="+", metavar="N|A:B[:S]", help="frame numbers to draw (default: all detected)")
    render.add_argument("--scale", type=float, default=1.0, help="size of the pictures relative to the videos (default: 1)")
    render.set_defaults(func=cmd_render)

    _add_models_parser(sub)
    _add_sample_clip_parser(sub)
