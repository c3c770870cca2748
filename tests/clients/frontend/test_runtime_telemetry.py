"""No onnxruntime telemetry: a session the front end opens leaves nothing in the home folder.

Each run is a fresh interpreter (onnxruntime decides at its first import) with HOME pointed at
a temporary folder; a plain `import onnxruntime` beside it shows what the check would catch.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from onnx import TensorProto, helper

RUN_PLAIN = """
import sys, numpy as np, onnxruntime
session = onnxruntime.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
session.run(None, {"x": np.ones((1, 2), np.float32)})
"""
RUN_OURS = """
import sys, numpy as np
from handgraph.clients.frontend.runtime import open_session
open_session(sys.argv[1]).run(None, {"x": np.ones((1, 2), np.float32)})
"""


def relu_model(path: Path) -> Path:
    graph = helper.make_graph(
        [helper.make_node("Relu", ["x"], ["y"])],
        "relu",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    path.write_bytes(model.SerializeToString())
    return path


def files_left(script: str, model: Path, home: Path) -> list[str]:
    home.mkdir()
    # onnxruntime collects nothing where CI is set (as on CI machines), which would hide what
    # this test looks for: both runs are made as on a user's machine.
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_CACHE_HOME", "ORT_DISABLE_TELEMETRY", "CI")}
    env["HOME"] = str(home)
    subprocess.run([sys.executable, "-c", script, str(model)], env=env, check=True, timeout=60)
    return sorted(str(p.relative_to(home)) for p in home.rglob("*") if p.is_file())


def test_sessions_write_no_telemetry(tmp_path):
    model = relu_model(tmp_path / "relu.onnx")
    plain = files_left(RUN_PLAIN, model, tmp_path / "plain")
    # The control: onnxruntime left alone writes its device id (1.32 does).
    assert any(".onnxruntime" in name for name in plain), plain
    assert files_left(RUN_OURS, model, tmp_path / "ours") == []
