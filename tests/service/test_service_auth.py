"""The auth matrix: server security x client credentials x the three call shapes.

Call shapes: unary (GetSession / CreateSession), client stream (Append), bidirectional stream
(Stream). A refused streaming call must fail with its code, never hang: every call here has a
deadline far above what an answer takes, and the test asserts the code, not DEADLINE_EXCEEDED.
"""

from __future__ import annotations

import grpc
import pytest
from handgraph.clients.client import Client, ServiceError, TlsFiles
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import frame_to_proto, rig_to_proto

GOOD = "good-token-0123456789abcdef"
OTHER = "other-token-0123456789abcdef"
WRONG = "wrong-token-0123456789abcdef"
CALL_TIMEOUT_S = 15.0


@pytest.fixture(scope="module")
def token_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("tokens") / "tokens.txt"
    path.write_text(f"# principal token\nsurgery-app {GOOD}\nskill-backend {OTHER}\n")
    path.chmod(0o600)
    return path


@pytest.fixture(scope="module")
def servers(tmp_path_factory, token_file, certificates):
    """Three servers: insecure + tokens, TLS + tokens, mTLS + tokens."""
    from servers import ServerProcess

    tls = ["--tls-cert", str(certificates["server_cert"]), "--tls-key", str(certificates["server_key"])]
    folder = tmp_path_factory.mktemp("auth")
    started = {
        "insecure": ServerProcess(folder / "insecure", "--token-file", str(token_file), workers=1),
        "tls": ServerProcess(folder / "tls", "--token-file", str(token_file), *tls, workers=1),
        "mtls": ServerProcess(
            folder / "mtls", "--token-file", str(token_file), *tls, "--tls-client-ca", str(certificates["ca_cert"]), workers=1
        ),
    }
    for server in started.values():
        server.start()
    yield started
    for server in started.values():
        server.stop()


def _credentials(certificates, kind: str):
    read = lambda name: certificates[name].read_bytes()
    if kind == "tls":
        return grpc.ssl_channel_credentials(read("ca_cert"))
    if kind == "mtls-trusted":
        return grpc.ssl_channel_credentials(read("ca_cert"), read("client_key"), read("client_cert"))
    if kind == "mtls-untrusted":
        return grpc.ssl_channel_credentials(read("ca_cert"), read("rogue_key"), read("rogue_cert"))
    raise ValueError(kind)


def _channel(server, certificates, transport: str):
    if transport == "insecure":
        return grpc.insecure_channel(server.target)
    return grpc.secure_channel(server.target, _credentials(certificates, transport), options=[("grpc.ssl_target_name_override", "localhost")])


def _metadata(token):
    return (("authorization", f"Bearer {token}"),) if token else ()


def _call(shape: str, stub, token, session_id: str, frame):
    metadata = _metadata(token)
    if shape == "unary":
        return stub.GetSession(pb.GetSessionRequest(session_id=session_id), timeout=CALL_TIMEOUT_S, metadata=metadata)
    requests = [pb.StreamRequest(open=pb.StreamOpen(session_id=session_id)), pb.StreamRequest(frame=frame)]
    if shape == "client_stream":
        return stub.Append(iter(requests), timeout=CALL_TIMEOUT_S, metadata=metadata)
    return list(stub.Stream(iter(requests), timeout=CALL_TIMEOUT_S, metadata=metadata))


# (server, client transport, token) -> the code every call shape gets
MATRIX = [
    ("insecure", "insecure", None, grpc.StatusCode.UNAUTHENTICATED),
    ("insecure", "insecure", WRONG, grpc.StatusCode.UNAUTHENTICATED),
    ("insecure", "insecure", GOOD, grpc.StatusCode.OK),
    ("tls", "insecure", GOOD, grpc.StatusCode.UNAVAILABLE),  # a plaintext client cannot talk to TLS
    ("tls", "tls", None, grpc.StatusCode.UNAUTHENTICATED),
    ("tls", "tls", WRONG, grpc.StatusCode.UNAUTHENTICATED),
    ("tls", "tls", GOOD, grpc.StatusCode.OK),
    ("mtls", "tls", GOOD, grpc.StatusCode.UNAVAILABLE),  # no client certificate: no handshake
    ("mtls", "mtls-untrusted", GOOD, grpc.StatusCode.UNAVAILABLE),
    ("mtls", "mtls-trusted", None, grpc.StatusCode.UNAUTHENTICATED),
    ("mtls", "mtls-trusted", GOOD, grpc.StatusCode.OK),
]


