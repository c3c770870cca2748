"""The published pipeline's model adapters, on tiny ONNX models built here with the real signatures.

Each test model either holds constant outputs placed so that the decoded answer is known exactly
(SimCC peaks at chosen bins, detector boxes at chosen input pixels), or computes a statistic of
its input (the mean of one channel over some rows) and returns it as a score, so that a wrong
colour order, normalisation, padding value or letterbox placement changes the answer.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend import paper_fetch
from handgraph.clients.frontend.paper_models import (
    RTMDetPersonDetector,
    RTMPoseHand,
    RTMPoseWholeBody,
    YOLO11PersonDetector,
    YOLOXPersonDetector,
)
from handgraph.clients.frontend.preprocess import (
    apply_affine,
    crop_matrix,
    decode_simcc,
    expand_to_aspect,
    image_to_tensor,
    invert_affine,
    letterbox,
    nms,
    warp_crop,
)
from handgraph.clients.frontend.runtime import import_onnxruntime, resolve_providers
from handgraph.clients.frontend.stages import HandBox, PersonBox, PersonBoxes
from onnx import TensorProto, helper, numpy_helper

MEAN_RGB = np.array([123.675, 116.28, 103.53])
STD_RGB = np.array([58.395, 57.12, 57.375])


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


# ---------------------------------------------------------------------------------------------
# Building tiny ONNX models


class Graph:
    """A few helpers over onnx.helper so that each test model reads as its formula."""

    def __init__(self):
        self.nodes, self.initializers, self.count = [], [], 0

    def name(self, prefix: str) -> str:
        self.count += 1
        return f"{prefix}_{self.count}"

    def const(self, value, dtype=np.float32) -> str:
        name = self.name("c")
        self.initializers.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, output: str | None = None, **attributes) -> str:
        output = output or self.name(op_type.lower())
        self.nodes.append(helper.make_node(op_type, list(inputs), [output], **attributes))
        return output

    def channel_rows_mean(self, image: str, channel: int, rows: tuple[int, int]) -> str:
        """[B, 1, 1] mean of input[:, channel, rows[0]:rows[1], :]."""
        part = self.op(
            "Slice",
            image,
            self.const([channel, rows[0]], np.int64),
            self.const([channel + 1, rows[1]], np.int64),
            self.const([1, 2], np.int64),
        )
        mean = self.op("ReduceMean", part, axes=[1, 2, 3], keepdims=1)  # [B, 1, 1, 1]
        return self.op("Reshape", mean, self.const([-1, 1, 1], np.int64))

    def zero_of(self, image: str) -> str:
        """[B, 1, 1] zeros that depend on the input, so outputs keep its batch size."""
        mean = self.op("ReduceMean", image, axes=[1, 2, 3], keepdims=1)
        return self.op("Mul", self.op("Reshape", mean, self.const([-1, 1, 1], np.int64)), self.const(0.0))

    def save(self, path, inputs, outputs) -> str:
        graph = helper.make_graph(self.nodes, "tiny", inputs, outputs, self.initializers)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        model.ir_version = 8
        onnx.checker.check_model(model)
        onnx.save(model, str(path))
        return str(path)


def image_input(name: str, width: int, height: int, batch="batch"):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, [batch, 3, height, width])


def simcc_model(path, width, height, x_logits, y_logits, batch="batch", input_name="input"):
    """simcc_x = x_logits [K, Wx], simcc_y = y_logits [K, Wy], for every crop of the batch."""
    g = Graph()
    zero = g.zero_of(input_name)
    g.op("Add", g.const(np.asarray(x_logits)[None]), zero, output="simcc_x")
    g.op("Add", g.const(np.asarray(y_logits)[None]), zero, output="simcc_y")
    k, wx = np.asarray(x_logits).shape
    wy = np.asarray(y_logits).shape[1]
    outputs = [
        helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [batch, k, wx]),
        helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, [batch, k, wy]),
    ]
    return g.save(path, [image_input(input_name, width, height, batch)], outputs)


def peaks(num_keypoints: int, length: int, bins, values, background=0.0) -> np.ndarray:
    logits = np.full((num_keypoints, length), background, dtype=np.float32)
    logits[np.arange(num_keypoints), bins] = values
    return logits


def simcc_statistic_model(path, width, height, num_keypoints):
    """Keypoint k's x peak is sigmoid(mean of input channel k % 3); its y peak is 1.

    With score_mode "min" the decoded score is that sigmoid: it tells the normalised value
    of one channel of the crop."""
    g = Graph()
    channel_means = g.op("ReduceMean", "input", axes=[2, 3], keepdims=0)  # [B, 3]
    pick = np.zeros((3, num_keypoints), np.float32)
    pick[np.arange(num_keypoints) % 3, np.arange(num_keypoints)] = 1.0
    per_keypoint = g.op("MatMul", g.op("Sigmoid", channel_means), g.const(pick))  # [B, K]
    per_keypoint = g.op("Unsqueeze", per_keypoint, g.const([2], np.int64))  # [B, K, 1]
    x_onehot = peaks(num_keypoints, width * 2, 7, 1.0)
    y_onehot = peaks(num_keypoints, height * 2, 9, 1.0)
    g.op("Mul", per_keypoint, g.const(x_onehot[None]), output="simcc_x")
    g.op("Add", g.const(y_onehot[None]), g.op("Mul", per_keypoint, g.const(0.0)), output="simcc_y")
    outputs = [
        helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, ["batch", num_keypoints, width * 2]),
        helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, ["batch", num_keypoints, height * 2]),
    ]
    return g.save(path, [image_input("input", width, height)], outputs)


def yolo_model(path, template, scored=()):
    """output0 = template [84, 8400] + for each (class row, anchor, rows) the mean of input
    channel 0 (red after Ultralytics' BGR->RGB) over those rows, placed at that class score."""
    g = Graph()
    total = g.op("Add", g.const(np.asarray(template, np.float32)[None]), g.zero_of("images"))
    for row, anchor, rows in scored:
        mask = np.zeros((1, 84, 8400), np.float32)
        mask[0, row, anchor] = 1.0
        total = g.op("Add", total, g.op("Mul", g.channel_rows_mean("images", 0, rows), g.const(mask)))
    g.op("Identity", total, output="output0")
    output = helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 84, 8400])
    return g.save(path, [image_input("images", 640, 640, batch=1)], [output])


