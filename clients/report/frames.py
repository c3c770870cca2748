"""One frame of each camera with the estimated hands reprojected over it (rendering.py's
overlay), small enough to embed in the page: downscaled to :data:`WIDTH` pixels wide, JPEG."""

from __future__ import annotations

import base64
from dataclasses import dataclass

import cv2
import numpy as np

from handgraph.clients.rendering import label, overlay_frame
from handgraph.estimators.camera import Rig
from handgraph.estimators.types import Poses

WIDTH = 640  # px: readable in the page, about 50 KB a camera
JPEG_QUALITY = 80
NO_DETECTIONS = (np.zeros((0, 21, 2)), np.zeros((0, 21)), [])  # the report draws the estimate alone


@dataclass(frozen=True)
class CameraFrame:
    camera: str
    frame: int
    src: str  # data:image/jpeg;base64,...


def fullest_frame(poses: Poses) -> int:
    """The row of ``poses`` with the most valid joints (the first such): the frame shown."""
    return int(np.argmax(poses.valid.sum(axis=(1, 2))))


def downscaled(image: np.ndarray, width: int = WIDTH) -> np.ndarray:
    """A BGR image [H, W, 3] at ``width`` pixels wide (never enlarged)."""
    if image.shape[1] <= width:
        return image
    return cv2.resize(image, (width, round(image.shape[0] * width / image.shape[1])), interpolation=cv2.INTER_AREA)


def jpeg_data_uri(image: np.ndarray) -> str:
    """A BGR image [H, W, 3] as a JPEG data: URI."""
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("OpenCV could not encode a JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(encoded.tobytes()).decode("ascii")


def camera_frames(poses: Poses, rig: Rig, videos: list, row: int | None = None) -> list[CameraFrame]:
    """Each camera's picture at one row of ``poses`` (default :func:`fullest_frame`), in the
    rig's order. videos: one frame source per rig camera, ``frame(n)`` giving frame number n as
    BGR (the front end's CameraStream)."""
    row = fullest_frame(poses) if row is None else row
    number = int(poses.frames[row])
    pictures = []
    for name, video in zip(rig.names, videos, strict=True):
        image = downscaled(overlay_frame(video.frame(number), rig[name], *NO_DETECTIONS, poses.joints[row]))  # label after: text sized for 640 px
        pictures.append(CameraFrame(name, number, jpeg_data_uri(label(image, f"{name}  frame {number}"))))
    return pictures
