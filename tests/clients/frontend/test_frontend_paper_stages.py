"""The front end on the published pipeline's model contracts (YOLO11, RTMPose whole-body and hand).

The real models cannot be downloaded here, so tiny ONNX models with their exact input and
output signatures stand in: each answers the same thing for every input (a person box; a
whole-body pose whose hands lie at known places; a hand layout in the hand crop). That is
enough to check the plumbing the other tests cannot: ``--person-model``, ``--pose-model`` and
``--hand-model`` build the paper's stages, the keyframes come from the whole-body hand joints,
a hand model without a presence score drives the tracker, and the keypoints land in image
pixels where the whole-body model put the hands.
"""

from __future__ import annotations

import cv2
import numpy as np
import onnx
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.frontend.paper_models import (
    RTMPoseHand,
    RTMPoseWholeBody,
    YOLO11PersonDetector,
)
from handgraph.clients.frontend.pipeline import build_front_end, detect
from handgraph.estimators.io import read_detections, write_detections, write_rig_toml
from handgraph.estimators.simulation import ring_rig
from onnx import TensorProto, helper, numpy_helper

WIDTH, HEIGHT = 320, 240
PERSON = np.array([60.0, 20.0, 260.0, 220.0])  # x1 y1 x2 y2 in the image
HANDS = {"left": (110.0, 150.0), "right": (210.0, 150.0)}  # where the whole-body model puts each wrist


def open_hand(wrist, size: float) -> np.ndarray:
    """[21, 2] an open hand pointing up from ``wrist`` (x right, y down), ``size`` long."""
    joints = [np.zeros(2)]
    for angle in np.linspace(-0.6, 0.6, 5):
        direction = np.array([np.sin(angle), -np.cos(angle)])
        joints += [direction * size * (0.35 + 0.16 * k) for k in range(4)]
    return np.asarray(wrist, dtype=np.float64) + np.array(joints)


def constant_model(path, inputs: list, outputs: dict[str, np.ndarray]) -> str:
    """An ONNX model answering ``outputs`` (each [1, ...], repeated over the batch) to any input."""
    nodes, initializers = [], []
    image = inputs[0].name
    initializers.append(numpy_helper.from_array(np.array([-1, 1, 1], np.int64), "shape"))
    initializers.append(numpy_helper.from_array(np.array(0.0, np.float32), "zero"))
    nodes += [
        helper.make_node("ReduceMean", [image], ["mean"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["mean", "shape"], ["flat"]),
        helper.make_node("Mul", ["flat", "zero"], ["nothing"]),  # [B, 1, 1] zeros: keeps the batch
    ]
    infos = []
    for name, value in outputs.items():
        initializers.append(numpy_helper.from_array(value.astype(np.float32), f"{name}_value"))
        nodes.append(helper.make_node("Add", [f"{name}_value", "nothing"], [name]))
        infos.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["batch", *value.shape[1:]]))
    model = helper.make_model(helper.make_graph(nodes, "constant", inputs, infos, initializers), opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)


def image_input(name, width, height, batch="batch"):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, [batch, 3, height, width])


def simcc(points_in_input: np.ndarray, width: int, height: int, value: float = 0.9):
    """SimCC logits [1, K, 2W], [1, K, 2H] peaking at points [K, 2] of the model input."""
    k = len(points_in_input)
    x, y = np.zeros((1, k, 2 * width)), np.zeros((1, k, 2 * height))
    bins = np.rint(points_in_input * 2.0).astype(int)
    x[0, np.arange(k), np.clip(bins[:, 0], 0, 2 * width - 1)] = value
    y[0, np.arange(k), np.clip(bins[:, 1], 0, 2 * height - 1)] = value
    return x, y