def yolo_anchor(template, anchor, cx, cy, w, h, scores: dict[int, float]):
    template[:4, anchor] = (cx, cy, w, h)
    for cls, score in scores.items():
        template[4 + cls, anchor] = score


def mmdeploy_model(path, dets, labels, scored=(), squash="divide255"):
    """dets = dets [N, 5] with, for each (row, rows), a statistic of input channel 0 over those
    rows added to that detection's score: the mean / 255 ("divide255") or sigmoid(mean)."""
    g = Graph()
    total = g.op("Add", g.const(np.asarray(dets, np.float32)[None]), g.zero_of("input"))
    for row, rows in scored:
        mean = g.channel_rows_mean("input", 0, rows)
        stat = g.op("Div", mean, g.const(255.0)) if squash == "divide255" else g.op("Sigmoid", mean)
        mask = np.zeros((1, len(dets), 5), np.float32)
        mask[0, row, 4] = 1.0
        total = g.op("Add", total, g.op("Mul", stat, g.const(mask)))
    g.op("Identity", total, output="dets")
    g.op("Identity", g.const(np.asarray(labels)[None], np.int64), output="labels")
    outputs = [
        helper.make_tensor_value_info("dets", TensorProto.FLOAT, [1, len(dets), 5]),
        helper.make_tensor_value_info("labels", TensorProto.INT64, [1, len(dets)]),
    ]
    return g.save(path, [image_input("input", 640, 640, batch=1)], outputs)


def uniform_image(width, height, bgr):
    image = np.empty((height, width, 3), np.uint8)
    image[:] = bgr
    return image


# ---------------------------------------------------------------------------------------------
# Preprocessing helpers


