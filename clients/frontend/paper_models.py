"""Adapters for the published pipeline's models, supplied by the user as ONNX files.

Each class owns one onnxruntime session and does the pre- and post-processing of its model's
training pipeline, so that its outputs are image pixels (:mod:`.stages` conventions):

========================  ==================  =================================================
class                     stage               contract (source)
========================  ==================  =================================================
YOLO11PersonDetector      PersonDetector      Ultralytics export: ``images`` [1, 3, H, W] RGB/255,
                                              centred letterbox padded with 114; ``output0``
                                              [1, 4 + C, A] = cx, cy, w, h + C class scores (no
                                              objectness); NMS here (ultralytics LetterBox,
                                              non_max_suppression).
YOLOXPersonDetector       PersonDetector      mmdeploy end2end: ``dets`` [1, N, 5] x1 y1 x2 y2
                                              score, ``labels`` [1, N]; top-left letterbox padded
                                              with 114; raw 0-255 BGR (mmdet YOLOX configs have
                                              no mean/std and no bgr_to_rgb; rtmlib YOLOX).
RTMDetPersonDetector      PersonDetector      as YOLOX, normalised in BGR order with mean
                                              (103.53, 116.28, 123.675), std (57.375, 57.12,
                                              58.395) (mmdet RTMDet configs, bgr_to_rgb=False).
RTMPoseWholeBody          PoseEstimator       SimCC ``simcc_x`` [1, K, W*2], ``simcc_y``
                                              [1, K, H*2], K = 133; box padded 1.25 and grown to
                                              the input's aspect ratio, affine crop; mean
                                              (123.675, 116.28, 103.53), std (58.395, 57.12,
                                              57.375) in RGB (mmpose configs, bgr_to_rgb=True).
RTMPoseHand               HandKeypointModel   the same with K = 21 on a hand box (rotated or not).
========================  ==================  =================================================

Nothing here downloads anything; :mod:`.paper_fetch` does, where there is internet.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import ModelFileError
from .preprocess import (
    COLOUR_ORDERS,
    SCORE_MODES,
    apply_affine,
    box_centre_size,
    check_image,
    crop_matrix,
    decode_simcc,
    expand_to_aspect,
    image_to_tensor,
    invert_affine,
    letterbox,
    nms,
    warp_crop,
)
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

# ImageNet statistics as OpenMMLab writes them, in RGB order.
IMAGENET_MEAN_RGB = (123.675, 116.28, 103.53)
IMAGENET_STD_RGB = (58.395, 57.12, 57.375)

# COCO-WholeBody's 133 keypoints: 17 body, 6 feet, 68 face, then 21 per hand (subject's side).
WHOLEBODY_HAND_JOINTS = {
    "left": HandJoints("left", tuple(range(91, 112)), full_hand=True),
    "right": HandJoints("right", tuple(range(112, 133)), full_hand=True),
}


def _image_input(session, input_size: tuple[int, int] | None, model_path) -> tuple[str, tuple[int, int], bool]:
    """(input name, (W, H), whether the batch size is free) of a model taking [B, 3, H, W]."""
    inputs = session.get_inputs()
    if len(inputs) != 1:
        raise ModelFileError(f"model {model_path} has {len(inputs)} inputs {[i.name for i in inputs]}, expected one image input")
    spec = inputs[0]
    shape = list(spec.shape)
    if len(shape) != 4 or (isinstance(shape[1], int) and shape[1] != 3):
        raise ModelFileError(f"model input {spec.name!r} has shape {tuple(shape)}, expected [B, 3, H, W]")
    if spec.type != "tensor(float)":
        raise ModelFileError(f"model input {spec.name!r} has type {spec.type}, expected tensor(float)")
    height, width = shape[2], shape[3]
    if isinstance(height, int) and isinstance(width, int):
        size = (width, height)
        if input_size is not None and tuple(input_size) != size:
            raise ValueError(f"input_size {tuple(input_size)} differs from the model input {spec.name!r} (W, H) = {size}")
    elif input_size is not None:
        size = (int(input_size[0]), int(input_size[1]))
    else:
        raise ModelFileError(f"model input {spec.name!r} has free height/width {tuple(shape)}; pass input_size=(W, H)")
    return spec.name, size, not isinstance(shape[0], int)


def _output_names(session) -> list[str]:
    return [o.name for o in session.get_outputs()]


def _require_outputs(session, names: Sequence[str], model_path) -> None:
    have = _output_names(session)
    missing = [n for n in names if n not in have]
    if missing:
        raise ModelFileError(f"model {model_path} has outputs {have}, expected {list(names)} (missing {missing})")


def _check_score_threshold(value: float, name: str) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")
    return value


# ---------------------------------------------------------------------------------------------
# Person detectors


class YOLO11PersonDetector(PersonDetector):
    """Ultralytics YOLO11 (also YOLOv8) detection exported with ``yolo export format=onnx``.

    Input ``images`` [1, 3, H, W]: the image letterboxed into (W, H) centred and padded with
    114, RGB, divided by 255. Output ``output0`` [1, 4 + C, A]: per anchor cx, cy, w, h in input
    pixels and C class scores (80 for COCO, no objectness), A = 8400 for 640 x 640. As Ultralytics' predict: a box's class
    is its best class, kept when that is ``person_class`` with score above ``score_threshold``
    (conf=0.25 there), then NMS at ``iou_threshold`` (iou=0.7 there), at most ``max_detections``.
    """

    def __init__(
        self,
        model_path: str | Path,
        *,
        providers: str | Sequence[str] | None = None,
        score_threshold: float = 0.25,
        iou_threshold: float = 0.7,
        person_class: int = 0,
        max_detections: int = 300,
        threads: int | None = None,
    ):
        self.model_path = Path(model_path)
        self.session = open_session(model_path, providers, threads)
        self.input_name, self.input_size, _ = _image_input(self.session, None, model_path)
        outputs = self.session.get_outputs()
        if len(outputs) != 1:
            raise ModelFileError(f"model {model_path} has outputs {_output_names(self.session)}, expected one [1, 4 + C, A] output")
        self.output_name = outputs[0].name
        self.score_threshold = _check_score_threshold(score_threshold, "score_threshold")
        self.iou_threshold = _check_score_threshold(iou_threshold, "iou_threshold")
        self.person_class = int(person_class)
        self.max_detections = int(max_detections)

    def preprocess(self, image: np.ndarray):
        """[H, W, 3] BGR -> ([1, 3, H_in, W_in] float32 input, :class:`Letterbox`)."""
        padded, placement = letterbox(check_image(image), self.input_size, centred=True, pad_value=114)
        return image_to_tensor(padded, colour_order="rgb", std=(255.0, 255.0, 255.0)), placement

    def __call__(self, image: np.ndarray) -> PersonBoxes:
        tensor, placement = self.preprocess(image)
        (output,) = self.session.run([self.output_name], {self.input_name: tensor})
        return self.postprocess(output, placement)

    def postprocess(self, output: np.ndarray, placement) -> PersonBoxes:
        width, height = self.input_size
        # One anchor per cell of the stride 8, 16 and 32 grids: 8400 for a 640 x 640 input.
        anchors = sum((width // stride) * (height // stride) for stride in (8, 16, 32))
        if output.ndim != 3 or output.shape[0] != 1 or output.shape[1] < 5 or output.shape[2] != anchors:
            raise ModelFileError(
                f"model output {self.output_name!r} has shape {output.shape}, expected [1, 4 + C, {anchors}] "
                "(an export with nms=True gives [1, N, 6]; export without it)"
            )
        num_classes = output.shape[1] - 4
        if not 0 <= self.person_class < num_classes:
            raise ValueError(f"person_class {self.person_class} is not among the model's {num_classes} classes")
        rows = output[0].T.astype(np.float64)  # [A, 4 + C]
        class_scores = rows[:, 4:]
        best_class = np.argmax(class_scores, axis=1)
        best_score = class_scores[np.arange(len(rows)), best_class]
        keep = (best_class == self.person_class) & (best_score > self.score_threshold)
        cx, cy, w, h = rows[keep, :4].T
        boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
        scores = best_score[keep]
        # Ultralytics keeps the 30000 best before NMS; our class filter leaves far fewer.
        kept = nms(boxes, scores, self.iou_threshold, self.max_detections)
        return PersonBoxes(placement.boxes_to_image(boxes[kept]), scores[kept])


class MMDeployPersonDetector(PersonDetector):
    """An mmdeploy "end2end" detector (NMS inside the model), as OpenMMLab's ONNX SDK zips hold.

    Input [1, 3, H, W]: the image letterboxed into (W, H) at the top-left, padded with 114 on
    the right and bottom, then ``(pixel - mean) / std`` in ``colour_order`` (no normalisation
    when mean and std are None). Outputs ``dets`` [1, N, 5] = x1, y1, x2, y2 (input pixels),
    score and ``labels`` [1, N]; a detection is a person when its label is ``person_label`` and
    its score above ``score_threshold`` (rtmlib keeps > 0.3).
    """

    def __init__(
        self,
        model_path: str | Path,
        *,
        mean: tuple[float, float, float] | None,
        std: tuple[float, float, float] | None,
        colour_order: str = "bgr",
        providers: str | Sequence[str] | None = None,
        score_threshold: float = 0.3,
        person_label: int = 0,
        input_size: tuple[int, int] | None = None,
        threads: int | None = None,
    ):
        if colour_order not in COLOUR_ORDERS:
            raise ValueError(f"colour_order must be one of {COLOUR_ORDERS}, got {colour_order!r}")
        self.model_path = Path(model_path)
        self.session = open_session(model_path, providers, threads)
        # mmdeploy exports with a free size need one; OpenMMLab's person detectors use 640 x 640.
        self.input_name, self.input_size, _ = _image_input(self.session, input_size or None, model_path)
        _require_outputs(self.session, ("dets", "labels"), model_path)
        self.mean, self.std, self.colour_order = mean, std, colour_order
        self.score_threshold = _check_score_threshold(score_threshold, "score_threshold")
        self.person_label = int(person_label)

    def preprocess(self, image: np.ndarray):
        """[H, W, 3] BGR -> ([1, 3, H_in, W_in] float32 input, :class:`Letterbox`)."""
        padded, placement = letterbox(check_image(image), self.input_size, centred=False, pad_value=114)
        return image_to_tensor(padded, self.mean, self.std, self.colour_order), placement

    def __call__(self, image: np.ndarray) -> PersonBoxes:
        tensor, placement = self.preprocess(image)
        dets, labels = self.session.run(["dets", "labels"], {self.input_name: tensor})
        return self.postprocess(dets, labels, placement)

    def postprocess(self, dets: np.ndarray, labels: np.ndarray, placement) -> PersonBoxes:
        if dets.ndim != 3 or dets.shape[0] != 1 or dets.shape[2] != 5:
            raise ModelFileError(f"model output 'dets' has shape {dets.shape}, expected [1, N, 5]")
        if labels.shape != dets.shape[:2]:
            raise ModelFileError(f"model output 'labels' has shape {labels.shape}, expected [1, N] = {dets.shape[:2]}")
        dets = dets[0].astype(np.float64)
        keep = (labels[0].astype(np.int64) == self.person_label) & (dets[:, 4] > self.score_threshold)
        dets = dets[keep]
        order = np.argsort(-dets[:, 4], kind="stable")
        return PersonBoxes(placement.boxes_to_image(dets[order, :4]), dets[order, 4])


class YOLOXPersonDetector(MMDeployPersonDetector):
    """YOLOX end2end (e.g. rtmlib's yolox_*_humanart): raw 0-255 BGR input, no normalisation."""

    def __init__(self, model_path: str | Path, **options):
        options.setdefault("mean", None)
        options.setdefault("std", None)
        super().__init__(model_path, **options)


class RTMDetPersonDetector(MMDeployPersonDetector):
    """RTMDet end2end (e.g. rtmdet_m_640-8xb32_coco-person): BGR, mmdet's mean/std in BGR order."""

    def __init__(self, model_path: str | Path, **options):
        options.setdefault("mean", IMAGENET_MEAN_RGB[::-1])
        options.setdefault("std", IMAGENET_STD_RGB[::-1])
        super().__init__(model_path, **options)


# ---------------------------------------------------------------------------------------------
# RTMPose (SimCC) top-down keypoint models


class RTMPoseModel:
    """Shared engine of the RTMPose adapters: crop, normalise, run, decode SimCC, map back.

    Crop as mmpose's top-down pipeline: the box's centre and size times ``padding`` (1.25), the
    size grown to the input's aspect ratio, an affine warp to the input size (outside the image:
    0). Pixels are normalised ``(value - mean) / std`` in ``colour_order``; mean and std are
    given in RGB order and reordered for "bgr". RTMPose configs train on RGB
    (``bgr_to_rgb=True``); rtmlib feeds OpenCV's BGR unchanged (rtmlib issue #48), which
    ``colour_order="bgr"`` reproduces. Scores are the ``score_mode`` ("min", as mmpose and
    rtmlib, or "mean") of the two SimCC peaks, clipped to [0, 1].
    """

    num_keypoints: int | None = None  # K, checked against the model's outputs

    def __init__(
        self,
        model_path: str | Path,
        *,
        providers: str | Sequence[str] | None = None,
        padding: float = 1.25,
        split_ratio: float = 2.0,
        mean: tuple[float, float, float] = IMAGENET_MEAN_RGB,
        std: tuple[float, float, float] = IMAGENET_STD_RGB,
        colour_order: str = "rgb",
        score_mode: str = "min",
        input_size: tuple[int, int] | None = None,
        threads: int | None = None,
    ):
        if colour_order not in COLOUR_ORDERS:
            raise ValueError(f"colour_order must be one of {COLOUR_ORDERS}, got {colour_order!r}")
        if score_mode not in SCORE_MODES:
            raise ValueError(f"score_mode must be one of {SCORE_MODES}, got {score_mode!r}")
        if not padding > 0 or not split_ratio > 0:
            raise ValueError(f"padding and split_ratio must be positive, got {padding} and {split_ratio}")
        self.model_path = Path(model_path)
        self.session = open_session(model_path, providers, threads)
        self.input_name, self.input_size, self.batch_is_free = _image_input(self.session, input_size, model_path)
        _require_outputs(self.session, ("simcc_x", "simcc_y"), model_path)
        self.padding, self.split_ratio, self.score_mode, self.colour_order = padding, split_ratio, score_mode, colour_order
        order = slice(None) if colour_order == "rgb" else slice(None, None, -1)
        self.mean, self.std = tuple(mean)[order], tuple(std)[order]

    @property
    def aspect(self) -> float:
        return self.input_size[0] / self.input_size[1]

    def crop_matrix(self, centre, size, rotation: float = 0.0) -> np.ndarray:
        """[2, 3] image -> input affine for a box of ``size`` (before padding) at ``centre``."""
        padded = expand_to_aspect(np.asarray(size, dtype=np.float64) * self.padding, self.aspect)
        return crop_matrix(centre, padded, rotation, self.input_size)

    def preprocess(self, image: np.ndarray, matrix: np.ndarray) -> np.ndarray:
        """[H, W, 3] BGR and a crop matrix -> [1, 3, H_in, W_in] float32 input."""
        crop = warp_crop(image, matrix, self.input_size)
        return image_to_tensor(crop, self.mean, self.std, self.colour_order)

    def run(self, image: np.ndarray, matrices: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints of each crop: ([N, K, 2] image pixels, [N, K] scores in [0, 1])."""
        check_image(image)
        if not matrices:
            return np.zeros((0, 0, 2)), np.zeros((0, 0))
        tensors = [self.preprocess(image, m) for m in matrices]
        if self.batch_is_free:
            simcc_x, simcc_y = self.session.run(["simcc_x", "simcc_y"], {self.input_name: np.concatenate(tensors)})
        else:  # a fixed batch of 1: one run per crop
            runs = [self.session.run(["simcc_x", "simcc_y"], {self.input_name: t}) for t in tensors]
            simcc_x = np.concatenate([r[0] for r in runs])
            simcc_y = np.concatenate([r[1] for r in runs])
        self._check_simcc(simcc_x, simcc_y, len(tensors))
        keypoints, scores = decode_simcc(simcc_x, simcc_y, self.split_ratio, self.score_mode)
        for i, matrix in enumerate(matrices):
            keypoints[i] = apply_affine(invert_affine(matrix), keypoints[i])
        return keypoints, np.clip(scores, 0.0, 1.0)

    def _check_simcc(self, simcc_x: np.ndarray, simcc_y: np.ndarray, batch: int) -> None:
        width, height = self.input_size
        keypoints = self.num_keypoints or (simcc_x.shape[1] if simcc_x.ndim == 3 else "K")
        for name, value, side, label in (("simcc_x", simcc_x, width, "W"), ("simcc_y", simcc_y, height, "H")):
            expected = (batch, keypoints, int(side * self.split_ratio))
            if value.shape != expected:
                raise ModelFileError(
                    f"model output {name!r} has shape {value.shape}, expected [N, K, {label}*{self.split_ratio:g}] = "
                    f"{list(expected)} for the input (W, H) = {self.input_size}"
                )


class RTMPoseWholeBody(RTMPoseModel, PoseEstimator):
    """RTMPose / RTMW / DWPose whole-body (COCO-WholeBody, 133 keypoints) on a person box.

    The hands are keypoints 91-111 (the subject's left) and 112-132 (right), in the 21-joint
    order of docs/formats.md; :attr:`hand_joints` says so.
    """

    num_keypoints = 133
    hand_joints = WHOLEBODY_HAND_JOINTS

    def __call__(self, image: np.ndarray, person: PersonBox | np.ndarray) -> BodyPose:
        return self.estimate_many(image, [person])[0]

    def estimate_many(self, image: np.ndarray, persons: Sequence[PersonBox | np.ndarray]) -> list[BodyPose]:
        """One :class:`BodyPose` per person box; one batched run when the model allows it."""
        boxes = [np.asarray(p.box if isinstance(p, PersonBox) else p, dtype=np.float64).reshape(4) for p in persons]
        matrices = []
        for box in boxes:
            centre, size = box_centre_size(box)
            if not (size[0] > 0 and size[1] > 0):
                raise ValueError(f"person box {box.tolist()} must have x2 > x1 and y2 > y1")
            matrices.append(self.crop_matrix(centre, size))
        keypoints, scores = self.run(image, matrices)
        return [BodyPose(keypoints[i], scores[i], boxes[i]) for i in range(len(boxes))]


class RTMPoseHand(RTMPoseModel, HandKeypointModel):
    """RTMPose hand (21 keypoints, e.g. rtmpose-m hand5 256 x 256) on a hand box.

    The box may be rotated: the crop is taken along the box's axes and the keypoints mapped
    back through the inverse affine. RTMPose does not tell the side, so ``side`` is None (the
    box keeps the side it was given).
    """

    num_keypoints = 21

    def __call__(self, image: np.ndarray, box: HandBox) -> HandKeypoints:
        return self.estimate_many(image, [box])[0]

    def estimate_many(self, image: np.ndarray, boxes: Sequence[HandBox]) -> list[HandKeypoints]:
        """One :class:`HandKeypoints` per hand box; one batched run when the model allows it."""
        for box in boxes:
            if not isinstance(box, HandBox):
                raise TypeError(f"hand boxes must be HandBox, got {type(box).__name__}")
        matrices = [self.crop_matrix(b.centre, b.size, b.rotation) for b in boxes]
        keypoints, scores = self.run(image, matrices)
        return [HandKeypoints(keypoints[i], scores[i], box=boxes[i]) for i in range(len(boxes))]

