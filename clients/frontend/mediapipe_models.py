"""MediaPipe's pose and hand models on onnxruntime, with MediaPipe's own pre- and post-processing.

The four Apache-2.0 models of the mediapipe 0.10.21 wheel, converted to ONNX by :mod:`.tflite_onnx`
and cached by :mod:`.model_store`. Each class owns one onnxruntime session; the numbers below are
the options of MediaPipe's own graphs (PoseDetectionCpu, PoseDetectionToRoi,
TensorsToPoseLandmarksAndSegmentation, PalmDetectionCpu, PalmDetectionDetectionToRoi,
HandLandmarkCpu, HandLandmarkLandmarksToRoi, HandLandmarksFromPoseToRecropRoi), read from the
graph configs compiled into that wheel.

======================  ====================  ===============================================
class                   stage                 what it does
======================  ====================  ===============================================
PoseDetector            PersonDetector        224x224 letterbox in [-1, 1], SSD anchors (5
                                              layers, strides 8-16-32-32-32), sigmoid scores
                                              >= 0.5, weighted NMS (IoU 0.3); 4 alignment
                                              points per person
PoseLandmarker          PoseEstimator         ROI centred on the hips, 2 x hip-to-scale-point
                                              distance, turned upright, x 1.25; 256x256 crop in
                                              [0, 1]; 33 landmarks (+2 auxiliary) refined on the
                                              heatmap (7x7); visibility, presence
PalmDetector            (hand re-detection)   192x192 letterbox in [0, 1], SSD anchors (4
                                              layers, 8-16-16-16), weighted NMS; 7 palm points;
                                              hand box: wrist -> middle-finger MCP upright,
                                              shifted -0.5 box heights, x 2.6, square
HandLandmarker          HandKeypointModel     224x224 crop in [0, 1]; 21 joints, hand presence,
                                              handedness
======================  ====================  ===============================================

Coordinates: MediaPipe samples its crops with OpenCV (``warpPerspective`` from the corners of a
rotated rectangle to the corners of the model input) and maps model outputs back through the
same rectangle; this module does the same, so every point it returns is in the pixels of the
image given (OpenCV's convention: (0, 0) is the centre of the top-left pixel). Images are BGR
uint8 [H, W, 3] (stages.py); the models see RGB.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .preprocess import box_iou, check_image
from .runtime import open_session
from .stages import (
    BodyPose,
    HandBox,
    HandJoints,
    HandKeypointModel,
    HandKeypoints,
    PersonBox,
    PersonBoxes,
    PersonDetector,
    PoseEstimator,
)

__all__ = [
    "MEDIAPIPE_POSE_HAND_JOINTS",
    "HandLandmarker",
    "PalmDetection",
    "PalmDetector",
    "PoseDetection",
    "PoseDetector",
    "PoseLandmarker",
    "PoseLandmarks",
    "RotatedRect",
    "hand_box_from_landmarks",
    "hand_box_from_pose",
    "hand_boxes_from_pose",
    "rotated_bounds",
    "ssd_anchor_centres",
    "upright_rotation",
]

# BlazePose's 33 landmarks: each side's wrist, pinky, index, thumb (subject's side, wrist first).
MEDIAPIPE_POSE_HAND_JOINTS = {
    "left": HandJoints("left", (15, 17, 19, 21), full_hand=False),
    "right": HandJoints("right", (16, 18, 20, 22), full_hand=False),
}
POSE_HAND_MIN_VISIBILITY = 0.1  # HandVisibilityFromHandLandmarksFromPose: wrist visibility > 0.1
HALF_PI = math.pi / 2  # every MediaPipe ROI turns its alignment vector to point up


# ---------------------------------------------------------------------------------------------
# Rotated rectangles (MediaPipe's NormalizedRect, in pixels)


@dataclass(frozen=True)
class RotatedRect:
    """A rectangle in image pixels: centre (x, y), size (w, h) along its own axes, rotation in
    radians (its x axis points along (cos r, sin r); MediaPipe's and stages.HandBox's sense)."""

    centre: tuple[float, float]
    size: tuple[float, float]
    rotation: float = 0.0

    def to_image(self, normalized: np.ndarray) -> np.ndarray:
        """[..., 2] points in [0, 1] rect coordinates -> image pixels (LandmarkProjection)."""
        local = (np.asarray(normalized, dtype=np.float64) - 0.5) * np.asarray(self.size)
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        x = local[..., 0] * c - local[..., 1] * s + self.centre[0]
        y = local[..., 0] * s + local[..., 1] * c + self.centre[1]
        return np.stack([x, y], axis=-1)

    def hand_box(self, side: str | None = None) -> HandBox:
        return HandBox(self.centre, self.size, self.rotation, side)

    @classmethod
    def from_hand_box(cls, box: HandBox) -> RotatedRect:
        return cls(box.centre, box.size, box.rotation)


def _normalize_radians(angle: float) -> float:
    return angle - 2 * math.pi * math.floor((angle + math.pi) / (2 * math.pi))


def upright_rotation(start: np.ndarray, end: np.ndarray) -> float:
    """Rotation that turns the start -> end vector to point up (DetectionsToRects ComputeRotation)."""
    return _normalize_radians(HALF_PI - math.atan2(-(end[1] - start[1]), end[0] - start[0]))


def _transform_rect(rect: RotatedRect, scale: float, shift_y: float = 0.0) -> RotatedRect:
    """MediaPipe's RectTransformationCalculator in pixels: shift along the rect's own y axis (in
    rect heights), make it square on its long side, then scale."""
    width, height = rect.size
    c, s = math.cos(rect.rotation), math.sin(rect.rotation)
    cx = rect.centre[0] - height * shift_y * s
    cy = rect.centre[1] + height * shift_y * c
    side = max(width, height) * scale
    return RotatedRect((cx, cy), (side, side), rect.rotation)


def _alignment_rect(centre: np.ndarray, scale_point: np.ndarray) -> RotatedRect:
    """AlignmentPointsRectsCalculator: a square of side 2 x |scale_point - centre|, upright."""
    side = 2.0 * float(np.hypot(*(np.asarray(scale_point) - np.asarray(centre))))
    return RotatedRect((float(centre[0]), float(centre[1])), (side, side), upright_rotation(centre, scale_point))


# ---------------------------------------------------------------------------------------------
# Image -> tensor (ImageToTensorCalculator, OpenCV converter)


def _crop(
    image: np.ndarray, rect: RotatedRect, size: int, value_range: tuple[float, float], zero_border: bool
) -> tuple[np.ndarray, RotatedRect]:
    """The [size, size, 3] RGB float32 crop of ``rect`` and the rect it really covers.

    keep_aspect_ratio: a non-square rect grows to a square around the same centre first
    (letterboxing), and the grown rect is returned so outputs map back through it.
    """
    width, height = rect.size
    side = max(width, height)
    rect = RotatedRect(rect.centre, (side, side), rect.rotation)
    c, s = math.cos(rect.rotation), math.sin(rect.rotation)
    u, v = np.array([c, s]) * side / 2, np.array([-s, c]) * side / 2
    centre = np.asarray(rect.centre)
    source = np.float32([centre - u - v, centre + u - v, centre - u + v])  # top-left, top-right, bottom-left
    target = np.float32([[0, 0], [size, 0], [0, size]])
    matrix = cv2.getAffineTransform(source, target)
    border = cv2.BORDER_CONSTANT if zero_border else cv2.BORDER_REPLICATE
    pixels = cv2.warpAffine(image, matrix, (size, size), flags=cv2.INTER_LINEAR, borderMode=border, borderValue=0)
    low, high = value_range
    tensor = pixels[..., ::-1].astype(np.float32) * np.float32((high - low) / 255.0) + np.float32(low)
    return tensor, rect


def _full_image_rect(image: np.ndarray) -> RotatedRect:
    """The whole image as MediaPipe's detectors see it (normalized rect 0.5, 0.5, 1, 1)."""
    height, width = image.shape[:2]
    return RotatedRect((width / 2.0, height / 2.0), (float(width), float(height)), 0.0)


