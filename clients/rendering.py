"""Pictures a person would rather look at than read: camera overlays and 3D plots of the hands.

Two overlays of detections and the reprojected estimate: :func:`overlay_image` for the demo's
one 4K close-up (fixed line and dot sizes, on a grey canvas by default), :func:`overlay_frame`
for ``handgraph render``'s every frame of every video (sizes follow each hand's size in the
image, so small hands in large frames stay readable). Both draw each hand in its colour of
:data:`HAND_COLOURS` and the estimate in white; the plots use the same colours.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from handgraph.estimators.camera import Camera, Rig
from handgraph.estimators.io.atomic import atomic_path
from handgraph.estimators.skeleton import BONES
from handgraph.estimators.types import Detections, Poses


@dataclass(frozen=True)
class HandColour:
    """One hand's colour, as OpenCV draws it (BGR) and as matplotlib names it."""

    bgr: tuple[int, int, int]
    plot: str


# Detections in the hand's colour (orange left, red right), the reprojected 3D skeleton in white.
HAND_COLOURS = {"left": HandColour((30, 150, 255), "tab:orange"), "right": HandColour((60, 60, 230), "tab:red")}
OTHER_HAND = HandColour((0, 255, 0), "tab:blue")  # a side that is neither
ESTIMATE_BGR = (235, 235, 235)


def hand_colour(side: str) -> HandColour:
    """The colour of a hand slot's side ("left", "right"; OTHER_HAND for anything else)."""
    return HAND_COLOURS.get(side, OTHER_HAND)


def _pixel(point) -> tuple[int, int]:
    """The pixel nearest a point (u, v)."""
    return int(np.rint(point[0])), int(np.rint(point[1]))


def _draw_bones(canvas: np.ndarray, pixels: np.ndarray, seen: np.ndarray, colour, width: int) -> None:
    """One hand's bones between the joints ``seen`` ([21] bool) of ``pixels`` ([21, 2])."""
    for a, b in BONES:
        if seen[a] and seen[b]:
            cv2.line(canvas, _pixel(pixels[a]), _pixel(pixels[b]), colour, width, cv2.LINE_AA)