@pytest.fixture(scope="module")
def sessions(servers, certificates, stream_sequence):
    """A session per server, created by the good token's principal over a good channel."""
    rig, _ = stream_sequence
    made = {}
    for name, transport in (("insecure", "insecure"), ("tls", "tls"), ("mtls", "mtls-trusted")):
        with _channel(servers[name], certificates, transport) as channel:
            stub = pb_grpc.HandGraphStub(channel)
            made[name] = stub.CreateSession(pb.CreateSessionRequest(rig=rig_to_proto(rig)), timeout=CALL_TIMEOUT_S, metadata=_metadata(GOOD))
    return made


@pytest.mark.parametrize("shape", ["unary", "client_stream", "bidi_stream"])
@pytest.mark.parametrize("server_kind, transport, token, expected", MATRIX, ids=[f"{s}-{t}-{'good' if k == GOOD else 'wrong' if k == WRONG else 'none'}" for s, t, k, _ in MATRIX])
def test_auth_matrix(servers, sessions, certificates, stream_sequence, shape, server_kind, transport, token, expected):
    server = servers[server_kind]
    session = sessions[server_kind]
    # Each call carries the next frame, so the successful ones keep the session consistent.
    committed = _committed(servers, certificates, server_kind, session.session_id)
    frame = frame_to_proto(stream_sequence[1].frame(committed + 1), committed + 1)
    with _channel(server, certificates, transport) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        if expected == grpc.StatusCode.OK:
            _call(shape, stub, token, session.session_id, frame)
        else:
            with pytest.raises(grpc.RpcError) as failure:
                _call(shape, stub, token, session.session_id, frame)
            assert failure.value.code() == expected, failure.value.details()
            if expected == grpc.StatusCode.UNAUTHENTICATED:
                assert GOOD not in failure.value.details() and (token is None or token not in failure.value.details())


def _committed(servers, certificates, server_kind, session_id):
    transport = {"insecure": "insecure", "tls": "tls", "mtls": "mtls-trusted"}[server_kind]
    with _channel(servers[server_kind], certificates, transport) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        return stub.GetSession(pb.GetSessionRequest(session_id=session_id), timeout=CALL_TIMEOUT_S, metadata=_metadata(GOOD)).committed_sequence


def test_health_needs_no_token(servers, certificates):
    assert servers["insecure"].health() == "SERVING"
    assert servers["tls"].health(credentials=_credentials(certificates, "tls")) == "SERVING"
    with _channel(servers["tls"], certificates, "tls") as channel:
        from grpc_health.v1 import health_pb2, health_pb2_grpc

        response = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service="handgraph.v1.HandGraph"), timeout=5)
        assert response.status == health_pb2.HealthCheckResponse.SERVING


def test_another_principals_session_is_not_found(servers, sessions):
    with grpc.insecure_channel(servers["insecure"].target) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        session_id = sessions["insecure"].session_id
        with pytest.raises(grpc.RpcError) as failure:
            stub.GetSession(pb.GetSessionRequest(session_id=session_id), timeout=CALL_TIMEOUT_S, metadata=_metadata(OTHER))
        assert failure.value.code() == grpc.StatusCode.NOT_FOUND
        # The same id is free in the other principal's namespace.
        rig_session = stub.GetSession(pb.GetSessionRequest(session_id=session_id), timeout=CALL_TIMEOUT_S, metadata=_metadata(GOOD))
        assert rig_session.session_id == session_id


def test_client_library_over_mtls_with_a_token(servers, certificates, stream_sequence):
    rig, detections = stream_sequence
    tls = TlsFiles(ca=str(certificates["ca_cert"]), cert=str(certificates["client_cert"]), key=str(certificates["client_key"]), server_name="localhost")
    with Client(servers["mtls"].target, token=GOOD, tls=tls) as client:
        assert client.health() == "SERVING"
        with client.session(rig, hands=detections.hands) as session:
            assert len(list(session.stream(detections.slice(0, 5)))) == 5
    with Client(servers["mtls"].target, token=WRONG, tls=tls) as client:
        with pytest.raises(ServiceError) as failure:
            client.create_session(rig)
        assert failure.value.code == grpc.StatusCode.UNAUTHENTICATED


def test_tokens_never_reach_the_log(servers):
    for server in servers.values():
        text = server.log_path.read_text()
        assert text, "the server logs"
        for token in (GOOD, OTHER, WRONG):
            assert token not in text


def test_get_server_needs_a_token_and_a_refused_router_says_so(servers):
    """GetServer (a replica's name and load) is a HandGraph call like the others: without the
    right token it is refused, and ReplicaRouter reports the refusal instead of taking the
    replica for one that is down."""
    from handgraph.clients.replicas import ReplicaError, ReplicaRouter

    target = servers["insecure"].target
    with Client(target, token=GOOD) as client:
        assert client.server_info().replica == ""  # run alone: no replica name
    with pytest.raises(ServiceError) as refused:
        ReplicaRouter([target], token=WRONG)
    assert refused.value.code == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(ReplicaError, match="has no replica name"):
        ReplicaRouter([target], token=GOOD)