# ---------------------------------------------------------------------------------------------
# SSD detectors (SsdAnchorsCalculator, TensorsToDetectionsCalculator, NonMaxSuppression)


def ssd_anchor_centres(input_size: int, strides: Sequence[int], offset: float = 0.5) -> np.ndarray:
    """[A, 2] anchor centres (x, y) in [0, 1], in the order the model's outputs use.

    MediaPipe's SsdAnchorsCalculator with one aspect ratio (1.0), an interpolated scale and
    fixed_anchor_size: two anchors per cell and layer, consecutive layers of equal stride sharing
    their cells; anchor sizes are all 1, so only the centres matter.
    """
    centres = []
    layer = 0
    while layer < len(strides):
        stride, per_cell = strides[layer], 0
        while layer < len(strides) and strides[layer] == stride:
            per_cell += 2
            layer += 1
        cells = math.ceil(input_size / stride)
        ys, xs = np.mgrid[0:cells, 0:cells]
        grid = np.stack([(xs + offset) / cells, (ys + offset) / cells], axis=-1).reshape(-1, 2)
        centres.append(np.repeat(grid, per_cell, axis=0))
    return np.concatenate(centres).astype(np.float64)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _decode_ssd(
    raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray, input_size: int, min_score: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes [N, 4] x1 y1 x2 y2, keypoints [N, K, 2], scores [N], all in [0, 1] tensor units.

    reverse_output_order: each row is x, y, w, h, then K (x, y) keypoints, in input pixels
    relative to the anchor centre; scores are logits clipped to +-100.
    """
    raw = raw_boxes.reshape(len(anchors), -1).astype(np.float64) / input_size
    num_keypoints = (raw.shape[1] - 4) // 2
    scores = _sigmoid(np.clip(raw_scores.reshape(-1).astype(np.float64), -100.0, 100.0))
    keep = scores >= min_score
    raw, scores, anchors = raw[keep], scores[keep], anchors[keep]
    centre = raw[:, 0:2] + anchors
    half = raw[:, 2:4] / 2
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = raw[:, 4:].reshape(len(raw), num_keypoints, 2) + anchors[:, None, :]
    return boxes, keypoints, scores


def _weighted_nms(
    boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray, threshold: float
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """MediaPipe's WEIGHTED non-max suppression: each kept detection is the score-weighted mean
    of the boxes and keypoints overlapping the best remaining one by IoU > threshold (itself
    included); its score stays the best one's."""
    order = np.argsort(-scores, kind="stable")
    result = []
    while order.size:
        best = order[0]
        overlapping = box_iou(boxes[best], boxes[order]) > threshold
        overlapping[0] = True  # the best is in its own group even where its IoU is 0 (an empty box)
        group = order[overlapping]
        weights = scores[group][:, None]
        box = (boxes[group] * weights).sum(axis=0) / weights.sum()
        points = (keypoints[group] * weights[:, :, None]).sum(axis=0) / weights.sum()
        result.append((box, points, float(scores[best])))
        order = order[~overlapping]
    return result


class _Model:
    """An onnxruntime session on one converted MediaPipe model (fetched on first use)."""

    model_name: str

    def __init__(self, model_path: str | Path | None, providers, threads: int | None) -> None:
        if model_path is None:
            from .model_store import ensure_models

            model_path = ensure_models([self.model_name])[self.model_name]
        self.model_path = Path(model_path)
        self.session = open_session(self.model_path, providers, threads)
        inputs = self.session.get_inputs()
        self.input_name = inputs[0].name
        self.output_names = [o.name for o in self.session.get_outputs()]

    def run(self, batch: np.ndarray) -> list[np.ndarray]:
        return self.session.run(self.output_names, {self.input_name: np.ascontiguousarray(batch, dtype=np.float32)})

    def run_each(self, tensors: Sequence[np.ndarray]) -> list[list[np.ndarray]]:
        """[1, ...] inputs run as one batch; each input's outputs, each with its batch axis of 1."""
        outputs = self.run(np.concatenate(tensors))
        return [[output[i : i + 1] for output in outputs] for i in range(len(tensors))]


class _AnchorDetector(_Model):
    """A MediaPipe SSD detector on the whole (letterboxed) image: pose and palm detection
    differ only in their input size, anchor strides and pixel range."""

    input_size: int
    strides: tuple[int, ...]
    value_range: tuple[float, float]

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        providers=None,
        threads: int | None = None,
        min_score: float = 0.5,
        nms_threshold: float = 0.3,
    ) -> None:
        super().__init__(model_path, providers, threads)
        self.min_score = float(min_score)
        self.nms_threshold = float(nms_threshold)
        self.anchors = ssd_anchor_centres(self.input_size, self.strides)

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, RotatedRect]:
        tensor, rect = _crop(check_image(image), _full_image_rect(image), self.input_size, self.value_range, zero_border=True)
        return tensor[None], rect

    def detect(self, image: np.ndarray) -> list:
        """All detections of the image, most confident first."""
        return self.detect_many([image])[0]

    def detect_many(self, images: Sequence[np.ndarray]) -> list[list]:
        """:meth:`detect` of each image, all of them run as one batch."""
        prepared = [self.preprocess(image) for image in images]
        outputs = self.run_each([tensor for tensor, _ in prepared])
        return [self.postprocess(raw[0], raw[1], rect) for raw, (_, rect) in zip(outputs, prepared)]