def ramp_image(width, height) -> np.ndarray:
    """float32 image whose channel 0 is each pixel's x and channel 1 its y (pixel centres)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    return np.stack([xs, ys, np.zeros_like(xs)], axis=-1)


@pytest.mark.parametrize("centred", [True, False])
@pytest.mark.parametrize("size", [(200, 120), (50, 30), (64, 100)])
def test_letterbox_maps_pixels_where_the_resize_put_them(centred, size):
    width, height = size
    padded, placement = letterbox(ramp_image(width, height), (96, 96), centred=centred, pad_value=114)
    left, top = placement.pad
    new_w, new_h = round(placement.scale[0] * width), round(placement.scale[1] * height)
    # Interior pixels of the resized image (bilinear resize reproduces a ramp exactly there).
    ys, xs = np.mgrid[top + 1 : top + new_h - 1, left + 1 : left + new_w - 1]
    inside = np.stack([xs, ys], axis=-1).astype(np.float64)
    mapped = placement.to_image(inside)
    sampled = padded[ys, xs, :2]
    # The edges clamp; keep the points whose source lies at least a pixel inside the image.
    away = (mapped[..., 0] > 0.5) & (mapped[..., 0] < width - 1.5) & (mapped[..., 1] > 0.5) & (mapped[..., 1] < height - 1.5)
    assert away.sum() > 50
    np.testing.assert_allclose(sampled[away], mapped[away], atol=2e-3)
    np.testing.assert_allclose(placement.to_input(mapped), inside, atol=1e-9)
    # Everything outside the resized image is padding.
    outside = np.ones(padded.shape[:2], bool)
    outside[top : top + new_h, left : left + new_w] = False
    assert outside.any() == (new_w < 96 or new_h < 96)
    assert np.all(padded[outside] == 114)


def test_letterbox_placement_follows_each_contract():
    image = np.zeros((36, 100, 3), np.uint8)  # resized to 64 x 23: 41 rows of padding
    _, centred = letterbox(image, (64, 64), centred=True)
    assert centred.pad == (0, 20)  # Ultralytics: top = round(20.5 - 0.1), bottom gets 21
    _, top_left = letterbox(image, (64, 64), centred=False)
    assert top_left.pad == (0, 0)
    np.testing.assert_allclose(top_left.scale, (0.64, 23 / 36))
    # A box over the whole resized area (in edges) is the whole image in pixel centres.
    whole = centred.boxes_to_image(np.array([[0, 20, 64, 43]]))
    np.testing.assert_allclose(whole, [[-0.5, -0.5, 99.5, 35.5]])


def test_affine_crop_samples_the_image_where_its_inverse_says():
    image = ramp_image(160, 120)
    for rotation in (0.0, 0.6, -2.0):
        matrix = crop_matrix((80.0, 60.0), (40.0, 30.0), rotation, (64, 48))
        crop = warp_crop(image, matrix, (64, 48))
        vs, us = np.mgrid[0:48, 0:64]
        points = np.stack([us, vs], axis=-1).astype(np.float64)
        source = apply_affine(invert_affine(matrix), points)
        # warpAffine interpolates in 1/32 pixel steps.
        np.testing.assert_allclose(crop[..., :2], source, atol=0.05)
        np.testing.assert_allclose(apply_affine(matrix, source), points, atol=1e-9)
        # The crop centre is the box centre, and the crop's x axis runs along the box's.
        np.testing.assert_allclose(source[24, 32], (80.0, 60.0), atol=1e-9)
        step = source[24, 33] - source[24, 32]
        np.testing.assert_allclose(step, np.array([math.cos(rotation), math.sin(rotation)]) * 40 / 64, atol=1e-9)


def test_expand_to_aspect_grows_one_side_only():
    np.testing.assert_allclose(expand_to_aspect((100, 160), 0.75), (120, 160))
    np.testing.assert_allclose(expand_to_aspect((150, 160), 0.75), (150, 200))


def test_image_to_tensor_orders_and_normalises_channels():
    image = uniform_image(2, 1, (10, 20, 30))  # B, G, R
    rgb = image_to_tensor(image, mean=(1, 2, 3), std=(2, 4, 8), colour_order="rgb")
    assert rgb.shape == (1, 3, 1, 2) and rgb.dtype == np.float32
    np.testing.assert_allclose(rgb[0, :, 0, 0], [(30 - 1) / 2, (20 - 2) / 4, (10 - 3) / 8])
    bgr = image_to_tensor(image, colour_order="bgr")
    np.testing.assert_allclose(bgr[0, :, 0, 1], [10, 20, 30])


def test_decode_simcc_peaks_scores_and_missing():
    x = peaks(3, 20, [4, 9, 0], [0.8, 0.5, -0.1])
    y = peaks(3, 30, [6, 1, 2], [0.6, 0.9, 0.3], background=-1.0)
    points, scores = decode_simcc(x[None], y[None], split_ratio=2.0, score_mode="min")
    np.testing.assert_allclose(points[0, :2], [[2.0, 3.0], [4.5, 0.5]])
    np.testing.assert_allclose(scores[0], [0.6, 0.5, 0.0])
    assert np.all(np.isnan(points[0, 2]))
    _, mean_scores = decode_simcc(x[None], y[None], split_ratio=2.0, score_mode="mean")
    np.testing.assert_allclose(mean_scores[0, :2], [0.7, 0.7])
    with pytest.raises(ValueError, match="score_mode"):
        decode_simcc(x[None], y[None], score_mode="max")


def test_nms_keeps_the_best_of_each_overlapping_group():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 10, 5]], float)
    scores = np.array([0.8, 0.9, 0.5, 0.7])
    # IoU(0, 1) = 90 / 110 = 0.82; IoU(1, 3) = 45 / 105 = 0.43; IoU(0, 3) = 0.5.
    assert nms(boxes, scores, 0.7).tolist() == [1, 3, 2]
    assert nms(boxes, scores, 0.4).tolist() == [1, 2]
    assert nms(boxes, scores, 0.9).tolist() == [1, 0, 3, 2]


# ---------------------------------------------------------------------------------------------
# Stage types


def test_hand_box_corners_turn_clockwise_with_positive_rotation():
    box = HandBox((10.0, 20.0), (4.0, 2.0), math.pi / 2, "left")
    # The box's x axis points down the image: its top-left corner is at the upper right.
    np.testing.assert_allclose(box.corners(), [[11, 18], [11, 22], [9, 22], [9, 18]], atol=1e-12)
    np.testing.assert_allclose(box.xyxy(), [9, 18, 11, 22], atol=1e-12)
    assert HandBox.from_xyxy([0, 0, 4, 2]).centre == (2.0, 1.0)
    with pytest.raises(ValueError, match="side"):
        HandBox((0, 0), (1, 1), side="up")
    with pytest.raises(ValueError, match="size"):
        HandBox((0, 0), (0, 1))


def test_person_boxes_check_their_shapes():
    boxes = PersonBoxes([[0, 0, 1, 1], [1, 1, 2, 2]], [0.9, 0.5])
    assert len(boxes) == 2 and boxes.person(1).score == 0.5
    with pytest.raises(ValueError, match="scores"):
        PersonBoxes([[0, 0, 1, 1]], [0.9, 0.5])
    with pytest.raises(ValueError, match="keypoints"):
        PersonBoxes([[0, 0, 1, 1]], [0.9], keypoints=np.zeros((2, 4, 2)))


# ---------------------------------------------------------------------------------------------
# YOLO11


def test_yolo11_keeps_persons_after_nms_and_maps_them_to_the_image(tmp_path):
    template = np.zeros((84, 8400), np.float32)
    yolo_anchor(template, 10, 320, 320, 100, 200, {0: 0.9})
    yolo_anchor(template, 11, 325, 322, 100, 200, {0: 0.8})  # IoU 0.93 with anchor 10
    yolo_anchor(template, 12, 100, 300, 60, 120, {0: 0.5})
    yolo_anchor(template, 13, 500, 300, 80, 80, {15: 0.95, 0: 0.1})  # a cat
    yolo_anchor(template, 14, 450, 400, 50, 50, {0: 0.6, 15: 0.8})  # more cat than person
    yolo_anchor(template, 15, 550, 450, 50, 50, {0: 0.2})  # under the threshold
    yolo_anchor(template, 16, 10, 150, 40, 40, {0: 0.4})  # crosses the image's top-left corner
    detector = YOLO11PersonDetector(yolo_model(tmp_path / "yolo11.onnx", template))
    assert detector.input_size == (640, 640)

    found = detector(np.zeros((720, 1280, 3), np.uint8))  # scale 0.5, 140 rows of padding on top

    np.testing.assert_allclose(found.scores, [0.9, 0.5, 0.4], atol=1e-6)
    np.testing.assert_allclose(
        found.boxes,
        [
            [539.5, 159.5, 739.5, 559.5],  # (270, 220, 370, 420) in the input
            [139.5, 199.5, 259.5, 439.5],
            [-0.5, -0.5, 59.5, 59.5],  # (-10, 130, 30, 170): clipped to the image
        ],
        atol=1e-4,
    )
    loose = YOLO11PersonDetector(tmp_path / "yolo11.onnx", iou_threshold=0.95)
    np.testing.assert_allclose(loose(np.zeros((720, 1280, 3), np.uint8)).scores, [0.9, 0.8, 0.5, 0.4], atol=1e-6)


def test_yolo11_input_is_rgb_over_255_centred_and_padded_with_114(tmp_path):
    template = np.zeros((84, 8400), np.float32)
    yolo_anchor(template, 0, 100, 100, 50, 50, {})
    yolo_anchor(template, 1, 400, 400, 50, 50, {})
    # Anchor 0's person score: the red mean over the top 160 rows (padding when centred);
    # anchor 1's: over rows 160-479 (the image when centred).
    path = yolo_model(tmp_path / "yolo11_stats.onnx", template, [(4, 0, (0, 160)), (4, 1, (160, 480))])
    detector = YOLO11PersonDetector(path, score_threshold=0.05)

    found = detector(uniform_image(640, 320, (30, 90, 220)))

    np.testing.assert_allclose(found.scores, [220 / 255, 114 / 255], atol=2e-4)  # float32 sums
    np.testing.assert_allclose(found.boxes[0], [374.5, 214.5, 424.5, 264.5], atol=1e-4)  # input y - 160


def test_yolo11_rejects_an_output_with_nms_inside(tmp_path):
    g = Graph()
    g.op("Add", g.const(np.zeros((1, 300, 6))), g.zero_of("images"), output="output0")
    output = helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 300, 6])
    path = g.save(tmp_path / "nms.onnx", [image_input("images", 640, 640, batch=1)], [output])
    with pytest.raises(ValueError, match=r"'output0' has shape \(1, 300, 6\), expected \[1, 4 \+ C, 8400\].*nms"):
        YOLO11PersonDetector(path)(np.zeros((64, 64, 3), np.uint8))


# ---------------------------------------------------------------------------------------------
# YOLOX / RTMDet (mmdeploy end2end)

END2END_DETS = [
    [100, 50, 300, 250, 0.9],
    [400, 100, 500, 300, 0.95],  # label 2: not a person
    [50, 60, 120, 200, 0.2],  # under 0.3
    [10, 20, 60, 90, 0.6],
]
END2END_LABELS = [0, 2, 0, 0]


@pytest.mark.parametrize("detector_class", [YOLOXPersonDetector, RTMDetPersonDetector])
def test_end2end_detectors_keep_confident_persons_in_image_pixels(tmp_path, detector_class):
    detector = detector_class(mmdeploy_model(tmp_path / "end2end.onnx", END2END_DETS, END2END_LABELS))
    found = detector(np.zeros((640, 1280, 3), np.uint8))  # scale 0.5, padded at the bottom
    np.testing.assert_allclose(found.scores, [0.9, 0.6], atol=1e-6)
    np.testing.assert_allclose(found.boxes, [[199.5, 99.5, 599.5, 499.5], [19.5, 39.5, 119.5, 179.5]], atol=1e-4)


def test_the_person_detector_kind_is_told_by_its_outputs(tmp_path):
    """--person-type auto: one output is YOLO11; dets and labels are YOLOX or RTMDet by the
    file's name, and any other end2end file must be told which."""
    from handgraph.clients.frontend.pipeline import _person_detector

    yolo = Path(yolo_model(tmp_path / "people.onnx", np.zeros((84, 8400), np.float32)))
    assert isinstance(_person_detector(yolo, "auto", None, None), YOLO11PersonDetector)
    for name, kind in (("yolox_l.onnx", YOLOXPersonDetector), ("rtmdet_m.onnx", RTMDetPersonDetector)):
        path = Path(mmdeploy_model(tmp_path / name, END2END_DETS, END2END_LABELS))
        assert type(_person_detector(path, "auto", None, None)) is kind
    unnamed = Path(mmdeploy_model(tmp_path / "detector.onnx", END2END_DETS, END2END_LABELS))
    with pytest.raises(ValueError, match=r"^person_type 'auto' cannot tell .*\(outputs \['dets', 'labels'\]\); say which: yolox or rtmdet"):
        _person_detector(unnamed, "auto", None, None)


