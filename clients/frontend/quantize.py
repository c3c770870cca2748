"""An int8 copy of MediaPipe's hand model, for a live front end that must keep up with its cameras.

The live front end spends most of a frame set in the hand-landmark model (about 11 calls a set
at 4 cameras; docs/benchmarks.md, "Live: profile"). onnxruntime's CPU provider runs a statically
quantised copy of it (QDQ: int8 weights per output channel, uint8 activations, their ranges
calibrated on real crops; the output heads in float) 1.26-1.43 x as fast here, its keypoints
0.39 px from fp32's (median) on a live run's crops: docs/benchmarks.md, "Live: the hand models
in int8". Offline ``detect`` always runs fp32; ``live --hand-precision int8`` asks for this copy.

Calibration crops come from the sample clip's photo (the man by the bus, both hands visible:
:func:`.sample_clip.load_photo`, the cached photo the tests and ``handgraph sample-clip`` use):
the fp32 models find its two hands, and each hand's box is turned, scaled, shifted and mirrored
with a fixed seed, so that the activations' ranges cover the boxes a tracker gives. The palm
detector's crops (for bench/bench_live_int8.py, which shows why it is not quantised) are the
photo turned, scaled and shifted on a grey background, as a camera sees it. The copy is built
on first use (seconds) and cached beside the fp32 models, never shipped:

    <cache root>/models/mediapipe-0.10.21/{name}.int8.onnx, {name}.int8.json

the JSON recording the fp32 model's sha256 and :data:`QUANTIZER_REVISION`, so a copy is rebuilt
when either changes.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from handgraph.estimators.io.atomic import atomic_write

from .downloads import sha256_file
from .model_store import _install_lock, ensure_models, model_dir, progress_to_stderr

__all__ = [
    "PRECISIONS",
    "QUANTIZABLE",
    "QUANTIZER_REVISION",
    "calibration_tensors",
    "ensure_int8_models",
    "int8_model_path",
    "quantize_model",
]

PRECISIONS = ("fp32", "int8")
# The palm detector is not among them: its PReLUs (Relu, Min, Mul, Add after conversion) stay
# float, and its copy ran 0.35 x as fast as fp32 with int8 activations; with uint8 its upsampling
# (Resize, sizes on axes 2-3, between QDQ pairs) fails onnxruntime 1.32's shape inference at
# load. bench/bench_live_int8.py measures it again.
QUANTIZABLE = ("hand_landmark_full",)
CALIBRATED = ("hand_landmark_full", "palm_detection_full")
# Bump when the calibration or the quantisation settings change, so cached copies are rebuilt.
QUANTIZER_REVISION = 1
CALIBRATION_CROPS = {"hand_landmark_full": 96, "palm_detection_full": 32}
SEED = 13

Progress = Callable[[str], None]


# ---------------------------------------------------------------------------------------------
# Calibration crops


def _photo_hands(photo: np.ndarray, hand, palm) -> list:
    """The photo's hands as the fp32 models see them: a HandBox per hand, from its landmarks."""
    from .mediapipe_models import hand_box_from_landmarks

    boxes = []
    for found in palm(photo):
        keypoints = hand(photo, found.hand_box)
        if np.isfinite(keypoints.keypoints).all():
            boxes.append(hand_box_from_landmarks(keypoints.keypoints))
    if not boxes:
        raise RuntimeError("the calibration photo's hands were not found by the fp32 models; the photo or the models are not the pinned ones")
    return boxes


