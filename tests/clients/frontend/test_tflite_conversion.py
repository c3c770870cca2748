"""The project's TFLite -> ONNX converter against the .tflite originals run by ai-edge-litert.

Tolerance: both sides compute in fp32 from the same fp16 weights widened to fp32 (TFLite's
DEQUANTIZE does exactly what the converter folds), so they differ only by the order of the
floating-point sums (XNNPACK vs onnxruntime's MLAS kernels) accumulated through 100-300 layers.
That gives 1e-7 to 5e-5 of each output's largest magnitude; an error in a layout, padding,
resize mode or weight layout shows up as 1e-2 or more. We require max |onnx - tflite| <= 5e-4 x
max(1, max |tflite|) per output (the floor of 1 covers probabilities that are all near 0).
One exception: pose_landmark_full's segmentation logits (Identity_2, values in the thousands
that cancel) differ by up to 8e-4 of their range between TFLite's own XNNPACK and reference
kernels, so they get 2e-3 (the front end does not use them).
"""

from __future__ import annotations

from pathlib import Path

import flatbuffers
import numpy as np
import pytest
import tflite
from handgraph.clients.frontend import model_store, tflite_onnx
from handgraph.clients.frontend.runtime import import_onnxruntime

ort = import_onnxruntime()

Interpreter = pytest.importorskip(
    "ai_edge_litert.interpreter", reason="ai-edge-litert (the test extra) runs the .tflite reference"
).Interpreter

RELATIVE_TOLERANCE = 5e-4
LOOSER = {("pose_landmark_full", "Identity_2"): 2e-3}  # see the module docstring
GRACE_HOPPER = Path(__import__("matplotlib").get_data_path()) / "sample_data" / "grace_hopper.jpg"  # US Navy photo, public domain
MODEL_INPUT_RANGE = {  # what each model is fed by MediaPipe's graphs
    "pose_detection": (-1.0, 1.0),
    "pose_landmark_full": (0.0, 1.0),
    "palm_detection_full": (0.0, 1.0),
    "hand_landmark_full": (0.0, 1.0),
}


@pytest.fixture(scope="module")
def tflite_paths(models) -> dict[str, Path]:
    # `models` (tests/conftest.py) installs them; the .tflite originals sit beside the .onnx.
    return {name: paths["tflite"] for name, paths in model_store.model_paths().items()}


@pytest.fixture(scope="module")
def converted(tflite_paths) -> dict[str, ort.InferenceSession]:
    sessions = {}
    for name, path in tflite_paths.items():
        model = tflite_onnx.convert(path)
        sessions[name] = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return sessions


def _reference(path: Path, batch: np.ndarray) -> dict[str, np.ndarray]:
    interpreter = Interpreter(model_path=str(path), num_threads=1)
    interpreter.allocate_tensors()
    interpreter.set_tensor(interpreter.get_input_details()[0]["index"], batch)
    interpreter.invoke()
    return {o["name"]: interpreter.get_tensor(o["index"]) for o in interpreter.get_output_details()}


def _real_image(size: int, value_range: tuple[float, float]) -> np.ndarray:
    import cv2

    image = cv2.imread(str(GRACE_HOPPER))
    assert image is not None, f"matplotlib's sample image {GRACE_HOPPER} is missing"
    rgb = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)[..., ::-1]
    low, high = value_range
    return (rgb.astype(np.float32) / 255.0 * (high - low) + low)[None]


def _random_image(size: int, value_range: tuple[float, float], seed: int) -> np.ndarray:
    low, high = value_range
    return np.random.default_rng(seed).uniform(low, high, (1, size, size, 3)).astype(np.float32)


@pytest.mark.parametrize("name", list(model_store.MODELS))
@pytest.mark.parametrize("source", ["random", "real image"])
def test_converted_model_matches_the_tflite_original(name, source, tflite_paths, converted):
    session = converted[name]
    size = session.get_inputs()[0].shape[1]
    value_range = MODEL_INPUT_RANGE[name]
    batch = _random_image(size, value_range, seed=7) if source == "random" else _real_image(size, value_range)
    expected = _reference(tflite_paths[name], batch)
    got = dict(zip([o.name for o in session.get_outputs()], session.run(None, {session.get_inputs()[0].name: batch})))
    assert set(got) == set(expected), "the ONNX model keeps the TFLite output names"
    for output, reference in expected.items():
        assert got[output].shape == reference.shape, f"{name}:{output} shape"
        scale = float(np.abs(reference).max())
        error = float(np.abs(got[output] - reference).max())
        tolerance = LOOSER.get((name, output), RELATIVE_TOLERANCE)
        assert error <= tolerance * max(scale, 1.0), f"{name}:{output}: max error {error:.3g} for outputs up to {scale:.3g}"