def stat_dets():
    # Detection 0 is scored by rows 0-159 (the image, with a top-left letterbox), detection 1
    # by rows 480-639 (padding).
    return [[0, 0, 10, 10, 0.0], [20, 20, 30, 30, 0.0]], [0, 0], [(0, (0, 160)), (1, (480, 640))]


def test_yolox_input_is_raw_bgr_top_left_padded_with_114(tmp_path):
    dets, labels, scored = stat_dets()
    detector = YOLOXPersonDetector(mmdeploy_model(tmp_path / "yolox.onnx", dets, labels, scored))
    found = detector(uniform_image(640, 320, (200, 90, 30)))
    np.testing.assert_allclose(found.scores, [200 / 255, 114 / 255], atol=2e-4)
    np.testing.assert_allclose(found.boxes[0], [-0.5, -0.5, 9.5, 9.5], atol=1e-4)


def test_rtmdet_input_is_normalised_bgr(tmp_path):
    dets, labels, scored = stat_dets()
    path = mmdeploy_model(tmp_path / "rtmdet.onnx", dets, labels, scored, squash="sigmoid")
    found = RTMDetPersonDetector(path)(uniform_image(640, 320, (200, 90, 30)))
    expected = sigmoid([(200 - 103.53) / 57.375, (114 - 103.53) / 57.375])
    np.testing.assert_allclose(found.scores, expected, atol=2e-4)


