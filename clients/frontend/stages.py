"""The front end's stages as interfaces: person detector, body pose, hand tracker, hand keypoints.

Each implementation is a small class that owns its model (an onnxruntime session, usually) and
does its own pre- and post-processing; the pipeline only sees the types below. Nothing here runs
a model.

Conventions shared by every stage:

- Images are numpy arrays ``[H, W, 3]`` uint8 in BGR order, as ``cv2.imread`` and
  ``cv2.VideoCapture.read`` return them. A stage that needs RGB converts it itself.
- Pixel coordinates are ``(x, y)`` = (column, row) with (0, 0) at the *centre* of the top-left
  pixel (the OpenCV convention of this project, docs/formats.md), so the image spans
  ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``. Every box and keypoint a stage returns is in the pixels
  of the image it was given, whatever crop or resize it used inside.
- Scores and confidences are floats in [0, 1]; NaN pixels with confidence 0 mark a missing point.
- Sides are the subject's own ``"left"`` / ``"right"`` (not the side of the image they appear on),
  as in :data:`handgraph.estimators.types.HAND_SIDES`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from handgraph.estimators.types import HAND_SIDES

NUM_HAND_JOINTS = 21  # the joint order of docs/formats.md (wrist, thumb 1-4, index 5-8, ..., pinky 17-20)


def _check_side(side: str | None, field_name: str) -> None:
    if side is not None and side not in HAND_SIDES:
        raise ValueError(f"{field_name} must be one of {HAND_SIDES} or None, got {side!r}")


# ---------------------------------------------------------------------------------------------
# Person detection


@dataclass(frozen=True, eq=False)
class PersonBox:
    """One detected person.

    box: [4] x1, y1, x2, y2 image pixels. score: detector confidence.
    keypoints: [P, 2] pixels or None: alignment points some detectors give with the box
    (MediaPipe's pose_detection: hip centre, a point above the head, ...), which a matching pose
    model may use to rotate its crop; detectors without them leave None.
    """

    box: np.ndarray
    score: float
    keypoints: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PersonBoxes:
    """All persons a detector found in one image, most confident first.

    boxes: [N, 4] x1, y1, x2, y2 image pixels (float). scores: [N].
    keypoints: [N, P, 2] pixels or None (see :class:`PersonBox`).
    """

    boxes: np.ndarray
    scores: np.ndarray
    keypoints: np.ndarray | None = None

    def __post_init__(self):
        boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if len(scores) != len(boxes):
            raise ValueError(f"scores has {len(scores)} entries, boxes has {len(boxes)}; expected one score per box")
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "scores", scores)
        if self.keypoints is not None:
            keypoints = np.asarray(self.keypoints, dtype=np.float64)
            if keypoints.ndim != 3 or keypoints.shape[0] != len(boxes) or keypoints.shape[2] != 2:
                raise ValueError(f"keypoints must have shape [N, P, 2] with N = {len(boxes)}, got {keypoints.shape}")
            object.__setattr__(self, "keypoints", keypoints)

    def __len__(self) -> int:
        return len(self.boxes)

    def person(self, index: int) -> PersonBox:
        keypoints = None if self.keypoints is None else self.keypoints[index]
        return PersonBox(self.boxes[index], float(self.scores[index]), keypoints)


class PersonDetector(ABC):
    """Finds people in an image."""

    @abstractmethod
    def __call__(self, image: np.ndarray) -> PersonBoxes:
        """image: [H, W, 3] uint8 BGR -> the persons found, most confident first (possibly none)."""


# ---------------------------------------------------------------------------------------------
# Body / whole-body pose


@dataclass(frozen=True)
class HandJoints:
    """Where one hand lies among a pose model's keypoints.

    indices: into the pose's [K] keypoints. With ``full_hand`` they are the hand's 21 joints in
    the order of docs/formats.md (whole-body models: COCO-WholeBody 91-111 left, 112-132 right).
    Without it they are seed points that only locate the hand (body-only models such as
    MediaPipe pose: wrist, pinky, index, thumb = 15, 17, 19, 21 left and 16, 18, 20, 22 right);
    the wrist comes first in either case.
    """

    side: str
    indices: tuple[int, ...]
    full_hand: bool

    def __post_init__(self):
        _check_side(self.side, "HandJoints.side")
        if self.full_hand and len(self.indices) != NUM_HAND_JOINTS:
            raise ValueError(f"a full hand has {NUM_HAND_JOINTS} indices, got {len(self.indices)}")

    def take(self, pose: BodyPose) -> tuple[np.ndarray, np.ndarray]:
        """This hand's points of ``pose``: ([n, 2] pixels, [n] scores)."""
        index = list(self.indices)
        return pose.keypoints[index], pose.scores[index]


@dataclass(frozen=True, eq=False)
class BodyPose:
    """One person's body or whole-body keypoints.

    keypoints: [K, 2] image pixels. scores: [K] per-keypoint confidence.
    box: [4] x1, y1, x2, y2 pixels of the person box the pose was estimated in.
    """

    keypoints: np.ndarray
    scores: np.ndarray
    box: np.ndarray


class PoseEstimator(ABC):
    """Estimates one person's body (or whole-body) keypoints inside a person box.

    Subclasses set ``num_keypoints`` (K) and ``hand_joints`` (one :class:`HandJoints` per side
    present in their keypoints), which tells the front end where to look for hands and, for
    whole-body models, gives the hand joints whose confidence picks the keyframes.
    """

    num_keypoints: int
    hand_joints: Mapping[str, HandJoints]

    @abstractmethod
    def __call__(self, image: np.ndarray, person: PersonBox) -> BodyPose:
        """image: [H, W, 3] uint8 BGR; person: from a :class:`PersonDetector` -> [K] keypoints."""


# ---------------------------------------------------------------------------------------------
# Hand regions, tracking and keypoints


@dataclass(frozen=True)
class HandBox:
    """A hand region: a rectangle of any rotation in image pixels.

    centre: (x, y) pixels. size: (width, height) pixels along the box's own axes.
    rotation: radians; the box's x axis points along (cos r, sin r) in the image (x right, y
    down), so a positive r turns the box clockwise on screen. 0 is an axis-aligned box; this is
    the sense of MediaPipe's NormalizedRect.rotation. side: "left", "right" or None if unknown.
    """

    centre: tuple[float, float]
    size: tuple[float, float]
    rotation: float = 0.0
    side: str | None = None

    def __post_init__(self):
        _check_side(self.side, "HandBox.side")
        object.__setattr__(self, "centre", (float(self.centre[0]), float(self.centre[1])))
        object.__setattr__(self, "size", (float(self.size[0]), float(self.size[1])))
        object.__setattr__(self, "rotation", float(self.rotation))
        if not (self.size[0] > 0 and self.size[1] > 0):
            raise ValueError(f"HandBox.size must be positive (width, height), got {self.size}")

    @classmethod
    def from_xyxy(cls, box, side: str | None = None) -> HandBox:
        """An axis-aligned box from [4] x1, y1, x2, y2 pixels."""
        x1, y1, x2, y2 = (float(v) for v in box)
        return cls(((x1 + x2) / 2, (y1 + y2) / 2), (x2 - x1, y2 - y1), 0.0, side)

    def corners(self) -> np.ndarray:
        """[4, 2] pixels: top-left, top-right, bottom-right, bottom-left in the box's own frame."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        half_w, half_h = self.size[0] / 2, self.size[1] / 2
        local = np.array([[-half_w, -half_h], [half_w, -half_h], [half_w, half_h], [-half_w, half_h]])
        axes = np.array([[c, s], [-s, c]])  # rows: the box's x and y axes in the image
        return np.asarray(self.centre) + local @ axes

    def xyxy(self) -> np.ndarray:
        """[4] the axis-aligned bounds of the (possibly rotated) box."""
        corners = self.corners()
        return np.concatenate([corners.min(axis=0), corners.max(axis=0)])


@runtime_checkable
class VideoObjectTracker(Protocol):
    """A generic single-object video tracker, as OpenCV's ``cv2.Tracker`` classes are.

    The slot for a user-supplied tracker (an OpenCV tracker, or a wrapper around a learned one
    such as EfficientTAM): boxes are (x, y, width, height) pixels of an axis-aligned rectangle.
    """

    def init(self, image: np.ndarray, box: tuple[int, int, int, int]) -> object:
        """Start following ``box`` in ``image``; the return value is ignored."""

    def update(self, image: np.ndarray) -> tuple[bool, tuple[float, float, float, float]]:
        """(found, box) on the next frame."""


class HandTracker(ABC):
    """Follows one hand from frame to frame (forward or backward in time; it does not care).

    An implementation may wrap a :class:`VideoObjectTracker`; one tracker object follows one
    hand, so the front end makes one per hand and direction.
    """

    @abstractmethod
    def init(self, image: np.ndarray, box: HandBox) -> None:
        """Start following the hand in ``box`` of ``image`` ([H, W, 3] uint8 BGR)."""

    @abstractmethod
    def update(self, image: np.ndarray) -> HandBox | None:
        """The hand's box in the next frame, or None when the hand is lost (the track ends)."""


@dataclass(frozen=True, eq=False)
class HandKeypoints:
    """One hand's 21 keypoints.

    keypoints: [21, 2] image pixels. scores: [21] per-joint confidence in [0, 1].
    side: "left", "right", or None when the model does not tell; side_score: the model's
    confidence in that side, or None. presence: the model's confidence that a hand is in the box
    at all, or None if it has no such output.
    """

    keypoints: np.ndarray
    scores: np.ndarray
    side: str | None = None
    side_score: float | None = None
    presence: float | None = None
    box: HandBox | None = field(default=None)  # the box the keypoints were estimated in

    def __post_init__(self):
        _check_side(self.side, "HandKeypoints.side")
        keypoints = np.asarray(self.keypoints, dtype=np.float64)
        scores = np.asarray(self.scores, dtype=np.float64)
        if keypoints.shape != (NUM_HAND_JOINTS, 2):
            raise ValueError(f"keypoints must have shape [21, 2], got {keypoints.shape}")
        if scores.shape != (NUM_HAND_JOINTS,):
            raise ValueError(f"scores must have shape [21], got {scores.shape}")
        object.__setattr__(self, "keypoints", keypoints)
        object.__setattr__(self, "scores", scores)


class HandKeypointModel(ABC):
    """Estimates 21 hand keypoints inside a hand box (axis-aligned or rotated)."""

    @abstractmethod
    def __call__(self, image: np.ndarray, box: HandBox) -> HandKeypoints:
        """image: [H, W, 3] uint8 BGR -> keypoints in image pixels (not crop pixels)."""