# ---------------------------------------------------------------------------------------------
# Pose detection


@dataclass(frozen=True, eq=False)
class PoseDetection:
    """One person found by pose_detection, in image pixels.

    face_box: [4] x1 y1 x2 y2 (the model's box is the face's). keypoints: [4, 2] hip centre,
    full-body scale point, shoulder centre, upper-body scale point. score in [0, 1].
    """

    face_box: np.ndarray
    keypoints: np.ndarray
    score: float

    @property
    def body_box(self) -> np.ndarray:
        """[4] x1 y1 x2 y2 of the full-body circle (hip centre, radius to the scale point)."""
        radius = float(np.hypot(*(self.keypoints[1] - self.keypoints[0])))
        return np.concatenate([self.keypoints[0] - radius, self.keypoints[0] + radius])


class PoseDetector(_AnchorDetector, PersonDetector):
    """MediaPipe pose_detection (BlazePose detector): people with 4 alignment points each.

    As a PersonDetector its boxes are the full-body circles' bounds (the model's own box covers
    only the face) and its keypoints the 4 alignment points, which PoseLandmarker uses.
    """

    model_name = "pose_detection"
    input_size = 224
    strides = (8, 16, 32, 32, 32)
    value_range = (-1.0, 1.0)

    def postprocess(self, raw_boxes: np.ndarray, raw_scores: np.ndarray, rect: RotatedRect) -> list[PoseDetection]:
        boxes, keypoints, scores = _decode_ssd(raw_boxes, raw_scores, self.anchors, self.input_size, self.min_score)
        found = []
        for box, points, score in _weighted_nms(boxes, keypoints, scores, self.nms_threshold):
            corners = rect.to_image(box.reshape(2, 2)).reshape(4)
            found.append(PoseDetection(corners, rect.to_image(points), score))
        return found

    def __call__(self, image: np.ndarray) -> PersonBoxes:
        return self.person_boxes(self.detect(image))

    @staticmethod
    def person_boxes(found: Sequence[PoseDetection]) -> PersonBoxes:
        """The people of :meth:`detect` as a PersonDetector gives them."""
        if not found:
            return PersonBoxes(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 4, 2)))
        return PersonBoxes(
            np.stack([d.body_box for d in found]), np.array([d.score for d in found]), np.stack([d.keypoints for d in found])
        )


