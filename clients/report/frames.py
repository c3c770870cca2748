"""One frame of each camera with the estimated hands reprojected over it (rendering.py's
overlay), small enough to embed in the page: cut to the region of the hands (hands are small in
a 4K view of a room, and unreadable once the whole view is 640 px wide), downscaled to
:data:`WIDTH` pixels wide, JPEG."""

from __future__ import annotations

import base64
from dataclasses import dataclass

import cv2
import numpy as np

from handgraph.clients.rendering import overlay_frame
from handgraph.estimators.camera import Camera, Rig
from handgraph.estimators.types import Poses

WIDTH = 640  # px: readable in the page, about 50 KB a camera
JPEG_QUALITY = 80
NO_DETECTIONS = (np.zeros((0, 21, 2)), np.zeros((0, 21)), [])  # the report draws the estimate alone
MARGIN = 0.6  # around the hands' box, in parts of its size
MIN_CROP = 0.12  # the crop's smallest side, in parts of the view's larger side: some of the scene stays in view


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


def hands_region(camera: Camera, joints: np.ndarray) -> tuple[slice, slice]:
    """(rows, columns) of the camera's image around the projections of ``joints`` [H, 21, 3]
    (NaN: none), with a margin; the whole image when no joint falls in it."""
    width, height = camera.size
    pixels = camera.project(joints.reshape(-1, 3))
    inside = np.isfinite(pixels).all(axis=1) & (pixels[:, 0] >= 0) & (pixels[:, 0] < width) & (pixels[:, 1] >= 0) & (pixels[:, 1] < height)
    if not inside.any():
        return slice(0, height), slice(0, width)
    low, high = pixels[inside].min(axis=0), pixels[inside].max(axis=0)
    half = np.maximum((high - low) * (0.5 + MARGIN), MIN_CROP * max(width, height) / 2)
    centre = (low + high) / 2
    left, top = np.clip(np.floor(centre - half), 0, None).astype(int)
    right, bottom = np.minimum(np.ceil(centre + half), (width, height)).astype(int)
    return slice(top, bottom), slice(left, right)


def camera_frames(poses: Poses, rig: Rig, videos: list, row: int | None = None) -> list[CameraFrame]:
    """Each camera's picture at one row of ``poses`` (default :func:`fullest_frame`), in the
    rig's order, cut to :func:`hands_region`. videos: one frame source per rig camera,
    ``frame(n)`` giving frame number n as BGR (the front end's CameraStream)."""
    row = fullest_frame(poses) if row is None else row
    number = int(poses.frames[row])
    pictures = []
    for name, video in zip(rig.names, videos, strict=True):
        camera = rig[name]
        rows, columns = hands_region(camera, poses.joints[row])
        image = overlay_frame(video.frame(number), camera, *NO_DETECTIONS, poses.joints[row])[rows, columns]
        pictures.append(CameraFrame(name, number, jpeg_data_uri(downscaled(image))))
    return pictures