def test_batch_axis_is_free_and_items_are_independent(converted):
    session = converted["hand_landmark_full"]
    batch = np.concatenate([_random_image(224, (0, 1), seed=1), _real_image(224, (0, 1))])
    together = session.run(None, {"input_1": batch})
    alone = session.run(None, {"input_1": batch[1:]})
    for a, b in zip(together, alone):
        np.testing.assert_allclose(a[1:], b, rtol=0, atol=1e-5)


def test_the_four_models_use_only_supported_operators(tflite_paths):
    used = set()
    for path in tflite_paths.values():
        used |= set(tflite_onnx.model_operators(path))
    assert used <= tflite_onnx.SUPPORTED_OPS
    # the converted graphs hold no fp16 / sparse left-overs
    for path in tflite_paths.values():
        model = tflite_onnx.convert(path)
        assert {n.op_type for n in model.graph.node} <= {
            "Conv",
            "Clip",
            "Relu",
            "Add",
            "Min",
            "Mul",
            "MaxPool",
            "Pad",
            "Resize",
            "Reshape",
            "Concat",
            "Transpose",
            "DepthToSpace",
            "ReduceMean",
            "Gemm",
            "Sigmoid",
            "Identity",
        }


# ---------------------------------------------------------------------------------------------
# DENSIFY: the TFLite sparsity format, decoded independently of any model


