"""Benchmark of the front end (videos -> 2D hand keypoints) on this CPU, at 1080p and 4K.

    python bench/bench_frontend.py                 # about 3 minutes on 2 cores
    python bench/bench_frontend.py --frames 8 --no-write   # a quick look

Measures, with the offline default models (MediaPipe's, on onnxruntime's CPU provider):
1. milliseconds per frame of each stage on one camera's frame: video decoding (mp4v), person
   detection, body pose, hand keypoints (one hand, as the tracker runs it), palm re-detection
   (one window around a lost hand); and the person + body stages of 4 cameras batched
   against one at a time;
2. frames per second of ``detect`` on a 4-camera clip (a real photo with two visible hands on a
   plane moving in front of four calibrated cameras, as in the end-to-end test).
The frames are the man by the bus in bus.jpg from the ultralytics wheel (the test photo,
fetched with pip download if the test cache lacks it), scaled to 90 % of each resolution's
height: a close view, as operating-room cameras have, with hands about 60 px tall at 1080p. It prints a table and
rewrites its section of docs/benchmarks.md. Absolute times are noisy on a shared machine.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from handgraph.clients.frontend import mediapipe_models as mm
from handgraph.clients.frontend.pipeline import (
    build_front_end,
    detect,
    detect_persons,
    estimate_poses,
)
from handgraph.clients.frontend.runtime import import_onnxruntime
from handgraph.clients.frontend.sample_clip import load_photo, write_video
from handgraph.clients.frontend.tracking import LandmarkTracker
from handgraph.estimators.camera import Camera, Rig
from report import command_line, machine, write_section

RESOLUTIONS = {"1080p": (1920, 1080), "4K": (3840, 2160)}


def framed(photo: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The photo scaled to 90 % of the frame's height, centred on grey."""
    width, height = size
    rows = round(0.9 * height)
    scaled = cv2.resize(photo, (round(photo.shape[1] * rows / photo.shape[0]), rows), interpolation=cv2.INTER_LINEAR)
    frame = np.full((height, width, 3), 90, np.uint8)
    x0, y0 = (width - scaled.shape[1]) // 2, (height - rows) // 2
    frame[y0 : y0 + rows, x0 : x0 + scaled.shape[1]] = scaled
    return frame


def timed(function, repeats: int) -> float:
    """Median milliseconds of ``function()`` over ``repeats`` calls, after one warm-up call."""
    function()
    samples = []
    for _ in range(repeats):
        tick = time.perf_counter()
        function()
        samples.append((time.perf_counter() - tick) * 1000)
    return float(np.median(samples))


def decode_ms(path: Path) -> float:
    capture = cv2.VideoCapture(str(path))
    count, tick = 0, time.perf_counter()
    while capture.read()[0]:
        count += 1
    return (time.perf_counter() - tick) * 1000 / max(count, 1)