# ---------------------------------------------------------------------------------------------
# Pose landmarks


@dataclass(frozen=True, eq=False)
class PoseLandmarks:
    """pose_landmark_full's output for one person, in image pixels.

    keypoints: [33, 2]. z: [33] depth relative to the hips, in the same pixel scale (smaller is
    nearer). visibility, presence: [33] in [0, 1]. score: pose presence. auxiliary: [2, 2] the
    two extra points MediaPipe tracks the next frame's ROI with. roi: the crop used.
    """

    keypoints: np.ndarray
    z: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    score: float
    auxiliary: np.ndarray
    roi: RotatedRect


def _refine_from_heatmap(points: np.ndarray, heatmap: np.ndarray, kernel: int = 7, min_confidence: float = 0.5) -> np.ndarray:
    """RefineLandmarksFromHeatmapCalculator: [K, 2] normalized points moved to the sigmoid-weighted
    mean of a kernel x kernel window of their heatmap around them, where the window's peak is
    confident enough. heatmap: [H, W, K] logits."""
    rows, cols, _ = heatmap.shape
    offset = (kernel - 1) // 2
    refined = points.copy()
    for index, (x, y) in enumerate(points):
        col, row = int(x * cols), int(y * rows)  # truncation, as the C++ cast does
        if not (0 <= col < cols and 0 <= row < rows):
            continue
        r0, r1 = max(0, row - offset), min(rows, row + offset + 1)
        c0, c1 = max(0, col - offset), min(cols, col + offset + 1)
        confidence = _sigmoid(heatmap[r0:r1, c0:c1, index].astype(np.float64))
        total = confidence.sum()
        if confidence.max() >= min_confidence and total > 0:
            rr, cc = np.mgrid[r0:r1, c0:c1]
            refined[index] = [(cc * confidence).sum() / cols / total, (rr * confidence).sum() / rows / total]
    return refined


