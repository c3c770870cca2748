"""The latest frame set a live run published, as the view serves it: thread-safe, lazily encoded.

:class:`LatestSet` keeps one thing per camera, the newest frame that camera had (with its 2D
hands), and the newest 3D poses and figures, each kept until a publish brings a new one (so the
images and the 3D hands may come from different threads of a run, each publishing its part).
Publishing only stores references and bumps the sequence number: nothing is resized or encoded until a page asks for a camera's image, and then
at most once per camera per published set (:class:`CameraFrame` caches its JPEG). A camera
absent from a set keeps showing its last frame, with the sequence number it came from, so a
page never asks for an image that is not there.
"""

from __future__ import annotations

import colorsys
import math
import threading
import time
import uuid
from dataclasses import dataclass

import cv2
import numpy as np

from handgraph.clients.rendering import draw_detections, hand_colour
from handgraph.estimators.skeleton import BONES, NUM_JOINTS
from handgraph.estimators.types import FrameDetections, FramePoses, HandSlot

VIEW_WIDTH = 480  # px: every camera image is served at most this wide, so the page stays light
JPEG_QUALITY = 80


class CameraFrame:
    """One camera's frame as published: the BGR image [H, W, 3] uint8 and its 2D hands
    (keypoints [N, 21, 2] pixels of the full image, confidence [N, 21], sides [N]). The JPEG,
    downscaled to :data:`VIEW_WIDTH` with the hands drawn on it, is made on first request."""

    def __init__(self, seq: int, image: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray, sides: tuple[str, ...]):
        self.seq = seq
        self.height, self.width = image.shape[:2]
        self._image = image
        self._hands = (keypoints, confidence, sides)
        self._jpeg: bytes | None = None
        self._lock = threading.Lock()  # one encode even when several requests come at once

    def jpeg(self, on_encode) -> bytes:
        """The overlay as JPEG bytes; ``on_encode()`` is called when this call encoded it."""
        with self._lock:
            if self._jpeg is None:
                ok, buffer = cv2.imencode(".jpg", self._overlay(), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                if not ok:
                    raise RuntimeError(f"could not encode a {self.width}x{self.height} frame as JPEG")
                self._jpeg = buffer.tobytes()
                self._image = None  # the full-size frame is no longer needed
                on_encode()
            return self._jpeg

    def _overlay(self) -> np.ndarray:
        """The frame at most VIEW_WIDTH wide, its 2D hands drawn at that size (thin lines
        stay thin, and drawing on the small image is cheaper)."""
        scale = min(1.0, VIEW_WIDTH / self.width)
        small = self._image
        if scale < 1.0:
            size = (VIEW_WIDTH, max(1, round(self.height * scale)))
            small = cv2.resize(self._image, size, interpolation=cv2.INTER_AREA)
        else:
            small = small.copy()  # drawn on below: the caller's array stays as it was
        keypoints, confidence, sides = self._hands
        # Pixel (0, 0) is the centre of the top-left pixel, so scale about the corner (-0.5, -0.5).
        draw_detections(small, (keypoints + 0.5) * scale - 0.5, confidence, sides)
        return small


def check_frame_set(frame_set: dict) -> None:
    """A clear error unless ``frame_set`` maps camera names to BGR images [H, W, 3] uint8."""
    if not isinstance(frame_set, dict):
        raise TypeError(f"frame_set must be a dict of camera name -> BGR image, got {type(frame_set).__name__}")
    for name, image in frame_set.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"frame_set: camera names must be non-empty strings, got {name!r}")
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
            raise ValueError(f"frame_set[{name!r}] must be a BGR image [H, W, 3] uint8, got {got}")
        if image.shape[0] == 0 or image.shape[1] == 0:
            raise ValueError(f"frame_set[{name!r}] is empty ({image.shape})")


def hands_of(detections: FrameDetections | None, camera: str) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """One camera's 2D hands from a frame's detections: keypoints [H, 21, 2], confidence
    [H, 21], sides [H]; none when the detections are None or lack the camera."""
    if detections is None or camera not in detections.cameras:
        return np.zeros((0, NUM_JOINTS, 2)), np.zeros((0, NUM_JOINTS)), ()
    c = detections.cameras.index(camera)
    # Copies (small): the caller may reuse its arrays for the next set before the page asks.
    return np.array(detections.keypoints[c], float), np.array(detections.confidence[c], float), tuple(slot.side for slot in detections.hands)


def check_detections(detections: FrameDetections | None) -> None:
    """A clear error unless ``detections`` is None or FrameDetections of consistent shapes."""
    if detections is None:
        return
    if not isinstance(detections, FrameDetections):
        raise TypeError(f"detections2d must be FrameDetections or None, got {type(detections).__name__}")
    C, H = len(detections.cameras), len(detections.hands)
    if np.shape(detections.keypoints) != (C, H, NUM_JOINTS, 2):
        raise ValueError(f"detections2d.keypoints must have shape [C, H, 21, 2] = {(C, H, NUM_JOINTS, 2)}, got {np.shape(detections.keypoints)}")
    if np.shape(detections.confidence) != (C, H, NUM_JOINTS):
        raise ValueError(f"detections2d.confidence must have shape [C, H, 21] = {(C, H, NUM_JOINTS)}, got {np.shape(detections.confidence)}")


