"""The committed stubs are what the pinned grpcio-tools makes of the committed schema."""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "proto"))

from generate import generate  # noqa: E402  (proto/generate.py, the documented command)


def test_stubs_match_the_schema(tmp_path):
    for fresh in generate(tmp_path):
        committed = REPO / "proto" / fresh.relative_to(tmp_path)
        assert committed.exists(), f"{committed} is missing: run python proto/generate.py"
        assert fresh.read_bytes() == committed.read_bytes(), f"{committed.name} is stale: run python proto/generate.py"


def test_the_schema_is_versioned_and_complete():
    from handgraph.v1 import handgraph_pb2 as pb

    assert pb.DESCRIPTOR.package == "handgraph.v1"
    service = pb.DESCRIPTOR.services_by_name["HandGraph"]
    shapes = {m.name: (m.client_streaming, m.server_streaming) for m in service.methods}
    assert shapes == {
        "CreateSession": (False, False),
        "GetSession": (False, False),
        "CloseSession": (False, False),
        "Stream": (True, True),
        "Append": (True, False),
        "Smooth": (True, True),
        "GetKinematics": (False, False),
        "GetServer": (False, False),
    }
    # Keypoints and poses travel packed (proto3's default for repeated scalars).
    keypoints = pb.HandKeypoints.DESCRIPTOR.fields_by_name["keypoints"]
    assert keypoints.is_packed and keypoints.type == keypoints.TYPE_FLOAT