class PoseLandmarker(_Model, PoseEstimator):
    """MediaPipe pose_landmark_full: 33 body landmarks in a rotated crop around one person.

    As a PoseEstimator, ``scores`` are the landmarks' visibility; a pose whose presence score is
    under ``min_presence`` (MediaPipe: 0.5) comes back as NaN points with score 0.
    """

    model_name = "pose_landmark_full"
    input_size = 256
    num_keypoints = 33
    hand_joints = MEDIAPIPE_POSE_HAND_JOINTS

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        providers=None,
        threads: int | None = None,
        min_presence: float = 0.5,
        refine: bool = True,
    ) -> None:
        super().__init__(model_path, providers, threads)
        self.min_presence = float(min_presence)
        self.refine = refine

    @staticmethod
    def roi_for(person: PersonBox) -> RotatedRect:
        """The crop for a person: from its 4 alignment points when it has them (PoseDetector),
        else an upright square on the box's long side x 1.25 (boxes of other detectors)."""
        if person.keypoints is not None and np.shape(person.keypoints) == (4, 2):
            return _transform_rect(_alignment_rect(person.keypoints[0], person.keypoints[1]), 1.25)
        x1, y1, x2, y2 = (float(v) for v in person.box)
        return _transform_rect(RotatedRect(((x1 + x2) / 2, (y1 + y2) / 2), (x2 - x1, y2 - y1), 0.0), 1.25)

    def preprocess(self, image: np.ndarray, roi: RotatedRect) -> tuple[np.ndarray, RotatedRect]:
        tensor, rect = _crop(check_image(image), roi, self.input_size, (0.0, 1.0), zero_border=False)
        return tensor[None], rect

    def landmarks(self, crops: Sequence[tuple[np.ndarray, RotatedRect]]) -> list[PoseLandmarks]:
        """One PoseLandmarks per (image, ROI), run as one batch (the images may differ)."""
        if not crops:
            return []
        prepared = [self.preprocess(image, roi) for image, roi in crops]
        outputs = self.run_each([tensor for tensor, _ in prepared])
        return [self.postprocess(raw, rect) for raw, (_, rect) in zip(outputs, prepared)]

    def postprocess(self, outputs: Sequence[np.ndarray], rect: RotatedRect) -> PoseLandmarks:
        raw, flag, _segmentation, heatmap = outputs[0], outputs[1], outputs[2], outputs[3]
        values = raw.reshape(39, 5).astype(np.float64)
        points = values[:, :2] / self.input_size
        if self.refine:
            points = _refine_from_heatmap(points, heatmap[0])
        image_points = rect.to_image(points)
        z = values[:, 2] / self.input_size * rect.size[0]
        return PoseLandmarks(
            keypoints=image_points[:33],
            z=z[:33],
            visibility=_sigmoid(values[:33, 3]),
            presence=_sigmoid(values[:33, 4]),
            score=float(flag.reshape(-1)[0]),
            auxiliary=image_points[33:35],
            roi=rect,
        )

    def to_body_pose(self, result: PoseLandmarks, box: np.ndarray) -> BodyPose:
        if result.score < self.min_presence:
            return BodyPose(np.full((33, 2), np.nan), np.zeros(33), np.asarray(box, dtype=np.float64))
        return BodyPose(result.keypoints, result.visibility, np.asarray(box, dtype=np.float64))

    def __call__(self, image: np.ndarray, person: PersonBox) -> BodyPose:
        return self.estimate_many(image, [person])[0]

    def estimate_many(self, image: np.ndarray, persons: Sequence[PersonBox]) -> list[BodyPose]:
        results = self.landmarks([(image, self.roi_for(p)) for p in persons])
        return [self.to_body_pose(r, p.box) for r, p in zip(results, persons)]