def test_end2end_detector_names_a_missing_output(tmp_path):
    g = Graph()
    g.op("Add", g.const(np.zeros((1, 4, 5))), g.zero_of("input"), output="boxes")
    output = helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [1, 4, 5])
    path = g.save(tmp_path / "odd.onnx", [image_input("input", 640, 640, batch=1)], [output])
    with pytest.raises(ValueError, match="expected \\['dets', 'labels'\\]"):
        YOLOXPersonDetector(path)


# ---------------------------------------------------------------------------------------------
# RTMPose whole-body and hand


def wholebody_logits():
    """Peaks for 133 keypoints on a 192 x 256 input: x bin 100 + k, y bin 50 + 2k."""
    k = np.arange(133)
    x = peaks(133, 384, 100 + k, 0.8)
    y = peaks(133, 512, 50 + 2 * k, 0.6)
    x[5] = -0.5  # keypoint 5: no positive response anywhere -> missing
    x[7, 100 + 7], y[7, 50 + 14] = 1.7, 1.5  # keypoint 7: a score above 1 -> clipped
    return x, y


def test_rtmpose_wholebody_maps_simcc_peaks_to_image_pixels(tmp_path):
    x, y = wholebody_logits()
    model = RTMPoseWholeBody(simcc_model(tmp_path / "wholebody.onnx", 192, 256, x, y))
    image = np.zeros((300, 400, 3), np.uint8)

    pose = model(image, PersonBox(np.array([100.0, 50.0, 180.0, 178.0]), 0.9))

    # mmpose's top-down crop: centre (140, 114), size (80, 128) x 1.25 = (100, 160), widened to
    # the 3:4 input = (120, 160), so 1.6 input pixels per image pixel.
    k = np.arange(133)
    expected = np.stack([140 + ((100 + k) / 2 - 96) / 1.6, 114 + ((50 + 2 * k) / 2 - 128) / 1.6], axis=-1)
    assert pose.keypoints.shape == (133, 2) and pose.scores.shape == (133,)
    present = k != 5
    np.testing.assert_allclose(pose.keypoints[present], expected[present], atol=1e-9)
    assert np.all(np.isnan(pose.keypoints[5])) and pose.scores[5] == 0.0
    assert pose.scores[7] == 1.0
    np.testing.assert_allclose(pose.scores[present & (k != 7)], 0.6, atol=1e-6)  # min of 0.8, 0.6

    left_points, left_scores = model.hand_joints["left"].take(pose)
    np.testing.assert_allclose(left_points, expected[91:112], atol=1e-9)
    np.testing.assert_array_equal(left_scores, pose.scores[91:112])
    right_points, _ = model.hand_joints["right"].take(pose)
    np.testing.assert_allclose(right_points, expected[112:133], atol=1e-9)

    mean_model = RTMPoseWholeBody(tmp_path / "wholebody.onnx", score_mode="mean")
    np.testing.assert_allclose(mean_model(image, np.array([100.0, 50.0, 180.0, 178.0])).scores[0], 0.7, atol=1e-6)


