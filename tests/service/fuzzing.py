"""Malformed requests for the fuzz tests (a plain module, like servers.py): the status codes a
fuzzed call may end with, byte-level mutations of good requests and the requests they start
from, and messages near the server's 8 MiB limit."""

from __future__ import annotations

import random
from collections import Counter

import grpc
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import frame_to_proto, rig_to_proto

DOCUMENTED = {
    grpc.StatusCode.OK,
    grpc.StatusCode.INVALID_ARGUMENT,
    grpc.StatusCode.NOT_FOUND,
    grpc.StatusCode.ALREADY_EXISTS,
    grpc.StatusCode.FAILED_PRECONDITION,
    grpc.StatusCode.RESOURCE_EXHAUSTED,
}
CREATE_SESSION = "/handgraph.v1.HandGraph/CreateSession"
CLOSE_SESSION = "/handgraph.v1.HandGraph/CloseSession"
SMOOTH = "/handgraph.v1.HandGraph/Smooth"
MAX_MESSAGE_BYTES = 8 * 1024 * 1024  # the server's limit (service/server.py)


def outcome(call) -> grpc.StatusCode:
    """The status ``call()`` ends with, its response stream (if any) read to the end."""
    try:
        result = call()
        if hasattr(result, "__iter__") and not hasattr(result, "DESCRIPTOR"):
            list(result)
        return grpc.StatusCode.OK
    except grpc.RpcError as error:
        return error.code()


def mutations(seed: bytes, rng: random.Random, count: int) -> list[bytes]:
    """``count`` mutants of ``seed``: flipped bits, a truncation, inserted random bytes, a
    duplicated slice, or pure noise."""
    out = []
    for _ in range(count):
        data = bytearray(seed)
        kind = rng.randrange(5)
        if kind == 0 and data:  # flip bits
            for _ in range(rng.randint(1, 8)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        elif kind == 1:  # truncate
            data = data[: rng.randrange(len(data) + 1)]
        elif kind == 2:  # insert random bytes
            at = rng.randrange(len(data) + 1)
            data[at:at] = rng.randbytes(rng.randint(1, 16))
        elif kind == 3 and data:  # duplicate a slice
            a = rng.randrange(len(data))
            b = min(len(data), a + rng.randint(1, 32))
            data[b:b] = data[a:b]
        else:  # pure noise
            data = bytearray(rng.randbytes(rng.randint(0, 64)))
        out.append(bytes(data))
    return out


def seed_requests(rig, detections, session_id: str) -> dict[str, list[bytes]]:
    """Good requests of each method, serialized, for an open session: one for a unary call; the
    first and a later one for a streaming call."""
    frame = frame_to_proto(detections.frame(0), 0)
    return {
        CREATE_SESSION: [pb.CreateSessionRequest(rig=rig_to_proto(rig)).SerializeToString()],
        "/handgraph.v1.HandGraph/GetSession": [pb.GetSessionRequest(session_id=session_id).SerializeToString()],
        "/handgraph.v1.HandGraph/GetKinematics": [pb.GetKinematicsRequest(session_id=session_id, window_s=1.0).SerializeToString()],
        "/handgraph.v1.HandGraph/Stream": [
            pb.StreamRequest(open=pb.StreamOpen(session_id=session_id)).SerializeToString(),
            pb.StreamRequest(frame=frame).SerializeToString(),
        ],
        SMOOTH: [
            pb.SmoothRequest(header=pb.SmoothHeader(session_id=session_id)).SerializeToString(),
            pb.SmoothRequest(chunk=pb.FrameChunk(frames=[frame])).SerializeToString(),
        ],
    }


def mutated_call(channel: grpc.Channel, method: str, messages: list[bytes], rng: random.Random):
    """Call ``method`` with ``messages``, one of them mutated: (status, the mutant, the response
    bytes of a unary call that succeeded, else None)."""
    which = rng.randrange(len(messages))
    mutated = list(messages)
    mutated[which] = mutations(messages[which], rng, 1)[0]
    responses = []
    if len(messages) > 1:
        call = channel.stream_stream(method, request_serializer=None, response_deserializer=None)
        code = outcome(lambda: call(iter(mutated), timeout=20))
    else:
        call = channel.unary_unary(method, request_serializer=None, response_deserializer=None)
        code = outcome(lambda: responses.append(call(mutated[0], timeout=20)))
    return code, mutated[which], responses[0] if responses else None


def oversized_upload(detections, session_id: str, rng: random.Random) -> list[bytes]:
    """A smooth call whose chunk is one frame repeated up to just past the 8 MiB limit, or as
    much random noise: the server reads (or refuses) the whole message, then refuses it (the
    repeated frames do not advance in time), so nothing is solved."""
    size = rng.randint(MAX_MESSAGE_BYTES // 8, MAX_MESSAGE_BYTES + 1024)
    header = pb.SmoothRequest(header=pb.SmoothHeader(session_id=session_id)).SerializeToString()
    if rng.random() < 0.3:
        return [header, rng.randbytes(size)]
    frame = frame_to_proto(detections.frame(0), 0)
    chunk = pb.SmoothRequest(chunk=pb.FrameChunk(frames=[frame] * (size // (frame.ByteSize() + 3))))
    return [header, chunk.SerializeToString()]


def fuzz(channel: grpc.Channel, rig, detections, session_id: str, rng: random.Random, calls: int, oversized_every: int = 50) -> Counter:
    """``calls`` fuzzed calls, the methods in turn, every ``oversized_every``-th an oversized
    upload; a session that a mutated create opened is closed again. Returns the count of each
    status code."""
    seeds = seed_requests(rig, detections, session_id)
    methods = list(seeds)
    codes: Counter = Counter()
    for i in range(calls):
        if oversized_every and i % oversized_every == oversized_every - 1:
            call = channel.stream_stream(SMOOTH, request_serializer=None, response_deserializer=None)
            requests = oversized_upload(detections, session_id, rng)
            codes[outcome(lambda: call(iter(requests), timeout=60))] += 1
            continue
        method = methods[i % len(methods)]
        code, _, response = mutated_call(channel, method, seeds[method], rng)
        codes[code] += 1
        if method == CREATE_SESSION and response is not None:
            close = pb.CloseSessionRequest(session_id=pb.Session.FromString(response).session_id)
            channel.unary_unary(CLOSE_SESSION)(close.SerializeToString(), timeout=20)
    return codes
