"""Every row of docs/service.md's status-code table, against a real server.

Each refusal must carry the documented code and its google.rpc details: a BadRequest field
violation naming the field path, a QuotaFailure naming the limit, a PreconditionFailure naming
the expected sequence number.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time

import grpc
import pytest
from google.protobuf import struct_pb2
from google.rpc import error_details_pb2
from grpc_status import rpc_status
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.types import HandSlot
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import frame_to_proto, hands_to_proto, rig_to_proto
from servers import HeldRequests, metric, scrape_until
from wire_cases import BAD_RIG_FIELDS, rig_with

LIMITS = """
[limits]
max_cameras = 6
max_hands = 2
max_sessions = 6
max_sessions_per_principal = 4
streams_per_worker = 1
queue_depth = 2
max_lag_frames = 1
max_smooth_frames = 30
"""


@pytest.fixture(scope="module")
def limited_server(tmp_path_factory):
    from servers import ServerProcess

    folder = tmp_path_factory.mktemp("limited")
    config = folder / "server.toml"
    config.write_text(LIMITS)
    server = ServerProcess(folder / "data", "--config", str(config), workers=1).start()
    yield server
    server.stop()


@pytest.fixture
def stub(limited_server):
    channel = grpc.insecure_channel(limited_server.target)
    yield pb_grpc.HandGraphStub(channel)
    # Sessions left open by a test would eat the next one's quota.
    channel.close()


@pytest.fixture
def rig(stream_sequence):
    return stream_sequence[0]


@pytest.fixture
def frames(stream_sequence):
    detections = stream_sequence[1]
    return [frame_to_proto(detections.frame(i), i) for i in range(len(detections))]


def details(error: grpc.RpcError) -> list:
    status = rpc_status.from_call(error)
    assert status is not None, f"{error.code().name} came without rich details: {error.details()}"
    found = []
    for packed in status.details:
        for kind in (error_details_pb2.BadRequest, error_details_pb2.QuotaFailure, error_details_pb2.PreconditionFailure):
            if packed.Is(kind.DESCRIPTOR):
                message = kind()
                packed.Unpack(message)
                found.append(message)
    return found


def assert_bad_field(error: grpc.RpcError, field: str) -> str:
    assert error.code() == grpc.StatusCode.INVALID_ARGUMENT, error.details()
    (bad,) = [d for d in details(error) if isinstance(d, error_details_pb2.BadRequest)]
    fields = [v.field for v in bad.field_violations]
    assert field in fields, f"expected a violation of {field!r}, got {fields}"
    return next(v.description for v in bad.field_violations if v.field == field)


def assert_quota(error: grpc.RpcError, subject: str) -> None:
    assert error.code() == grpc.StatusCode.RESOURCE_EXHAUSTED, error.details()
    (quota,) = [d for d in details(error) if isinstance(d, error_details_pb2.QuotaFailure)]
    assert [v.subject for v in quota.violations] == [subject]


def create(stub, rig, **fields) -> pb.Session:
    request = pb.CreateSessionRequest(rig=rig_to_proto(rig))
    for name, value in fields.items():
        if name == "config":
            request.config.CopyFrom(value)
        elif name == "hands":
            request.hands.extend(value)
        else:
            setattr(request, name, value)
    return stub.CreateSession(request, timeout=10)


def close(stub, session_id: str) -> None:
    stub.CloseSession(pb.CloseSessionRequest(session_id=session_id), timeout=10)


def refused(call, *args, **kwargs) -> grpc.RpcError:
    with pytest.raises(grpc.RpcError) as failure:
        result = call(*args, **kwargs)
        if hasattr(result, "__iter__") and not isinstance(result, pb.Session):
            list(result)
    return failure.value


# ---- INVALID_ARGUMENT: malformed fields -------------------------------------------------------


# Every case is a unit test of the conversion (test_convert.py); these check that a real server
# delivers the field path: one malformed field, and one finite value beyond any camera.
@pytest.mark.parametrize("camera, changes, field", [BAD_RIG_FIELDS[0], BAD_RIG_FIELDS[8]])
def test_bad_rig_fields_are_named(stub, rig, camera, changes, field):
    request = pb.CreateSessionRequest(rig=rig_with(rig, camera, **changes))
    assert_bad_field(refused(stub.CreateSession, request, timeout=10), field)


def test_duplicate_camera_names_and_a_one_camera_rig(stub, rig):
    message = rig_to_proto(rig)
    message.cameras[2].name = message.cameras[0].name
    assert_bad_field(refused(stub.CreateSession, pb.CreateSessionRequest(rig=message), timeout=10), "rig.cameras[2].name")
    single = pb.Rig(cameras=[rig_to_proto(rig).cameras[0]])
    assert_bad_field(refused(stub.CreateSession, pb.CreateSessionRequest(rig=single), timeout=10), "rig.cameras")


@pytest.mark.parametrize(
    "values, field",
    [
        ({"robust_kernel": "lorentzian"}, "config.robust_kernel"),
        ({"max_iterations": 2.5}, "config.max_iterations"),
        ({"sigma_px": -1.0}, "config.sigma_px"),
        ({"no_such_field": 1.0}, "config.no_such_field"),
    ],
)
def test_bad_config_fields_are_named(stub, rig, values, field):
    config = struct_pb2.Struct()
    config.update(values)
    description = assert_bad_field(refused(create, stub, rig, config=config), field)
    assert field.split(".")[1] in description


NUMERIC_CONFIG = {
    f.name: f.metadata["range"] for f in dataclasses.fields(EstimatorConfig) if "range" in f.metadata
}
INTEGER_CONFIG = {f.name for f in dataclasses.fields(EstimatorConfig) if str(f.type).startswith("int")}


@pytest.mark.parametrize("name", sorted(NUMERIC_CONFIG))
def test_non_finite_and_absurd_config_numbers_are_invalid_argument_never_internal(stub, rig, name):
    for value in (math.nan, math.inf, -math.inf, 1e300, 1e-300, -1e300):
        config = struct_pb2.Struct()
        config.update({name: value})
        # A few fields take 1e-300 (a confidence) or -1e300 (bone_sigma: off); the rest refuse all.
        accepted = name not in INTEGER_CONFIG and value in NUMERIC_CONFIG[name]
        if accepted:
            close(stub, create(stub, rig, config=config).session_id)
        else:
            description = assert_bad_field(refused(create, stub, rig, config=config), f"config.{name}")
            assert name in description, description


@pytest.mark.parametrize(
    "values, field",
    [
        ({"no_such_field": math.nan}, "config.no_such_field"),
        ({"bone_lengths": [[math.nan] * 20]}, "config.bone_lengths"),
        ({"bone_lengths": [[35.0] * 20]}, "config.bone_lengths"),  # millimetres
        ({"max_iterations": 1e18}, "config.max_iterations"),
    ],
)
def test_config_values_that_broke_the_server_are_named(stub, rig, values, field):
    config = struct_pb2.Struct()
    config.update(values)
    assert_bad_field(refused(create, stub, rig, config=config), field)


def test_bad_hands_and_session_ids(stub, rig):
    assert_bad_field(refused(create, stub, rig, hands=[pb.HandSlot(side="middle")]), "hands[0].side")
    assert_bad_field(refused(create, stub, rig, hands=hands_to_proto([HandSlot("left"), HandSlot("left")])), "hands")
    assert_bad_field(refused(create, stub, rig, session_id="bad id!"), "session_id")
    assert_bad_field(refused(stub.GetSession, pb.GetSessionRequest(session_id=""), timeout=10), "session_id")


def _stream(stub, session_id, *frames, first=None):
    first = first or pb.StreamRequest(open=pb.StreamOpen(session_id=session_id))
    return stub.Stream(iter([first] + [pb.StreamRequest(frame=f) for f in frames]), timeout=20)


def _broken(frame: pb.Frame, edit) -> pb.Frame:
    copy = pb.Frame()
    copy.CopyFrom(frame)
    edit(copy)
    return copy


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda f: setattr(f.views[0], "camera", 9), "frame.views[0].camera"),
        (lambda f: f.views[0].hands[0].keypoints.pop(), "frame.views[0].hands[0].keypoints"),
        (lambda f: f.views[1].hands[0].confidence.__setitem__(3, 1.5), "frame.views[1].hands[0].confidence[3]"),
        (lambda f: f.views[0].hands[0].confidence.__setitem__(0, float("nan")), "frame.views[0].hands[0].confidence[0]"),
        (lambda f: f.views[0].hands[0].keypoints.__setitem__(4, float("inf")), "frame.views[0].hands[0].keypoints[4]"),
        (lambda f: setattr(f.views[0].hands[0], "hand", 7), "frame.views[0].hands[0].hand"),
        (lambda f: f.views[0].hands[0].keypoints.__setitem__(6, 1e9), "frame.views[0].hands[0].keypoints[6]"),
        (lambda f: setattr(f, "time", float("nan")), "frame.time"),
        (lambda f: f.views.append(f.views[0]), "frame.views[{last}].camera"),
    ],
)
def test_bad_frame_fields_are_named_and_earlier_frames_are_kept(stub, rig, frames, edit, field):
    session = create(stub, rig)
    try:
        bad = _broken(frames[2], edit)
        field = field.format(last=len(bad.views) - 1)
        responses = []
        with pytest.raises(grpc.RpcError) as failure:
            for response in _stream(stub, session.session_id, frames[0], frames[1], bad):
                responses.append(response)
        assert_bad_field(failure.value, field)
        # The frames accepted before the bad one are journaled and acknowledged, not lost.
        assert [r.ack.committed_sequence for r in responses if r.WhichOneof("kind") == "ack"] == [0, 1]
        assert stub.GetSession(pb.GetSessionRequest(session_id=session.session_id), timeout=10).committed_sequence == 1
    finally:
        close(stub, session.session_id)


def test_time_must_increase(stub, rig, frames):
    session = create(stub, rig)
    try:
        late = _broken(frames[1], lambda f: setattr(f, "time", frames[0].time))
        assert_bad_field(refused(_stream, stub, session.session_id, frames[0], late), "frame.time")
    finally:
        close(stub, session.session_id)


def test_first_request_must_open_and_smooth_must_start_with_a_header(stub, rig, frames):
    assert_bad_field(refused(_stream, stub, "x", first=pb.StreamRequest(frame=frames[0])), "open")
    chunk = pb.SmoothRequest(chunk=pb.FrameChunk(frames=frames[:2]))
    assert_bad_field(refused(stub.Smooth, iter([chunk]), timeout=10), "header")
    session = create(stub, rig)
    try:
        header = pb.SmoothRequest(header=pb.SmoothHeader(session_id=session.session_id, method="magic"))
        assert_bad_field(refused(stub.Smooth, iter([header]), timeout=10), "header.method")
        empty = pb.SmoothRequest(header=pb.SmoothHeader(session_id=session.session_id))
        assert_bad_field(refused(stub.Smooth, iter([empty]), timeout=10), "chunk")
    finally:
        close(stub, session.session_id)


def test_unparseable_bytes_are_invalid_argument_not_internal(limited_server):
    with grpc.insecure_channel(limited_server.target) as channel:
        raw = channel.unary_unary("/handgraph.v1.HandGraph/GetSession", request_serializer=None, response_deserializer=None)
        error = refused(raw, b"\xff\xff\xff\xff", timeout=10)
    assert_bad_field(error, "request")


# ---- error details a default client can read ----------------------------------------------------


def _listed(error: grpc.RpcError) -> list:
    """The field violations of a refusal that a default client (16 KiB of metadata) received."""
    assert error.code() == grpc.StatusCode.INVALID_ARGUMENT, (error.code(), error.details())
    (bad,) = [d for d in details(error) if isinstance(d, error_details_pb2.BadRequest)]
    status_bytes = len(error.details().encode()) + sum(len(v) for k, v in error.trailing_metadata() if k == "grpc-status-details-bin")
    assert status_bytes < 8 * 1024, status_bytes
    return list(bad.field_violations)


def test_a_frame_with_1000_duplicated_views_is_refused_readably(stub, rig, frames):
    session = create(stub, rig)
    try:
        flood = _broken(frames[1], lambda f: f.views.extend([f.views[0]] * 1000))
        violations = _listed(refused(_stream, stub, session.session_id, frames[0], flood))
        first = len(frames[1].views)  # the copies' indices
        assert [v.field for v in violations[:20]] == [f"frame.views[{first + i}].camera" for i in range(20)]
        assert len(violations) == 21 and "980 more" in violations[20].description
    finally:
        close(stub, session.session_id)


def test_a_rig_with_1000_bad_cameras_is_refused_readably(server_factory, tmp_path, rig):
    # max_cameras is checked before the cameras themselves: a rig over it is RESOURCE_EXHAUSTED.
    config = tmp_path / "server.toml"
    config.write_text("[limits]\nmax_cameras = 1000\n")
    server = server_factory("--config", str(config), workers=1)
    message = rig_to_proto(rig)
    template = message.cameras[0]
    del message.cameras[:]
    for i in range(1000):
        camera = message.cameras.add()
        camera.CopyFrom(template)
        camera.name = f"camera {i} with a name long enough to make its violation long " * 2
        camera.matrix[1] = 1e12  # skew
    with grpc.insecure_channel(server.target) as channel:
        error = refused(pb_grpc.HandGraphStub(channel).CreateSession, pb.CreateSessionRequest(rig=message), timeout=30)
    violations = _listed(error)
    assert violations[0].field == "rig.cameras[0].matrix" and "skew" in violations[0].description
    assert "more violations" in violations[-1].description
    listed = len(violations) - 1
    assert listed <= 20 and f"{1000 - listed} more" in violations[-1].description


# ---- NOT_FOUND, ALREADY_EXISTS, FAILED_PRECONDITION ------------------------------------------


def test_unknown_and_closed_sessions_are_not_found(stub, rig):
    assert refused(stub.GetSession, pb.GetSessionRequest(session_id="nope"), timeout=10).code() == grpc.StatusCode.NOT_FOUND
    session = create(stub, rig)
    close(stub, session.session_id)
    for call in (
        lambda: stub.GetSession(pb.GetSessionRequest(session_id=session.session_id), timeout=10),
        lambda: stub.CloseSession(pb.CloseSessionRequest(session_id=session.session_id), timeout=10),
        lambda: list(_stream(stub, session.session_id)),
    ):
        with pytest.raises(grpc.RpcError) as failure:
            call()
        assert failure.value.code() == grpc.StatusCode.NOT_FOUND


def test_a_taken_session_id_already_exists(stub, rig):
    session = create(stub, rig, session_id="taken-1")
    try:
        assert refused(create, stub, rig, session_id="taken-1").code() == grpc.StatusCode.ALREADY_EXISTS
    finally:
        close(stub, session.session_id)


def test_a_gap_is_failed_precondition_naming_the_expected_number(stub, rig, frames):
    session = create(stub, rig)
    try:
        error = refused(_stream, stub, session.session_id, frames[0], frames[3])
        assert error.code() == grpc.StatusCode.FAILED_PRECONDITION
        (precondition,) = [d for d in details(error) if isinstance(d, error_details_pb2.PreconditionFailure)]
        violation = precondition.violations[0]
        assert (violation.type, violation.subject) == ("SEQUENCE_GAP", "frame.sequence")
        assert "expected sequence number 1, got 3" in violation.description
    finally:
        close(stub, session.session_id)


# ---- RESOURCE_EXHAUSTED: every limit ------------------------------------------------------


def test_cameras_and_hands_over_their_limits(stub, rig):
    many = rig_to_proto(rig)
    for i in range(3):  # 4 + 3 = 7 cameras > 6
        extra = many.cameras.add()
        extra.CopyFrom(many.cameras[i])
        extra.name = f"extra{i}"
    assert_quota(refused(stub.CreateSession, pb.CreateSessionRequest(rig=many), timeout=10), "cameras_per_rig")
    hands = hands_to_proto([HandSlot("left"), HandSlot("right"), HandSlot("left", 1)])
    assert_quota(refused(create, stub, rig, hands=hands), "hands_per_session")


def test_sessions_per_principal_and_in_total(stub, rig):
    opened = [create(stub, rig).session_id for _ in range(4)]
    try:
        assert_quota(refused(create, stub, rig), "sessions_per_principal")
    finally:
        for session_id in opened:
            close(stub, session_id)
    # Closing frees the quota at once.
    close(stub, create(stub, rig).session_id)


def test_live_streams_beyond_capacity_are_refused_not_queued(stub, rig, frames):
    # One worker, streams_per_worker = 1: the second live stream is over capacity.
    first, second = create(stub, rig), create(stub, rig)
    try:
        # The first stream stays open (holding the only slot) until the test ends it.
        with HeldRequests(pb.StreamRequest(open=pb.StreamOpen(session_id=first.session_id)), pb.StreamRequest(frame=frames[0])) as requests:
            held = iter(stub.Stream(iter(requests), timeout=30))
            assert next(held).WhichOneof("kind") == "opened"
            # Refused while the first stream still holds the slot: a server that queued the
            # second stream instead would answer only after the first ended (never, here), so
            # the call would end in DEADLINE_EXCEEDED, not in the quota error. No wall-clock
            # bound: how fast the refusal comes is the machine's load, not the property.
            error = refused(_stream, stub, second.session_id, frames[0])
            assert_quota(error, "streams")
            requests.end()
            list(held)  # the first stream ends normally
    finally:
        close(stub, first.session_id)
        close(stub, second.session_id)


def test_an_overflowing_stream_queue_is_refused_without_losing_accepted_frames(stub, rig, frames):
    session = create(stub, rig)
    try:
        responses = []
        with pytest.raises(grpc.RpcError) as failure:
            # 40 frames at once into a queue of 2: the reader outruns the estimator.
            for response in _stream(stub, session.session_id, *frames[:40]):
                responses.append(response)
        assert_quota(failure.value, "stream_queue")
        acks = [r.ack.committed_sequence for r in responses if r.WhichOneof("kind") == "ack"]
        committed = stub.GetSession(pb.GetSessionRequest(session_id=session.session_id), timeout=10).committed_sequence
        assert acks == list(range(len(acks))) and committed == acks[-1] and 0 < len(acks) < 40
    finally:
        close(stub, session.session_id)


def test_smooth_uploads_over_the_frame_limit(stub, rig, frames):
    session = create(stub, rig)
    try:
        requests = [pb.SmoothRequest(header=pb.SmoothHeader(session_id=session.session_id))]
        requests += [pb.SmoothRequest(chunk=pb.FrameChunk(frames=frames[i : i + 10])) for i in range(0, 40, 10)]
        assert_quota(refused(stub.Smooth, iter(requests), timeout=20), "smooth_frames")
    finally:
        close(stub, session.session_id)


# ---- DEADLINE_EXCEEDED and expiry -------------------------------------------------------------


def test_deadlines_are_honoured_and_the_solve_is_given_up(server_factory, long_sequence):
    rig, detections = long_sequence
    frames = [frame_to_proto(detections.frame(i), i) for i in range(len(detections))]
    server = server_factory("--metrics-port", "0", name="deadline", workers=1)
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        session = create(stub, rig)

        def upload(method: str) -> list:
            requests = [pb.SmoothRequest(header=pb.SmoothHeader(session_id=session.session_id, method=method))]
            return requests + [pb.SmoothRequest(chunk=pb.FrameChunk(frames=frames[i : i + 100])) for i in range(0, len(frames), 100)]

        # The deadline runs from the call's start, but the solve starts only once the whole upload
        # is in: a fixed 1 s deadline passed during the upload on a loaded machine, and then no
        # solve was there to give up. So the deadline is sized by this machine's time for the
        # same upload with a fast solve (DLT, some 250 times faster than the reference method),
        # timed on the second such call: the worker's first solve also pays for its imports.
        for _ in range(2):
            started = time.perf_counter()
            assert list(stub.Smooth(iter(upload("dlt")), timeout=60))[-1].WhichOneof("kind") == "summary"
        deadline = 1.0 + 4 * (time.perf_counter() - started)
        error = refused(stub.Smooth, iter(upload("reference")), timeout=deadline)
        assert error.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        # The worker stopped the solve at its next progress step, rather than finishing it for
        # nobody: the server counts it, and the (only) worker takes the next call.
        abandoned = 'handgraph_abandoned_solves_total{reason="deadline"}'
        assert metric(scrape_until(server, {abandoned: 1.0}), abandoned) == 1.0
        quick = [pb.SmoothRequest(header=pb.SmoothHeader(session_id=session.session_id, method="dlt")),
                 pb.SmoothRequest(chunk=pb.FrameChunk(frames=frames[:5]))]
        kinds = [r.WhichOneof("kind") for r in stub.Smooth(iter(quick), timeout=30)]
        assert kinds[-1] == "summary"


def test_idle_sessions_expire(server_factory, tmp_path, rig):
    config = tmp_path / "short.toml"
    config.write_text("[limits]\nidle_timeout_s = 1.0\n")
    server = server_factory("--config", str(config), name="expiry", workers=1)
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        session = create(stub, rig)
        assert session.expires_unix_s - session.created_unix_s == pytest.approx(1.0, abs=0.01)
        time.sleep(1.5)
        error = refused(stub.GetSession, pb.GetSessionRequest(session_id=session.session_id), timeout=10)
        assert error.code() == grpc.StatusCode.NOT_FOUND and "expired" in error.details()


def test_malformed_requests_leave_the_server_serving(limited_server):
    assert limited_server.health() == "SERVING"


def test_calls_beyond_the_concurrency_cap_are_refused_but_health_answers(server_factory, tmp_path, rig):
    config = tmp_path / "cap.toml"
    config.write_text("[limits]\nmax_concurrent_rpcs = 2\nmax_streams = 4\n")
    server = server_factory("--config", str(config), name="cap", workers=1)
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        sessions = [create(stub, rig) for _ in range(2)]
        holds = [HeldRequests(pb.StreamRequest(open=pb.StreamOpen(session_id=s.session_id))) for s in sessions]
        calls = [stub.Stream(iter(hold), timeout=30) for hold in holds]
        try:
            for call in calls:
                assert next(iter(call)).WhichOneof("kind") == "opened"  # both slots are taken
            assert_quota(refused(stub.GetSession, pb.GetSessionRequest(session_id=sessions[0].session_id), timeout=10), "concurrent_rpcs")
            assert server.health() == "SERVING", "health is outside the cap"
        finally:
            for hold in holds:
                hold.end()
            for call in calls:
                list(call)
        assert stub.GetSession(pb.GetSessionRequest(session_id=sessions[0].session_id), timeout=10).session_id
