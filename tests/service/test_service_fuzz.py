"""Malformed input, generated (hypothesis) and mutated at the byte level (no stubs): the server
answers only documented status codes, never UNKNOWN or INTERNAL, and stays healthy."""

from __future__ import annotations

import dataclasses
import math
import random

import grpc
import pytest
from google.protobuf import struct_pb2
from handgraph.estimators.config import EstimatorConfig
from fuzzing import DOCUMENTED, mutated_call, outcome, seed_requests
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import frame_to_proto, rig_to_proto
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

FUZZ_SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

floats = st.floats(allow_nan=True, allow_infinity=True, width=32) | st.sampled_from([0.0, -1.0, 1e30, 1.0, 0.5])
small_lists = st.lists(floats, max_size=12)


@pytest.fixture(scope="module")
def stub(fuzz_server):
    with grpc.insecure_channel(fuzz_server.target) as channel:
        yield pb_grpc.HandGraphStub(channel)


@pytest.fixture(scope="module")
def good_session(stub, stream_sequence):
    rig, _ = stream_sequence
    return stub.CreateSession(pb.CreateSessionRequest(rig=rig_to_proto(rig)), timeout=10)


cameras = st.builds(
    lambda name, w, h, K, d, R, t: pb.Camera(name=name, width=w, height=h, matrix=K, distortion=d, rotation=R, translation=t),
    st.text(max_size=8),
    st.integers(0, 200_000),
    st.integers(0, 200_000),
    small_lists,
    small_lists,
    small_lists,
    small_lists,
)
# Numbers that passed the old checks and broke the solver, or the server's JSON conversion.
absurd = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, 1e12, -1e12, 1e18, 0.0])
config_values = st.dictionaries(
    st.sampled_from([f.name for f in dataclasses.fields(EstimatorConfig)] + ["nonsense"]),
    st.none() | st.booleans() | st.floats() | absurd | st.text(max_size=5) | st.lists(st.floats(), max_size=3),
    max_size=3,
)


@FUZZ_SETTINGS
@given(
    session_id=st.text(max_size=70),
    rig=st.lists(cameras, max_size=5),
    config=config_values,
    sides=st.lists(st.text(max_size=6) | st.sampled_from(["left", "right"]), max_size=5),
)
def test_generated_session_requests(stub, session_id, rig, config, sides):
    struct = struct_pb2.Struct()
    struct.update(config)
    request = pb.CreateSessionRequest(
        session_id=session_id, rig=pb.Rig(cameras=rig), config=struct, hands=[pb.HandSlot(side=s) for s in sides]
    )
    code = outcome(lambda: stub.CreateSession(request, timeout=10))
    assert code in DOCUMENTED, code
    if code == grpc.StatusCode.OK:
        stub.CloseSession(pb.CloseSessionRequest(session_id=session_id), timeout=10) if session_id else None


@FUZZ_SETTINGS
@given(
    target=st.sampled_from(["matrix", "rotation", "translation", "config"]),
    camera=st.integers(0, 3),
    index=st.integers(0, 8),
    value=absurd,
    key=st.sampled_from([f.name for f in dataclasses.fields(EstimatorConfig) if "range" in f.metadata]),
)
def test_absurd_numbers_in_a_good_request_never_reach_the_solver(stub, stream_sequence, target, camera, index, value, key):
    """One number of a good rig or config made absurd: refused at the door, or solved."""
    rig, detections = stream_sequence
    message, struct = rig_to_proto(rig), struct_pb2.Struct()
    if target == "config":
        struct.update({key: value})
    else:
        numbers = getattr(message.cameras[camera], target)
        numbers[index % len(numbers)] = value
    session = []
    code = outcome(lambda: session.append(stub.CreateSession(pb.CreateSessionRequest(rig=message, config=struct), timeout=10)))
    assert code in DOCUMENTED, code
    if session:
        frames = [frame_to_proto(detections.frame(i), i) for i in range(8)]
        chunks = [pb.SmoothRequest(header=pb.SmoothHeader(session_id=session[0].session_id)), pb.SmoothRequest(chunk=pb.FrameChunk(frames=frames))]
        code = outcome(lambda: stub.Smooth(iter(chunks), timeout=60))
        stub.CloseSession(pb.CloseSessionRequest(session_id=session[0].session_id), timeout=10)
        assert code in DOCUMENTED, code


hand_keypoints = st.builds(
    lambda hand, uv, conf: pb.HandKeypoints(hand=hand, keypoints=uv, confidence=conf),
    st.integers(0, 5),
    st.lists(floats, min_size=40, max_size=44),
    st.lists(floats, min_size=19, max_size=23),
)
views = st.lists(st.builds(lambda c, hs: pb.CameraView(camera=c, hands=hs), st.integers(0, 6), st.lists(hand_keypoints, max_size=3)), max_size=5)


@FUZZ_SETTINGS
@given(
    frames=st.lists(
        st.builds(lambda seq, t, v: pb.Frame(sequence=seq, frame=seq, time=t, views=v), st.integers(-2, 3), floats.map(float), views),
        min_size=1,
        max_size=4,
    )
)
def test_generated_stream_frames(stub, stream_sequence, frames):
    rig, _ = stream_sequence
    session = stub.CreateSession(pb.CreateSessionRequest(rig=rig_to_proto(rig)), timeout=10)
    try:
        requests = [pb.StreamRequest(open=pb.StreamOpen(session_id=session.session_id))] + [pb.StreamRequest(frame=f) for f in frames]
        code = outcome(lambda: stub.Stream(iter(requests), timeout=20))
        assert code in DOCUMENTED, code
        chunks = [pb.SmoothRequest(header=pb.SmoothHeader(session_id=session.session_id)), pb.SmoothRequest(chunk=pb.FrameChunk(frames=frames))]
        code = outcome(lambda: stub.Smooth(iter(chunks), timeout=20))
        assert code in DOCUMENTED, code
    finally:
        stub.CloseSession(pb.CloseSessionRequest(session_id=session.session_id), timeout=10)


# ---- raw bytes ------------------------------------------------------------------------------


def test_raw_byte_mutation_corpus(fuzz_server, good_session, stream_sequence):
    rig, detections = stream_sequence
    seeds = seed_requests(rig, detections, good_session.session_id)
    rng = random.Random(20261214)
    seen: dict[str, set] = {}
    with grpc.insecure_channel(fuzz_server.target) as channel:
        for method, messages in seeds.items():
            for _ in range(60):
                # Mutate one message of the call, keep the others valid.
                code, mutant, _ = mutated_call(channel, method, messages, rng)
                assert code in DOCUMENTED, f"{method}: {code} for {mutant!r}"
                seen.setdefault(method, set()).add(code)
    assert fuzz_server.health() == "SERVING"
    # The corpus reached past parsing: some mutations parse and are judged on their fields.
    assert all(grpc.StatusCode.INVALID_ARGUMENT in codes for codes in seen.values()), seen