def hand_box_from_pose(wrist: np.ndarray, pinky: np.ndarray, index: np.ndarray, side: str | None = None) -> HandBox:
    """The hand ROI MediaPipe's holistic graph derives from body landmarks (pixels).

    HandDetectionsFromPoseToRectsCalculator: centre on an estimated middle-finger point
    (2 index + pinky) / 3, side 2 x its distance to the wrist, turned so wrist -> middle points
    up; then RectTransformation x 2.7, shifted -0.1 box heights (towards the fingers), square.
    The thumb point is not used, as in MediaPipe.
    """
    wrist, pinky, index = (np.asarray(p, dtype=np.float64) for p in (wrist, pinky, index))
    middle = (2.0 * index + pinky) / 3.0
    size = 2.0 * float(np.hypot(*(middle - wrist)))
    rect = RotatedRect((float(middle[0]), float(middle[1])), (size, size), upright_rotation(wrist, middle))
    return _transform_rect(rect, 2.7, shift_y=-0.1).hand_box(side)


def hand_boxes_from_pose(pose: BodyPose, min_visibility: float = POSE_HAND_MIN_VISIBILITY) -> dict[str, HandBox]:
    """{side: HandBox} for each hand whose wrist is visible enough in a MediaPipe BodyPose.

    The side is the subject's own (BlazePose's left wrist is landmark 15). A hand is left out
    when its wrist visibility is <= ``min_visibility`` (0.1, MediaPipe's holistic gate) or its
    points are missing or collapse to one point.
    """
    boxes = {}
    for side, joints in MEDIAPIPE_POSE_HAND_JOINTS.items():
        wrist, pinky, index, _thumb = joints.indices
        points = pose.keypoints[[wrist, pinky, index]]
        if not np.isfinite(points).all() or pose.scores[wrist] <= min_visibility:
            continue
        if np.hypot(*((2 * points[2] + points[1]) / 3 - points[0])) <= 0:
            continue
        boxes[side] = hand_box_from_pose(points[0], points[1], points[2], side)
    return boxes