def _encode_sparse(dense: np.ndarray, block: tuple[int, int] | None):
    """A plain-loop TFLite encoder for a 2-D matrix: rows dense, columns CSR (or, with a block
    size, block rows dense, block columns CSR, blocks dense inside), as the schema defines."""
    rows, cols = dense.shape
    if block is None:
        segments, indices, values = [0], [], []
        for r in range(rows):
            for c in range(cols):
                if dense[r, c] != 0:
                    indices.append(c)
                    values.append(dense[r, c])
            segments.append(len(indices))
        metadata = [("dense", rows, None), ("csr", np.array(segments), np.array(indices))]
        return np.array(values, dtype=dense.dtype), [0, 1], [], metadata
    br, bc = block
    segments, indices, values = [0], [], []
    for r in range(rows // br):
        for c in range(cols // bc):
            tile = dense[r * br : (r + 1) * br, c * bc : (c + 1) * bc]
            if np.any(tile != 0):
                indices.append(c)
                values.extend(tile.reshape(-1))
        segments.append(len(indices))
    metadata = [
        ("dense", rows // br, None),
        ("csr", np.array(segments), np.array(indices)),
        ("dense", br, None),
        ("dense", bc, None),
    ]
    return np.array(values, dtype=dense.dtype), [0, 1, 2, 3], [0, 1], metadata


@pytest.mark.parametrize("block", [None, (2, 2), (1, 4)])
def test_densify_inverts_the_tflite_sparsity_format(block):
    rng = np.random.default_rng(3)
    dense = rng.normal(size=(6, 8)).astype(np.float16)
    if block is None:
        dense[rng.random(dense.shape) < 0.6] = 0
    else:
        br, bc = block
        mask = rng.random((6 // br, 8 // bc)) < 0.5
        dense *= np.kron(mask, np.ones(block)).astype(np.float16)
    values, traversal, block_map, metadata = _encode_sparse(dense, block)
    np.testing.assert_array_equal(tflite_onnx.densify(values, dense.shape, traversal, block_map, metadata), dense)


def test_densify_rejects_metadata_that_does_not_match_the_values():
    values, traversal, block_map, metadata = _encode_sparse(np.eye(3, dtype=np.float32), None)
    with pytest.raises(tflite_onnx.UnsupportedTFLiteModel, match="stored values"):
        tflite_onnx.densify(values[:-1], (3, 3), traversal, block_map, metadata)


# ---------------------------------------------------------------------------------------------
# A model with an operator outside the supported set fails at conversion, naming it


def _one_op_model(operator: int) -> bytes:
    """A float32 [1, 4] -> [1, 4] TFLite model with a single builtin operator and no options."""
    builder = flatbuffers.Builder(1024)
    names = [builder.CreateString(n) for n in ("x", "y")]
    tensors = []
    for name in names:
        tflite.TensorStartShapeVector(builder, 2)
        builder.PrependInt32(4)
        builder.PrependInt32(1)
        shape = builder.EndVector()
        tflite.TensorStart(builder)
        tflite.TensorAddShape(builder, shape)
        tflite.TensorAddType(builder, tflite.TensorType.FLOAT32)
        tflite.TensorAddBuffer(builder, 0)
        tflite.TensorAddName(builder, name)
        tensors.append(tflite.TensorEnd(builder))

    def int_vector(start, values):
        start(builder, len(values))
        for v in reversed(values):
            builder.PrependInt32(v)
        return builder.EndVector()

    op_inputs = int_vector(tflite.OperatorStartInputsVector, [0])
    op_outputs = int_vector(tflite.OperatorStartOutputsVector, [1])
    tflite.OperatorStart(builder)
    tflite.OperatorAddOpcodeIndex(builder, 0)
    tflite.OperatorAddInputs(builder, op_inputs)
    tflite.OperatorAddOutputs(builder, op_outputs)
    op = tflite.OperatorEnd(builder)
    tflite.SubGraphStartTensorsVector(builder, 2)
    for t in reversed(tensors):
        builder.PrependUOffsetTRelative(t)
    tensor_vector = builder.EndVector()
    tflite.SubGraphStartOperatorsVector(builder, 1)
    builder.PrependUOffsetTRelative(op)
    op_vector = builder.EndVector()
    graph_inputs = int_vector(tflite.SubGraphStartInputsVector, [0])
    graph_outputs = int_vector(tflite.SubGraphStartOutputsVector, [1])
    tflite.SubGraphStart(builder)
    tflite.SubGraphAddTensors(builder, tensor_vector)
    tflite.SubGraphAddInputs(builder, graph_inputs)
    tflite.SubGraphAddOutputs(builder, graph_outputs)
    tflite.SubGraphAddOperators(builder, op_vector)
    subgraph = tflite.SubGraphEnd(builder)
    tflite.OperatorCodeStart(builder)
    tflite.OperatorCodeAddBuiltinCode(builder, operator)
    tflite.OperatorCodeAddDeprecatedBuiltinCode(builder, min(operator, 127))
    tflite.OperatorCodeAddVersion(builder, 1)
    code = tflite.OperatorCodeEnd(builder)
    tflite.BufferStart(builder)
    empty_buffer = tflite.BufferEnd(builder)
    tflite.ModelStartOperatorCodesVector(builder, 1)
    builder.PrependUOffsetTRelative(code)
    codes = builder.EndVector()
    tflite.ModelStartSubgraphsVector(builder, 1)
    builder.PrependUOffsetTRelative(subgraph)
    subgraphs = builder.EndVector()
    tflite.ModelStartBuffersVector(builder, 1)
    builder.PrependUOffsetTRelative(empty_buffer)
    buffers = builder.EndVector()
    tflite.ModelStart(builder)
    tflite.ModelAddVersion(builder, 3)
    tflite.ModelAddOperatorCodes(builder, codes)
    tflite.ModelAddSubgraphs(builder, subgraphs)
    tflite.ModelAddBuffers(builder, buffers)
    builder.Finish(tflite.ModelEnd(builder), file_identifier=b"TFL3")
    return bytes(builder.Output())


def test_a_supported_operator_in_a_built_model_converts_and_matches_litert(tmp_path):
    data = _one_op_model(tflite.BuiltinOperator.LOGISTIC)
    path = tmp_path / "logistic.tflite"
    path.write_bytes(data)
    x = np.linspace(-3, 3, 4, dtype=np.float32)[None]
    session = ort.InferenceSession(tflite_onnx.convert(data).SerializeToString(), providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(None, {"x": x})[0], _reference(path, x)["y"], rtol=1e-6)


def test_an_unsupported_operator_is_named_in_the_error():
    with pytest.raises(tflite_onnx.UnsupportedTFLiteModel, match=r"operator SOFTMAX \(#0\) is not supported"):
        tflite_onnx.convert(_one_op_model(tflite.BuiltinOperator.SOFTMAX))