def test_rtmpose_checks_the_simcc_width_against_the_input(tmp_path):
    x, y = peaks(133, 192, 0, 1.0), peaks(133, 512, 0, 1.0)  # simcc_x should be 384 wide
    model = RTMPoseWholeBody(simcc_model(tmp_path / "split1.onnx", 192, 256, x, y))
    with pytest.raises(ValueError, match=r"'simcc_x' has shape \(1, 133, 192\), expected \[N, K, W\*2\]"):
        model(np.zeros((300, 400, 3), np.uint8), np.array([0.0, 0.0, 50.0, 50.0]))
    hand_sized = RTMPoseWholeBody(simcc_model(tmp_path / "k21.onnx", 192, 256, peaks(21, 384, 0, 1.0), peaks(21, 512, 0, 1.0)))
    with pytest.raises(ValueError, match="simcc_x"):
        hand_sized(np.zeros((300, 400, 3), np.uint8), np.array([0.0, 0.0, 50.0, 50.0]))


def hand_logits():
    k = np.arange(21)
    return peaks(21, 512, 200 + 5 * k, 0.9), peaks(21, 512, 300 - 4 * k, 0.7)


@pytest.mark.parametrize("batch", ["batch", 1])
def test_rtmpose_hand_on_a_rotated_box(tmp_path, batch):
    x, y = hand_logits()
    model = RTMPoseHand(simcc_model(tmp_path / "hand.onnx", 256, 256, x, y, batch=batch))
    assert model.batch_is_free == (batch == "batch")
    box = HandBox((300.0, 200.0), (80.0, 80.0), math.pi / 2, "right")
    image = np.zeros((400, 500, 3), np.uint8)

    hand = model(image, box)

    # 80 x 1.25 = 100 image pixels across 256 input pixels; the crop's x axis points down the
    # image and its y axis to the left, so input (u, v) is image (300 - (v - 128) / 2.56,
    # 200 + (u - 128) / 2.56).
    k = np.arange(21)
    u, v = (200 + 5 * k) / 2, (300 - 4 * k) / 2
    expected = np.stack([300 - (v - 128) / 2.56, 200 + (u - 128) / 2.56], axis=-1)
    np.testing.assert_allclose(hand.keypoints, expected, atol=1e-9)
    np.testing.assert_allclose(hand.scores, 0.7, atol=1e-6)
    assert hand.side is None and hand.box == box

    upright = HandBox((300.0, 200.0), (80.0, 80.0), 0.0, "left")
    both = model.estimate_many(image, [box, upright])
    np.testing.assert_allclose(both[0].keypoints, expected, atol=1e-9)
    expected_upright = np.stack([300 + (u - 128) / 2.56, 200 + (v - 128) / 2.56], axis=-1)
    np.testing.assert_allclose(both[1].keypoints, expected_upright, atol=1e-9)