def _hand_tensors(photo: np.ndarray, hand, boxes: list, count: int, rng: np.random.Generator) -> np.ndarray:
    """[count, 224, 224, 3] inputs of ``hand`` (a HandLandmarker): each hand's box turned (sd 20
    degrees), scaled (0.85-1.3), shifted (up to 10 % of its side), and in one of two mirrored
    (the other side)."""
    from .stages import HandBox

    mirrored = np.ascontiguousarray(photo[:, ::-1])
    width = photo.shape[1]
    tensors = []
    for i in range(count):
        box = boxes[i % len(boxes)]
        image, (cx, cy), rotation = photo, box.centre, box.rotation
        if i % 2:
            image, cx, rotation = mirrored, width - 1 - cx, -rotation
        side = box.size[0] * rng.uniform(0.85, 1.3)
        shift = rng.uniform(-0.1, 0.1, size=2) * box.size[0]
        turned = HandBox((cx + shift[0], cy + shift[1]), (side, side), rotation + math.radians(rng.normal(0.0, 20.0)))
        tensors.append(hand.preprocess(image, turned)[0][0])
    return np.stack(tensors)


def _palm_tensors(photo: np.ndarray, palm, count: int, rng: np.random.Generator) -> np.ndarray:
    """[count, 192, 192, 3] inputs of ``palm`` (a PalmDetector): the photo turned (sd 10
    degrees), scaled (0.5-1) and shifted on a grey frame of 16:9, as a camera's frame."""
    height = photo.shape[0]
    frame_size = (int(height * 16 / 9), height)
    tensors = []
    for _ in range(count):
        scale = rng.uniform(0.5, 1.0)
        centre = (frame_size[0] / 2 + rng.uniform(-0.3, 0.3) * frame_size[0], frame_size[1] / 2 + rng.uniform(-0.1, 0.1) * frame_size[1])
        matrix = cv2.getRotationMatrix2D((photo.shape[1] / 2, photo.shape[0] / 2), rng.normal(0.0, 10.0), scale)
        matrix[:, 2] += np.array(centre) - np.array([photo.shape[1] / 2, photo.shape[0] / 2])
        frame = cv2.warpAffine(photo, matrix, frame_size, borderValue=(90, 90, 90))
        tensors.append(palm.preprocess(frame)[0][0])
    return np.stack(tensors)


def calibration_tensors(name: str, photo: np.ndarray, fp32_paths: dict[str, Path]) -> np.ndarray:
    """[N, S, S, 3] float32 inputs of model ``name`` made from ``photo`` (BGR uint8), fixed seed."""
    from .mediapipe_models import HandLandmarker, PalmDetector

    if name not in CALIBRATED:
        raise ValueError(f"no calibration crops are made for {name!r}; choose from {CALIBRATED}")
    rng = np.random.default_rng(SEED)
    palm = PalmDetector(fp32_paths["palm_detection_full"], threads=1)
    if name == "palm_detection_full":
        return _palm_tensors(photo, palm, CALIBRATION_CROPS[name], rng)
    hand = HandLandmarker(fp32_paths["hand_landmark_full"], threads=1)
    return _hand_tensors(photo, hand, _photo_hands(photo, hand, palm), CALIBRATION_CROPS[name], rng)


# ---------------------------------------------------------------------------------------------
# Quantisation


class _Reader:
    """onnxruntime.quantization's CalibrationDataReader over [N, ...] inputs, one at a time."""

    def __init__(self, input_name: str, tensors: np.ndarray) -> None:
        self.input_name, self.tensors, self.index = input_name, tensors, 0

    def get_next(self):
        if self.index >= len(self.tensors):
            return None
        self.index += 1
        return {self.input_name: self.tensors[self.index - 1 : self.index]}

    def rewind(self) -> None:
        self.index = 0