@pytest.fixture(scope="module")
def paper_models(tmp_path_factory):
    folder = tmp_path_factory.mktemp("paper")
    # YOLO11: [1, 84, 8400]; one anchor holds the person, in the centred 640 x 640 letterbox
    # (scale 2, 80 rows of padding above and below).
    output = np.zeros((1, 84, 8400))
    x1, y1, x2, y2 = PERSON * 2 + np.array([0, 80, 0, 80])
    output[0, :4, 0] = [(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1]
    output[0, 4, 0] = 0.9
    yolo = constant_model(folder / "yolo11.onnx", [image_input("images", 640, 640, 1)], {"output0": output})
    # Whole-body (RTMW 288 x 384): the person crop is the box x 1.25, grown to 3:4.
    wholebody_points = np.full((133, 2), 10.0)
    for side, start in (("left", 91), ("right", 112)):
        wholebody_points[start : start + 21] = open_hand(HANDS[side], 40.0)
    centre, size = (PERSON[:2] + PERSON[2:]) / 2, 1.25 * (PERSON[2:] - PERSON[:2])
    size = np.array([max(size[0], size[1] * 0.75), max(size[1], size[0] / 0.75)])
    in_input = (wholebody_points - centre) * np.array([288, 384]) / size + np.array([144, 192])
    x, y = simcc(in_input, 288, 384)
    wholebody = constant_model(folder / "rtmw.onnx", [image_input("input", 288, 384)], {"simcc_x": x, "simcc_y": y})
    # Hand (256 x 256): an upright hand filling the middle of its crop.
    x, y = simcc(open_hand((128.0, 200.0), 130.0), 256, 256)
    hand = constant_model(folder / "rtmpose-hand.onnx", [image_input("input", 256, 256)], {"simcc_x": x, "simcc_y": y})
    return {"person": yolo, "pose": wholebody, "hand": hand}


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    folder = tmp_path_factory.mktemp("paper_clip")
    rig = ring_rig(3, radius=2.0, height=1.5, size=(WIDTH, HEIGHT), focal_px=300.0)
    write_rig_toml(rig, folder / "rig.toml")
    noise = np.random.default_rng(0).integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    views = []
    for camera in rig.names:
        (folder / camera).mkdir()
        for t in range(5):
            cv2.imwrite(str(folder / camera / f"{t}.png"), noise)
        views.append(str(folder / camera))
    return rig, folder, views


def test_the_paper_stages_are_built_from_their_files(paper_models):
    front = build_front_end(paper_models["person"], paper_models["pose"], paper_models["hand"])
    assert isinstance(front.person, YOLO11PersonDetector)
    assert isinstance(front.pose, RTMPoseWholeBody) and isinstance(front.hand, RTMPoseHand)
    assert front.palm is not None  # lost hands are still looked for with MediaPipe's palm detector
    assert build_front_end(paper_models["person"], paper_models["pose"], paper_models["hand"], tracker="mil").palm is None


def test_detect_runs_the_published_pipeline_on_its_models_contracts(paper_models, clip):
    rig, _, views = clip
    front = build_front_end(paper_models["person"], paper_models["pose"], paper_models["hand"], redetect=False)
    report = {}
    det = detect(views, rig, front, report=report, progress=False)
    assert det.keypoints.shape == (5, 3, 2, 21, 2)
    assert report["tracks"] == 6 and report["tracked_frames"] == 30, "one track per camera and hand covers the clip"
    assert (det.confidence > 0).all() and np.allclose(det.confidence[det.confidence > 0], 0.9)
    for s, side in enumerate(("left", "right")):
        wrists = det.keypoints[:, :, s, 0]
        # the hand model's own layout, found from the whole-body hand: the wrist lands near it
        assert (np.linalg.norm(wrists - HANDS[side], axis=-1) < 25).all(), (side, wrists[0])


def test_the_command_line_takes_the_model_files(paper_models, clip, tmp_path, capsys):
    _, folder, views = clip
    out = tmp_path / "det.npz"
    argv = ["detect", "--videos", *views, "--rig", str(folder / "rig.toml"), "--out", str(out), "--no-redetect"]
    argv += ["--person-model", paper_models["person"], "--pose-model", paper_models["pose"], "--hand-model", paper_models["hand"]]
    assert main([*argv, "--tracker", "mil", "--stride", "2"]) == 0
    det = read_detections(out)
    np.testing.assert_array_equal(det.frames, [0, 2, 4])
    assert (det.confidence > 0).any(axis=-1).all(), "every view finds both hands"
    assert "3 frames x 3 cameras" in capsys.readouterr().out


def test_several_people_mode_runs_on_the_paper_stages(paper_models, clip, tmp_path):
    rig, _, views = clip
    front = build_front_end(paper_models["person"], paper_models["pose"], paper_models["hand"], redetect=False)
    report = {}
    det = detect(views, rig, front, people=3, report=report, progress=False)
    assert not det.assigned and [slot.label for slot in det.hands] == ["left", "right"]
    assert report["people"] == 1 and report["hands"] == 5 * 3 * 2 and report["fit"] is not None
    assert (det.confidence > 0).all()
    np.testing.assert_array_equal(det.body, 0)  # the one person's hands, in every view and frame
    for c in range(3):
        for s, side in enumerate(("left", "right")):
            assert len(np.unique(det.view_track[:, c, s])) == 1, "one 2D track per hand and camera"
            assert (np.linalg.norm(det.keypoints[:, c, s, 0] - HANDS[side], axis=-1) < 25).all()
    path = tmp_path / "people.npz"
    write_detections(det, path)
    back = read_detections(path)
    assert not back.assigned
    np.testing.assert_array_equal(back.view_track, det.view_track)
    np.testing.assert_array_equal(back.body, det.body)