def check_poses(poses: FramePoses | None) -> None:
    """A clear error unless ``poses`` is None or FramePoses of consistent shapes."""
    if poses is None:
        return
    if not isinstance(poses, FramePoses):
        raise TypeError(f"poses must be FramePoses or None, got {type(poses).__name__}")
    H = len(poses.hands)
    if np.shape(poses.joints) != (H, NUM_JOINTS, 3):
        raise ValueError(f"poses.joints must have shape [H, 21, 3] = {(H, NUM_JOINTS, 3)}, got {np.shape(poses.joints)}")
    if np.shape(poses.valid) != (H, NUM_JOINTS):
        raise ValueError(f"poses.valid must have shape [H, 21] = {(H, NUM_JOINTS)}, got {np.shape(poses.valid)}")


def css_colour(slot: HandSlot) -> str:
    """A hand's colour on the page: its side's overlay colour, the hue turned per person
    (person None or 0 keeps the overlay's colours, so 2D and 3D agree for one subject)."""
    b, g, r = hand_colour(slot.side).bgr
    hue, light, saturation = colorsys.rgb_to_hls(r / 255, g / 255, b / 255)
    hue = (hue + 0.19 * (slot.person or 0)) % 1.0
    red, green, blue = colorsys.hls_to_rgb(hue, light, saturation)
    return "#{:02x}{:02x}{:02x}".format(*(round(255 * v) for v in (red, green, blue)))


def poses_json(poses: FramePoses | None) -> dict | None:
    """The 3D hands for the page: per hand its label, side, track, person, colour and joints
    [21] of [x, y, z] metres or null where not valid."""
    if poses is None:
        return None
    hands = []
    for h, slot in enumerate(poses.hands):
        valid = np.asarray(poses.valid[h], bool) & np.isfinite(poses.joints[h]).all(axis=1)
        joints = [[round(float(v), 5) for v in poses.joints[h, j]] if valid[j] else None for j in range(NUM_JOINTS)]
        hands.append(
            {"label": slot.label, "side": slot.side, "track": slot.track, "person": slot.person, "colour": css_colour(slot), "joints": joints}
        )
    return {"frame": int(poses.frame), "time": float(poses.time), "hands": hands}


def plain(value):
    """``value`` as strict JSON can hold it: numpy scalars and arrays as Python numbers and
    lists, NaN and infinities as None, tuples as lists, keys as strings."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


@dataclass(frozen=True)
class _Published:
    """What one publish brought besides the images."""

    seq: int
    at: float  # time.time() of the publish
    poses: dict | None
    figures: dict


class LatestSet:
    """The newest published frame set (module docstring); every method may be called from any
    thread. ``encodes`` counts the JPEG encodes done so far."""

    def __init__(self):
        self.view_id = uuid.uuid4().hex[:12]  # lets a page tell a restarted view from this one
        self._lock = threading.Lock()
        self._cameras: dict[str, CameraFrame] = {}
        self._published = _Published(0, time.time(), None, {})
        self.encodes = 0

    def publish(self, frame_set: dict | None, detections: FrameDetections | None, poses: FramePoses | None, figures: dict | None) -> int:
        """Store a frame set (checked first, so nothing half-published); its sequence number.
        A part given as None keeps the last one published."""
        if frame_set is not None:
            check_frame_set(frame_set)
        check_detections(detections)
        check_poses(poses)
        if figures is not None and not isinstance(figures, dict):
            raise TypeError(f"figures must be a dict, got {type(figures).__name__}")
        # Converted now: the caller may reuse its arrays for the next set.
        pose_state = None if poses is None else poses_json(poses)
        figure_state = None if figures is None else plain(figures)
        with self._lock:
            previous = self._published
            seq = previous.seq + 1
            for name, image in (frame_set or {}).items():
                self._cameras[name] = CameraFrame(seq, image, *hands_of(detections, name))
            self._published = _Published(
                seq,
                time.time(),
                previous.poses if pose_state is None else pose_state,
                previous.figures if figure_state is None else figure_state,
            )
        return seq

    def jpeg(self, camera: str) -> bytes | None:
        """The camera's newest frame with its overlay as JPEG; None for a camera never published."""
        with self._lock:
            frame = self._cameras.get(camera)
        return None if frame is None else frame.jpeg(self._count_encode)

    def _count_encode(self) -> None:
        with self._lock:
            self.encodes += 1

    def state(self, frame_url) -> dict:
        """What /state serves (docs/frontend.md, "Live view"); ``frame_url(name, seq)`` names a
        camera's image."""
        with self._lock:
            published, cameras = self._published, dict(self._cameras)
        return {
            "view": self.view_id,
            "seq": published.seq,
            "age_s": round(time.time() - published.at, 3),
            "cameras": [
                {"name": name, "seq": frame.seq, "width": frame.width, "height": frame.height, "image": frame_url(name, frame.seq)}
                for name, frame in cameras.items()
            ],
            "bones": BONES.tolist(),
            "poses": published.poses,
            "figures": published.figures,
        }