def stage_table(photo: np.ndarray, front, scratch: Path, repeats: int) -> tuple[list[tuple], dict]:
    rows, batching = [], {}
    for label, size in RESOLUTIONS.items():
        image = framed(photo, size)
        clip = write_video(scratch / f"stage_{label}.mp4", [image] * 10, fps=30.0)
        persons = front.person(image)
        person = persons.person(0)
        pose = front.pose(image, person)
        boxes = mm.hand_boxes_from_pose(pose)
        box = boxes.get("left") or next(iter(boxes.values()))
        tracker = LandmarkTracker(front.hand, front.palm)
        tracker.init(image, box)
        window = int(2.5 * max(box.size))
        x0, y0 = max(0, int(box.centre[0] - window / 2)), max(0, int(box.centre[1] - window / 2))
        crop = np.ascontiguousarray(image[y0 : y0 + window, x0 : x0 + window])
        stages = {
            "decode (mp4v)": decode_ms(clip),
            "person detection": timed(lambda image=image: front.person(image), repeats),
            "body pose": timed(lambda image=image, person=person: front.pose(image, person), repeats),
            "hand keypoints, per hand (tracking step)": timed(lambda image=image, tracker=tracker: tracker.update(image), repeats),
            "palm re-detection, per lost hand": timed(lambda crop=crop: front.palm(crop), repeats),
        }
        per_camera = stages["decode (mp4v)"] + stages["person detection"] + stages["body pose"] + 2 * stages["hand keypoints, per hand (tracking step)"]
        rows.append((label, size, stages, per_camera))
        images = [image] * 4
        one_by_one = timed(lambda images=images: [front.pose(i, front.person(i).person(0)) for i in images], max(3, repeats // 3))
        together = timed(lambda images=images: estimate_poses(front.pose, images, detect_persons(front.person, images)), max(3, repeats // 3))
        batching[label] = (one_by_one, together)
    return rows, batching


def scene_clip(photo: np.ndarray, size: tuple[int, int], frames: int, folder: Path) -> tuple[Rig, list[Path]]:
    """The photo on a plane moving in front of 4 cameras (as tests/clients/frontend/test_frontend_e2e.py)."""
    width, height = size
    metres_per_pixel = 1.2 / photo.shape[0]  # the photo is 1.2 m tall
    focal = 0.9 * height * 2.5 / 1.2  # it fills 90 % of the frame's height at 2.5 m
    cameras = []
    for i, azimuth in enumerate(np.radians(np.linspace(-25, 25, 4))):
        eye = (2.5 * math.sin(azimuth), -2.5 * math.cos(azimuth), 1.0 + 0.15 * (i % 2))
        cameras.append(Camera.look_at(f"cam{i}", eye, (0.0, 0.0, 1.0), focal_px=focal, size=size))
    rig = Rig(tuple(cameras))
    paths = []
    for camera in rig:
        views = []
        for t in range(frames):
            yaw = math.radians(0.5 * t)
            centre = np.array([0.004 * t, 0.0, 1.0])
            ex, ey = np.array([math.cos(yaw), math.sin(yaw), 0.0]), np.array([0.0, 0.0, -1.0])
            origin = centre - metres_per_pixel * ((photo.shape[1] - 1) / 2 * ex + (photo.shape[0] - 1) / 2 * ey)
            H = camera.K @ np.stack([metres_per_pixel * camera.R @ ex, metres_per_pixel * camera.R @ ey, camera.R @ origin + camera.t], axis=1)
            views.append(cv2.warpPerspective(photo, H, size, flags=cv2.INTER_LINEAR, borderValue=(90, 90, 90)))
        paths.append(write_video(folder / f"{camera.name}_{width}x{height}.mp4", views, fps=30.0))
    return rig, paths


def clip_table(photo: np.ndarray, front, scratch: Path, frames: int) -> list[tuple]:
    rows = []
    for label, size in RESOLUTIONS.items():
        rig, paths = scene_clip(photo, size, frames, scratch)
        report: dict = {}
        tick = time.perf_counter()
        detections = detect(paths, rig, front, report=report, progress=False)
        wall = time.perf_counter() - tick
        seen = (detections.confidence > 0).any(axis=-1).mean()
        rows.append((label, frames, wall, report, seen))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="frames of the 4-camera clip (default 20)")
    parser.add_argument("--repeats", type=int, default=15, help="timed calls per stage (default 15)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = parser.parse_args()

    photo = load_photo()
    front = build_front_end()
    ort = import_onnxruntime()

    with tempfile.TemporaryDirectory(prefix="handgraph-bench-") as scratch:
        stages, batching = stage_table(photo, front, Path(scratch), args.repeats)
        clips = clip_table(photo, front, Path(scratch), args.frames)

    names = list(stages[0][2])
    lines = [
        "## Front end (videos to 2D hand keypoints)",
        "",
        (
            f"Command: `{command_line()}` ({machine()}, onnxruntime {ort.__version__} on the CPU provider, its default "
            "threads; 2 cores shared with other work, so times vary by about 30 % between runs). Offline default models "
            "(MediaPipe pose_detection, pose_landmark_full, hand_landmark_full, palm_detection_full, converted to ONNX). "
            "Frames: the man by the bus in bus.jpg (the test photo), scaled to 90 % of the frame's height."
        ),
        "",
        "### Milliseconds per frame and stage, one camera",
        "",
        "| stage | " + " | ".join(f"{label} ({w}x{h})" for label, (w, h), _, _ in stages) + " |",
        "|---|" + "---:|" * len(stages),
    ]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(f"{row[2][name]:.1f}" for row in stages) + " |")
    lines.append("| **one camera-frame, two hands** (decode + person + body + 2 hands) | " + " | ".join(f"**{row[3]:.0f}**" for row in stages) + " |")
    lines += [
        "",
        (
            "Palm re-detection runs only for a hand the tracker lost, on a window 2.5 times the hand's box. "
            "Person and body for 4 cameras, one at a time vs batched in one run per model: "
            + "; ".join(f"{label} {a:.0f} ms vs {b:.0f} ms" for label, (a, b) in batching.items())
            + ". The models see fixed-size crops (224-256 px), so their cost does not grow with the frame: what grows "
            "is decoding and the crops' resampling from the full frame."
        ),
        "",
        f"### `detect` on a 4-camera clip ({args.frames} frames, two hands)",
        "",
        "| resolution | wall s | frames/s (4 views each) | camera-frames/s | body pass s | hands pass s | tracks | views with a hand % |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, frames, wall, report, seen in clips:
        timings = report["timings_s"]
        lines.append(
            f"| {label} | {wall:.1f} | {frames / wall:.2f} | {4 * frames / wall:.1f} | {timings['body']:.1f} | "
            f"{timings['hands']:.1f} | {report['tracks']} | {seen * 100:.0f} |"
        )
    lines += [
        "",
        (
            "The body pass (decode, person detection and body pose of every frame and camera) and the hands pass "
            "(tracking, which runs the hand model once per hand and frame) are timed inside `detect`; a 300-frame "
            "recording of 4 cameras takes about 300 / (frames/s) seconds, against the published pipeline's 30-45 "
            "minutes per 300-frame sequence on a laptop GPU."
        ),
        "",
        (
            "**GPU (not measured: no GPU here).** Every model takes `providers=\"cuda\"` (`--providers cuda`), which "
            "puts its session on onnxruntime's CUDA provider where onnxruntime-gpu is installed (it falls back to "
            "the CPU with a warning otherwise). What would change: the four models are small (224-256 px inputs, "
            "a few GFLOP at most), so on a GPU each call costs roughly its launch and transfer overhead, about "
            "1-3 ms, and the batched person and body runs of all cameras cost about one call; the model rows of "
            "the table would shrink by an order of magnitude and stop depending on the number of cameras. What "
            "would not: video decoding (FFmpeg on the CPU; at 4K it becomes the largest row, so NVDEC decoding "
            "would be the next step), the crops' resampling from full frames (OpenCV on the CPU), and the "
            "tracking loop, which runs one hand crop at a time because each crop comes from the previous frame's "
            "keypoints. On a GPU the next gains are batching the hand crops of all cameras and hands of a frame "
            "(tracks of different cameras are independent) and decoding on the GPU; on this CPU neither pays "
            "(a batch of 4 hand crops costs 4 single runs)."
        ),
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section("bench_frontend", body)


if __name__ == "__main__":
    main()