def quantize_model(source: str | Path, target: str | Path, tensors: np.ndarray, activations: str = "uint8") -> None:
    """Write ``source``'s statically quantised copy to ``target``: QDQ, int8 weights per output
    channel, ``activations`` ("uint8" or "int8") calibrated (min-max) on ``tensors`` [N, ...]
    float32.

    uint8 is what onnxruntime's CPU provider fuses whole here: the hand model becomes QLinearConv,
    QLinearAdd and QGemm throughout, where with int8 activations 14 of its 47 convolutions and
    its 9 additions stayed float between DequantizeLinear and QuantizeLinear, and ran no faster
    than fp32 (onnxruntime 1.32, docs/benchmarks.md).
    """
    import onnx

    from .runtime import import_onnxruntime

    import_onnxruntime()  # telemetry off before onnxruntime.quantization imports it
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    types = {"uint8": QuantType.QUInt8, "int8": QuantType.QInt8}
    if activations not in types:
        raise ValueError(f"activations must be 'uint8' or 'int8', got {activations!r}")
    graph = onnx.load(str(source), load_external_data=False).graph
    # The output heads (fully connected: the hand model's 21 x 3 coordinates, presence,
    # handedness) stay float: their 8-bit outputs would step by about a pixel of the crop.
    heads = [node.name for node in graph.node if node.op_type == "Gemm"]
    with tempfile.TemporaryDirectory(prefix="handgraph-quantize-") as scratch:
        prepared = Path(scratch) / "prepared.onnx"
        # onnx shape inference only: onnxruntime's optimisation here wrote layout-specific nodes
        quant_pre_process(str(source), str(prepared), skip_optimization=True, skip_symbolic_shape=True)
        quantize_static(
            str(prepared),
            str(Path(scratch) / "int8.onnx"),
            _Reader(graph.input[0].name, np.ascontiguousarray(tensors, dtype=np.float32)),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=types[activations],
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=heads,
        )
        atomic_write(Path(target), (Path(scratch) / "int8.onnx").read_bytes())


# ---------------------------------------------------------------------------------------------
# The cache


def int8_model_path(name: str, cache_dir: str | Path | None = None) -> Path:
    """Where the int8 copy of model ``name`` is cached (built or not)."""
    return model_dir(cache_dir) / f"{name}.int8.onnx"


def _record_path(name: str, cache_dir: str | Path | None) -> Path:
    return model_dir(cache_dir) / f"{name}.int8.json"


def _expected_record(fp32: Path) -> dict:
    return {"source_sha256": sha256_file(fp32), "quantizer_revision": QUANTIZER_REVISION}


def _is_current(name: str, fp32: Path, cache_dir: str | Path | None) -> bool:
    try:
        record = json.loads(_record_path(name, cache_dir).read_text())
    except (OSError, ValueError):
        return False
    return int8_model_path(name, cache_dir).is_file() and record == _expected_record(fp32)


def ensure_int8_models(
    names=QUANTIZABLE, cache_dir: str | Path | None = None, progress: Progress | None = None, photo: np.ndarray | None = None
) -> dict[str, Path]:
    """{name: int8 .onnx path} of the requested models, quantising on first use.

    photo: the calibration image (default: the sample clip's, :func:`.sample_clip.load_photo`).
    progress: called with one line per model quantised (default: a line on stderr).
    """
    wanted = list(names)
    unknown = [n for n in wanted if n not in QUANTIZABLE]
    if unknown:
        raise ValueError(f"no int8 copy is made of {unknown}; choose from {list(QUANTIZABLE)}")
    fp32 = ensure_models(CALIBRATED, cache_dir)  # the palm detector finds the photo's hands
    with _install_lock(model_dir(cache_dir)):
        for name in wanted:
            if _is_current(name, fp32[name], cache_dir):
                continue
            if photo is None:
                from .sample_clip import load_photo

                photo = load_photo(cache_dir)
            (progress or progress_to_stderr)(f"quantising {name} to int8 (calibrated on {CALIBRATION_CROPS[name]} crops of the sample clip's photo)")
            quantize_model(fp32[name], int8_model_path(name, cache_dir), calibration_tensors(name, photo, fp32))
            atomic_write(_record_path(name, cache_dir), json.dumps(_expected_record(fp32[name]), sort_keys=True).encode())
    return {name: int8_model_path(name, cache_dir) for name in wanted}