# ---------------------------------------------------------------------------------------------
# Palm detection


@dataclass(frozen=True, eq=False)
class PalmDetection:
    """One palm, in image pixels: box [4] x1 y1 x2 y2; keypoints [7, 2], of which MediaPipe uses
    0 (wrist centre) and 2 (middle-finger MCP) to turn the hand upright; score; and hand_box, the
    box MediaPipe crops the whole hand with."""

    box: np.ndarray
    keypoints: np.ndarray
    score: float
    hand_box: HandBox


class PalmDetector(_AnchorDetector):
    """MediaPipe palm_detection_full: palms anywhere in the image, and their hand boxes."""

    model_name = "palm_detection_full"
    input_size = 192
    strides = (8, 16, 16, 16)
    value_range = (0.0, 1.0)

    def __call__(self, image: np.ndarray) -> list[PalmDetection]:
        """All palms, most confident first."""
        return self.detect(image)

    def postprocess(self, raw_boxes: np.ndarray, raw_scores: np.ndarray, rect: RotatedRect) -> list[PalmDetection]:
        boxes, keypoints, scores = _decode_ssd(raw_boxes, raw_scores, self.anchors, self.input_size, self.min_score)
        found = []
        for box, points, score in _weighted_nms(boxes, keypoints, scores, self.nms_threshold):
            corners = rect.to_image(box.reshape(2, 2))
            image_points = rect.to_image(points)
            # PalmDetectionDetectionToRoi: the palm box, turned so wrist -> middle MCP points up,
            # moved half a box towards the fingers, squared, x 2.6.
            centre = corners.mean(axis=0)
            size = corners[1] - corners[0]
            palm = RotatedRect(
                (float(centre[0]), float(centre[1])),
                (float(size[0]), float(size[1])),
                upright_rotation(image_points[0], image_points[2]),
            )
            hand = _transform_rect(palm, 2.6, shift_y=-0.5).hand_box()
            found.append(PalmDetection(corners.reshape(4), image_points, score, hand))
        return found


# ---------------------------------------------------------------------------------------------
# Hand landmarks


# HandLandmarksToRectCalculator uses these joints (wrist, thumb 1-3, and the MCP and PIP joints).
HAND_ROI_JOINTS = (0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18)


def rotated_bounds(points: np.ndarray, rotation: float) -> tuple[np.ndarray, np.ndarray]:
    """The smallest box turned by ``rotation`` around ``points`` [N, 2]: its centre [2] in the
    image and its size [2] (width, height) along its own axes."""
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    c, s = math.cos(rotation), math.sin(rotation)
    local = (points - centre) @ np.array([[c, -s], [s, c]])  # into the rect's own axes
    low, high = local.min(axis=0), local.max(axis=0)
    middle = (low + high) / 2
    return centre + np.array([middle[0] * c - middle[1] * s, middle[0] * s + middle[1] * c]), high - low


def hand_box_from_landmarks(keypoints: np.ndarray, side: str | None = None) -> HandBox:
    """The next frame's hand ROI from 21 hand keypoints (pixels): MediaPipe's
    HandLandmarkLandmarksToRoi, i.e. the bounds of the palm joints in the frame turned so the
    wrist -> (MCP centre) vector points up, then x 2.0, shifted -0.1 box heights, square."""
    points = np.asarray(keypoints, dtype=np.float64)[list(HAND_ROI_JOINTS)]
    wrist = points[0]
    # mean of index and ring MCP, averaged with middle MCP (partial indices 4, 8, 6)
    towards = ((points[4] + points[8]) / 2 + points[6]) / 2
    rotation = upright_rotation(wrist, towards)
    box_centre, extent = rotated_bounds(points, rotation)
    size = np.maximum(extent, 1e-6)
    rect = RotatedRect((float(box_centre[0]), float(box_centre[1])), (float(size[0]), float(size[1])), rotation)
    return _transform_rect(rect, 2.0, shift_y=-0.1).hand_box(side)