@pytest.mark.parametrize("colour_order", [None, "rgb", "bgr"])
def test_rtmpose_normalises_the_crop_in_the_chosen_colour_order(tmp_path, colour_order):
    options = {} if colour_order is None else {"colour_order": colour_order}
    model = RTMPoseHand(simcc_statistic_model(tmp_path / "stats.onnx", 256, 256, 21), **options)
    colour_order = colour_order or "rgb"  # the default: RGB, as mmpose's configs train
    bgr = np.array([40, 160, 220])
    image = uniform_image(400, 300, bgr)

    hand = model(image, HandBox((200.0, 150.0), (80.0, 80.0), 0.4))  # the crop lies inside the image

    in_model_order = bgr[::-1] if colour_order == "rgb" else bgr
    mean = MEAN_RGB if colour_order == "rgb" else MEAN_RGB[::-1]
    std = STD_RGB if colour_order == "rgb" else STD_RGB[::-1]
    normalised = (in_model_order - mean) / std
    np.testing.assert_allclose(hand.scores, sigmoid(normalised[np.arange(21) % 3]), atol=1e-4)  # float32 sums


def test_sessions_name_the_file_and_fall_back_to_the_cpu(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.onnx"):
        RTMPoseHand(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.onnx"):
        RTMPoseHand(tmp_path / "junk.onnx")
    with pytest.raises(ValueError, match="providers"):
        resolve_providers("tpu")
    assert resolve_providers(None) == ["CPUExecutionProvider"]
    ort = import_onnxruntime()
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        with pytest.warns(RuntimeWarning, match="CUDAExecutionProvider"):
            assert resolve_providers("cuda") == ["CPUExecutionProvider"]
    else:
        assert resolve_providers("cuda") == ["CUDAExecutionProvider", "CPUExecutionProvider"]


def test_adapters_reject_images_that_are_not_bgr_uint8(tmp_path):
    x, y = hand_logits()
    model = RTMPoseHand(simcc_model(tmp_path / "hand.onnx", 256, 256, x, y))
    box = HandBox((50.0, 50.0), (40.0, 40.0))
    with pytest.raises(ValueError, match="uint8"):
        model(np.zeros((100, 100, 3), np.float32), box)
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        model(np.zeros((100, 100), np.uint8), box)


# ---------------------------------------------------------------------------------------------
# Fetching (never over the network here)


def test_extract_onnx_takes_the_one_model_out_of_an_sdk_zip(tmp_path):
    archive = tmp_path / "sdk.zip"
    with zipfile.ZipFile(archive, "w") as zipped:
        zipped.writestr("20230320/rtmpose-m/end2end.onnx", b"model bytes")
        zipped.writestr("20230320/rtmpose-m/pipeline.json", b"{}")
    target = tmp_path / "rtmpose-m-hand-256x256.onnx"
    paper_fetch.extract_onnx(archive, target)
    assert target.read_bytes() == b"model bytes"
    assert (tmp_path / "rtmpose-m-hand-256x256.pipeline.json").read_bytes() == b"{}"

    with zipfile.ZipFile(tmp_path / "two.zip", "w") as zipped:
        zipped.writestr("a.onnx", b"1")
        zipped.writestr("b.onnx", b"2")
    with pytest.raises(paper_fetch.PaperFetchError, match="2 .onnx files"):
        paper_fetch.extract_onnx(tmp_path / "two.zip", tmp_path / "x.onnx")


def test_models_fetch_command_checks_its_arguments_before_downloading(capsys):
    assert main(["models", "fetch"]) == 2
    assert "--paper" in capsys.readouterr().err

    with pytest.raises(SystemExit) as exited:  # argparse's choices: exit status 2
        main(["models", "fetch", "--paper", "--only", "rtmpose-xxl"])
    assert exited.value.code == 2
    assert "rtmpose-xxl" in capsys.readouterr().err
    with pytest.raises(ValueError, match="rtmpose-xxl"):  # the library, called directly
        paper_fetch.fetch_paper_models(names=["rtmpose-xxl"])
    assert set(paper_fetch.DEFAULT_PAPER_SET) <= {m.name for m in paper_fetch.PAPER_MODELS}
    assert all(m.url.startswith("https://download.openmmlab.com/") for m in paper_fetch.PAPER_MODELS)


def test_hand_box_crop_in_the_adapter_follows_the_box_rotation(tmp_path):
    """The crop itself (not just the keypoint mapping) follows the box: a bright patch that
    lies on the rotated box's +x side must appear on the crop's right half."""
    x, y = hand_logits()
    model = RTMPoseHand(simcc_model(tmp_path / "hand.onnx", 256, 256, x, y))
    image = np.zeros((400, 500, 3), np.uint8)
    cv2.circle(image, (300, 230), 8, (255, 255, 255), -1)  # 30 px below the centre
    box = HandBox((300.0, 200.0), (80.0, 80.0), math.pi / 2)  # its x axis points down
    crop = warp_crop(image, model.crop_matrix(box.centre, box.size, box.rotation), model.input_size)
    bright = np.argwhere(crop[..., 0] > 128)
    assert len(bright) > 0
    # 30 px along the box's x axis = 30 x 2.56 = 76.8 input pixels right of the centre.
    np.testing.assert_allclose(bright.mean(axis=0), [128, 128 + 76.8], atol=1.5)
