"""Pictures a person would rather look at than read: a camera overlay and a 3D trajectory plot."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from handgraph.estimators.camera import Rig
from handgraph.estimators.skeleton import BONES
from handgraph.estimators.types import Detections, Poses

# BGR colours: detections in the hand's colour, the reprojected 3D skeleton in white over it.
_HAND_COLOURS = {"left": (30, 150, 255), "right": (60, 60, 230)}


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
        for a, b in BONES:
            if np.all(np.isfinite(pixels[[a, b]])):
                pa, pb = (tuple(int(round(x)) for x in pixels[k]) for k in (a, b))
                cv2.line(canvas, pa, pb, (235, 235, 235), 3, cv2.LINE_AA)
    for h, slot in enumerate(detections.hands):
        colour = _HAND_COLOURS.get(slot.side, (0, 255, 0))
        for (u, v), conf in zip(detections.keypoints[frame_index, c, h], detections.confidence[frame_index, c, h]):
            if conf > 0 and np.isfinite(u):
                cv2.circle(canvas, (int(round(u)), int(round(v))), int(3 + 9 * conf), colour, -1, cv2.LINE_AA)
    if scale != 1.0:
        canvas = cv2.resize(canvas, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return canvas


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
    if not cv2.imwrite(str(path), image):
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
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
