"""`handgraph render`: the detections and the reprojected 3D hands over each camera's video, and 3D plots."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from handgraph.clients.rendering import label, overlay_frame, skeleton_plot, trajectory_plot
from handgraph.estimators.io import read_detections, read_poses, read_rig
from handgraph.estimators.io.atomic import atomic_path
from handgraph.estimators.methods import estimate
from handgraph.estimators.types import Poses

from .detect import add_video_arguments, open_input_videos
from .errors import UsageError
from .outputs import check_output


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "render",
        help="overlay videos or images of detections and 3D hands, and a 3D plot",
        description=(
            "Draw each camera's detections (dots sized by confidence) and the reprojected 3D skeleton (with --poses) "
            "over its video, and plot the 3D hands (from --poses, else a per-frame DLT of the detections)."
        ),
    )
    add_video_arguments(parser)
    parser.add_argument("--detections", required=True, help="2D detections: .jsonl or .npz")
    parser.add_argument("--poses", help="3D estimate (.jsonl or .npz from smooth or run) to reproject")
    parser.add_argument("--out", required=True, help="folder for the pictures (created)")
    parser.add_argument("--format", choices=("mp4", "png"), default="mp4", help="one mp4 per camera, or a folder of PNGs per camera (default: mp4)")
    parser.add_argument("--frames", nargs="+", metavar="N|A:B[:S]", help="frame numbers to draw (default: all detected)")
    parser.add_argument("--scale", type=float, default=1.0, help="size of the pictures relative to the videos (default: 1)")
    parser.set_defaults(func=run)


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
            raise UsageError(f"--frames {token!r}: expected a frame number N or a range START:STOP[:STEP]") from None
    picked = np.flatnonzero(np.isin(frames, sorted(wanted)))
    if not picked.size:
        raise UsageError(f"--frames {' '.join(tokens)}: none of these frames is in the detections (frames {frames[0]}..{frames[-1]})")
    return picked


def _aligned_poses(detections, poses):
    """Poses on exactly the detections' frames (NaN where the estimate has none)."""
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


def _pictures(video, camera, detections, joints, picked, c: int, scale: float):
    """(frame, picture) for camera ``c`` at every picked frame: its detections and the 3D
    joints [T, H, 21, 3] reprojected over its video, labelled."""
    for i in picked:
        frame = int(detections.frames[i])
        image = overlay_frame(
            video.frame(frame),
            camera,
            detections.keypoints[i, c],
            detections.confidence[i, c],
            [slot.side for slot in detections.hands],
            joints[i],
        )
        if scale != 1.0:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        yield frame, label(image, f"{camera.name}  frame {frame}")


def _write_png(path: Path, image: np.ndarray) -> None:
    with atomic_path(path) as temporary:
        if not cv2.imwrite(str(temporary), image):
            raise UsageError(f"{path}: could not be written")


def _write_mp4(path: Path, pictures, fps: float) -> None:
    """The (frame, picture) pairs as one mp4 (mp4v), written whole or not at all."""
    with atomic_path(path) as temporary:
        writer = None
        try:
            for _, image in pictures:
                if writer is None:
                    writer = cv2.VideoWriter(str(temporary), cv2.VideoWriter_fourcc(*"mp4v"), fps, (image.shape[1], image.shape[0]))
                    if not writer.isOpened():
                        raise UsageError(f"{path}: this OpenCV cannot write mp4 (no mp4v encoder); use --format png")
                writer.write(image)
        finally:
            if writer is not None:
                writer.release()


def run(args) -> int:
    out = check_output(args.out, [args.rig, *args.videos, args.detections, args.poses], kind="folder")
    rig = read_rig(args.rig, units=args.units)
    detections = read_detections(args.detections, cameras=rig.names)
    poses = read_poses(args.poses) if args.poses else None
    if args.scale <= 0:
        raise UsageError(f"--scale must be positive, got {args.scale}")
    picked = _frame_selection(args.frames, detections.frames)
    aligned = _aligned_poses(detections, poses)
    written: list[Path] = []
    with open_input_videos(args) as videos:
        if len(videos.cameras) != len(rig):
            raise UsageError(f"{len(videos.cameras)} videos for a rig of {len(rig)} cameras ({', '.join(rig.names)})")
        last = int(detections.frames[picked].max())
        if last >= videos.length:
            raise UsageError(f"the detections reach frame {last}, the videos (after --offsets) end at frame {videos.length - 1}")
        out.mkdir(parents=True, exist_ok=True)
        step = int(np.median(np.diff(detections.frames[picked]))) if len(picked) > 1 else 1
        fps = videos.fps / max(1, step)  # the detections' own rate (a detect --stride plays at its speed)
        for c, camera in enumerate(rig.names):
            pictures = _pictures(videos.cameras[c], rig[camera], detections, aligned.joints, picked, c, args.scale)
            if args.format == "png":
                target = out / camera
                target.mkdir(exist_ok=True)
                for frame, image in pictures:
                    _write_png(target / f"{frame:06d}.png", image)
            else:
                target = out / f"{camera}.mp4"
                _write_mp4(target, pictures, fps)
            written.append(target)
    if poses is not None:
        estimate_3d, title = poses, "estimate"
    else:  # no estimate given: a quick per-frame triangulation of the detections
        estimate_3d, title = estimate(rig, detections, method="dlt"), "DLT of the detections"
    if estimate_3d.valid.any():
        written.append(trajectory_plot(out / "trajectory.png", {title: estimate_3d}))
        skeleton = skeleton_plot(out / "skeleton.png", estimate_3d, title)
        if skeleton is not None:
            written.append(skeleton)
    print(f"{out}: {len(picked)} frames x {len(rig)} cameras ({args.format}); " + ", ".join(p.name for p in written))
    return 0