def overlay_image(
    rig: Rig,
    camera: str,
    frame_index: int,
    detections: Detections,
    poses: Poses,
    image: np.ndarray | None = None,
    scale: float = 0.5,
) -> np.ndarray:
    """A BGR image of one camera at one frame: each detected keypoint as a dot sized by its
    confidence, and the 3D estimate's skeleton projected on top. Without an image, a grey
    canvas of the camera's size stands in."""
    cam = rig[camera]
    width, height = cam.size
    canvas = np.full((height, width, 3), 60, np.uint8) if image is None else image.copy()
    c = detections.cameras.index(camera)
    row = int(np.flatnonzero(poses.frames == detections.frames[frame_index])[0])
    # The estimate first, thin and pale; the detections on top, sized by confidence.
    for h in range(len(poses.hands)):
        pixels = cam.project(poses.joints[row, h])
        _draw_bones(canvas, pixels, np.isfinite(pixels).all(axis=1), ESTIMATE_BGR, 3)
    for h, slot in enumerate(detections.hands):
        colour = hand_colour(slot.side).bgr
        for (u, v), conf in zip(detections.keypoints[frame_index, c, h], detections.confidence[frame_index, c, h]):
            if conf > 0 and np.isfinite(u):
                cv2.circle(canvas, _pixel((u, v)), int(3 + 9 * conf), colour, -1, cv2.LINE_AA)
    if scale != 1.0:
        canvas = cv2.resize(canvas, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return canvas


def overlay_frame(image: np.ndarray, camera: Camera, keypoints: np.ndarray, confidence: np.ndarray, sides, joints: np.ndarray) -> np.ndarray:
    """One camera's frame with its detections and the reprojected 3D skeleton.

    keypoints: [H, 21, 2] pixels, confidence: [H, 21], sides: [H]; joints: [H', 21, 3] metres
    (NaN: none). Lines and dots scale with each hand's size in the image, so small hands in
    large frames stay readable (:func:`overlay_image` draws for 4K close-ups).
    """
    canvas = image.copy()
    for hand in joints:
        pixels = camera.project(hand)
        extent = np.nanmax(np.ptp(pixels, axis=0)) if np.isfinite(pixels).any() else 0.0
        width = int(np.clip(extent / 60, 1, 4))
        _draw_bones(canvas, pixels, np.isfinite(pixels).all(axis=1), ESTIMATE_BGR, width)
    draw_detections(canvas, keypoints, confidence, sides)
    return canvas


def draw_detections(canvas: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray, sides) -> None:
    """Draw one camera's 2D hands on ``canvas`` (BGR, in place), each in its side's colour:
    keypoints [H, 21, 2] pixels, confidence [H, 21] (0 or NaN pixels: not drawn), sides [H].
    Dots scale with each hand's size in the image and with their confidence."""
    for points, conf, side in zip(keypoints, confidence, sides):
        seen = (conf > 0) & np.isfinite(points).all(axis=1)
        if not seen.any():
            continue
        extent = float(np.max(np.ptp(points[seen], axis=0))) if seen.sum() > 1 else 40.0
        colour = hand_colour(side).bgr
        _draw_bones(canvas, points, seen, colour, 1)
        for (u, v), c in zip(points[seen], conf[seen]):
            radius = int(np.rint(np.clip(extent / 40, 1.5, 8) * (0.5 + 0.5 * c)))
            cv2.circle(canvas, _pixel((u, v)), radius, colour, -1, cv2.LINE_AA)


def label(image: np.ndarray, text: str) -> np.ndarray:
    """The image (drawn on, and returned) with ``text`` at its top left, white edged in black."""
    scale = max(0.5, image.shape[1] / 1600)
    cv2.putText(image, text, (12, int(30 * scale) + 6), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(image, text, (12, int(30 * scale) + 6), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return image


def busiest_view(detections: Detections, cameras: list[str]) -> tuple[str, int]:
    """(camera, frame index) among ``cameras`` where the most keypoints were detected."""
    index = [detections.cameras.index(name) for name in cameras]
    counts = (detections.confidence[:, index] > 0).sum(axis=(2, 3))  # [T, len(cameras)]
    t, k = np.unravel_index(int(np.argmax(counts)), counts.shape)
    return cameras[k], int(t)


def crop_to_content(image: np.ndarray, margin: int = 60) -> np.ndarray:
    """The image cut to the region that differs from its corner colour, plus a margin."""
    background = image[0, 0].astype(int)
    mask = np.any(np.abs(image.astype(int) - background) > 10, axis=-1)
    if not mask.any():
        return image
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    top, bottom = max(rows[0] - margin, 0), min(rows[-1] + margin, image.shape[0])
    left, right = max(cols[0] - margin, 0), min(cols[-1] + margin, image.shape[1])
    return image[top:bottom, left:right]


def with_caption(image: np.ndarray, lines: list[str], scale: float = 0.8) -> np.ndarray:
    """The image under a band of text lines, widened to fit them."""
    font, thickness = cv2.FONT_HERSHEY_SIMPLEX, 2
    sizes = [cv2.getTextSize(line, font, scale, thickness)[0] for line in lines]
    line_height = max(h for _, h in sizes) + 14
    width = max([image.shape[1]] + [w + 30 for w, _ in sizes])
    band = np.full((line_height * len(lines) + 16, width, 3), 40, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(band, line, (15, line_height * (k + 1)), font, scale, (235, 235, 235), thickness, cv2.LINE_AA)
    body = np.full((image.shape[0], width, 3), image[0, 0], np.uint8)
    body[:, : image.shape[1]] = image
    return np.vstack([band, body])


def write_overlay(path: str | Path, image: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temporary:
        if not cv2.imwrite(str(temporary), image):
            raise OSError(f"could not write {path}")
    return path


def trajectory_plot(path: str | Path, estimates: dict[str, Poses], truth: np.ndarray | None = None, joint: int = 8) -> Path:
    """A PNG of one joint's 3D trajectory per hand (index fingertip by default), one line per
    method, with the truth dashed when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    any_poses = next(iter(estimates.values()))
    hands = any_poses.hands
    fig = plt.figure(figsize=(6 * len(hands), 5.5))
    for h, slot in enumerate(hands):
        ax = fig.add_subplot(1, len(hands), h + 1, projection="3d")
        if truth is not None:
            ax.plot(*truth[:, h, joint].T, "k--", linewidth=1.2, label="truth")
        for name, poses in estimates.items():
            ax.plot(*poses.joints[:, h, joint].T, linewidth=1.0, label=name)
        ax.set_title(f"{slot.label} hand, joint {joint}")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=110)
    plt.close(fig)
    return path


def skeleton_plot(path: Path, poses: Poses, title: str) -> Path | None:
    """A 3D picture of the hands at the frame where most joints are valid (None: no valid joint)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not len(poses) or not poses.valid.any():
        return None
    t = int(np.argmax(poses.valid.sum(axis=(1, 2))))
    fig = plt.figure(figsize=(6, 5.5))
    ax = fig.add_subplot(projection="3d")
    for h, slot in enumerate(poses.hands):
        joints = poses.joints[t, h]
        colour = hand_colour(slot.side).plot
        for a, b in BONES:
            if np.isfinite(joints[[a, b]]).all():
                ax.plot(*joints[[a, b]].T, color=colour, linewidth=2)
        ax.scatter(*joints.T, s=8, color=colour, label=slot.label)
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
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=110)
    plt.close(fig)
    return path