class HandLandmarker(_Model, HandKeypointModel):
    """MediaPipe hand_landmark_full: 21 joints, hand presence and handedness in a hand box.

    Per-joint confidence: the model gives one hand presence score and no per-joint score, so
    each joint gets the presence score, lowered linearly to 0 for joints the model places
    outside its crop (at 10 % of the crop size beyond the edge): those are extrapolated. A hand
    whose presence is under ``min_presence`` (MediaPipe: 0.5) has NaN joints with score 0.

    Handedness: MediaPipe's label assumes mirrored (selfie) images. With ``mirrored=False``
    (cameras, the default here) the side is swapped so it is the subject's own side.
    """

    model_name = "hand_landmark_full"
    input_size = 224
    outside_falloff = 0.1  # fraction of the crop beyond its edge where a joint's score reaches 0

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        providers=None,
        threads: int | None = None,
        min_presence: float = 0.5,
        mirrored: bool = False,
    ) -> None:
        super().__init__(model_path, providers, threads)
        self.min_presence = float(min_presence)
        self.mirrored = bool(mirrored)

    def preprocess(self, image: np.ndarray, box: HandBox) -> tuple[np.ndarray, RotatedRect]:
        tensor, rect = _crop(check_image(image), RotatedRect.from_hand_box(box), self.input_size, (0.0, 1.0), zero_border=False)
        return tensor[None], rect

    def postprocess(self, outputs: Sequence[np.ndarray], rect: RotatedRect, box: HandBox) -> HandKeypoints:
        raw, presence, handedness = outputs[0], float(outputs[1].reshape(-1)[0]), float(outputs[2].reshape(-1)[0])
        # TensorsToClassification (binary): "Left" scores the raw value, "Right" 1 - raw.
        label_left = handedness > 0.5
        side_is_left = label_left if self.mirrored else not label_left
        side = "left" if side_is_left else "right"
        side_score = max(handedness, 1.0 - handedness)
        crop_box = rect.hand_box(box.side)
        if presence < self.min_presence:
            return HandKeypoints(np.full((21, 2), np.nan), np.zeros(21), side, side_score, presence, crop_box)
        points = raw.reshape(21, 3)[:, :2].astype(np.float64) / self.input_size
        outside = np.max(np.maximum(-points, points - 1.0), axis=1).clip(min=0.0)
        scores = presence * np.clip(1.0 - outside / self.outside_falloff, 0.0, 1.0)
        return HandKeypoints(rect.to_image(points), scores, side, side_score, presence, crop_box)

    def __call__(self, image: np.ndarray, box: HandBox) -> HandKeypoints:
        return self.estimate_many(image, [box])[0]

    def estimate_many(self, image: np.ndarray, boxes: Sequence[HandBox]) -> list[HandKeypoints]:
        """One HandKeypoints per box, run as one batch."""
        return self.estimate_crops([(image, box) for box in boxes])

    def estimate_crops(self, crops: Sequence[tuple[np.ndarray, HandBox]]) -> list[HandKeypoints]:
        """One HandKeypoints per (image, box), the images possibly different (several cameras'
        tracks), run as one batch: each crop's outputs equal its own run's (the batch axis is
        dynamic, tflite_onnx.py)."""
        if not crops:
            return []
        prepared = [self.preprocess(image, box) for image, box in crops]
        outputs = self.run_each([tensor for tensor, _ in prepared])
        return [self.postprocess(raw, rect, box) for raw, (_, rect), (_, box) in zip(outputs, prepared, crops)]
