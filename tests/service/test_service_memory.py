"""Memory that a server and its workers hold on to: a closed stream's estimator and a refused
call's frames are freed at once, and (slow, `pytest -m slow`) resident memory stays flat over a
long fuzz run and a long session churn on a real server (docs/service.md, "Memory")."""

from __future__ import annotations

import gc
import random
import time
import weakref

import grpc
import pytest
from fuzzing import DOCUMENTED, fuzz
from handgraph.estimators.config import EstimatorConfig
from handgraph.service.memory import CHECK_EVERY_S, GROWTH_MIB, drop_tracebacks, release_freed_memory
from handgraph.service.workers import WorkerState
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import frame_to_proto, hands_to_proto, rig_to_proto

FUZZ_CALLS, FIRST_CALLS = 20_000, 1_000
CHURN_SESSIONS, CHURN_WARMUP, CHURN_FRAMES = 300, 50, 10


def test_a_closed_stream_frees_its_estimator_at_once(stream_sequence):
    """No reference cycle holds a smoother: its iSAM2s (C++ memory the garbage collector does
    not count) go when the worker drops it, not at some later full collection."""
    rig, detections = stream_sequence
    state = WorkerState(lambda done: None)
    key = ("alice", "s")
    state.open_stream(key, rig, EstimatorConfig(), detections.hands)
    state.add_frames(key, [(i, detections.frame(i)) for i in range(12)], revision_every=10, want_results=True)
    smoother = weakref.ref(state.streams[key].smoother)
    builder = weakref.ref(state.streams[key].smoother.builder)
    gc.disable()
    try:
        assert state.close_stream(key)
        assert smoother() is None and builder() is None
    finally:
        gc.enable()


def test_dropped_tracebacks_free_the_frames_they_held():
    class Held:
        pass

    def refuse(held):
        try:
            raise KeyError("inner")
        except KeyError:
            raise ValueError("outer") from None

    held = Held()
    alive = weakref.ref(held)
    try:
        refuse(held)
    except ValueError as caught:
        error = caught
    del held
    assert alive() is not None  # the traceback's frame holds it
    drop_tracebacks(error)
    assert error.__traceback__ is None and error.__context__.__traceback__ is None
    assert alive() is None
    assert release_freed_memory() in (True, False)  # a no-op returning False off glibc


def _at_rest(server) -> tuple[float, float]:
    """(server, workers) resident MiB once the server's next memory check has run."""
    time.sleep(2 * CHECK_EVERY_S)
    return server.resident_mib()


@pytest.mark.slow
def test_memory_after_a_long_fuzz_run(fuzz_server, stream_sequence):
    """20,000 fuzzed calls (the mutations of test_service_fuzz.py, and one upload near the 8 MiB
    limit in 50): resident memory at the end within 10% of its value after the first 1,000,
    plus GROWTH_MIB, how far the server lets its memory grow before it trims it."""
    rig, detections = stream_sequence
    rng = random.Random(20261216)
    with grpc.insecure_channel(fuzz_server.target) as channel:
        session = pb_grpc.HandGraphStub(channel).CreateSession(pb.CreateSessionRequest(rig=rig_to_proto(rig)), timeout=10)
        started = fuzz_server.resident_mib()
        codes = fuzz(channel, rig, detections, session.session_id, rng, FIRST_CALLS)
        first = _at_rest(fuzz_server)
        codes += fuzz(channel, rig, detections, session.session_id, rng, FUZZ_CALLS - FIRST_CALLS)
        end = _at_rest(fuzz_server)
    print(f"\nresident MiB (server, workers): at start {started}, after {FIRST_CALLS} calls {first}, after {FUZZ_CALLS} {end}")
    print("status codes:", {code.name: n for code, n in codes.items()})
    # Only documented codes: never INTERNAL or UNKNOWN, over every call.
    assert set(codes) <= DOCUMENTED and sum(codes.values()) == FUZZ_CALLS, codes
    assert fuzz_server.health() == "SERVING"
    for name, before, after in zip(("server", "workers"), first, end):
        assert after <= 1.10 * before + GROWTH_MIB, f"{name}: {before:.1f} MiB after {FIRST_CALLS} calls, {after:.1f} MiB after {FUZZ_CALLS}"


@pytest.mark.slow
def test_session_churn_leaves_worker_memory_flat(fuzz_server, stream_sequence):
    """Sessions created, streamed and closed one after another: after a warm-up, the workers'
    resident memory does not grow with the number of sessions."""
    rig, detections = stream_sequence
    create = pb.CreateSessionRequest(rig=rig_to_proto(rig), hands=hands_to_proto(detections.hands))
    frames = [pb.StreamRequest(frame=frame_to_proto(detections.frame(i), i)) for i in range(CHURN_FRAMES)]
    readings = {}
    with grpc.insecure_channel(fuzz_server.target) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        for n in range(1, CHURN_SESSIONS + 1):
            session = stub.CreateSession(create, timeout=10)
            opened = [pb.StreamRequest(open=pb.StreamOpen(session_id=session.session_id))]
            acks = [r for r in stub.Stream(iter(opened + frames), timeout=60) if r.WhichOneof("kind") == "ack"]
            assert acks[-1].ack.committed_sequence == CHURN_FRAMES - 1
            stub.CloseSession(pb.CloseSessionRequest(session_id=session.session_id), timeout=10)
            if n in (CHURN_WARMUP, CHURN_SESSIONS):
                readings[n] = _at_rest(fuzz_server)
    print(f"\nresident MiB (server, workers) after {CHURN_WARMUP} sessions {readings[CHURN_WARMUP]}, after {CHURN_SESSIONS} {readings[CHURN_SESSIONS]}")
    warm, end = readings[CHURN_WARMUP][1], readings[CHURN_SESSIONS][1]
    # 5% and 4 MiB: what the estimators' own small caches and Python's free lists may still take.
    assert end <= 1.05 * warm + 4.0, f"workers: {warm:.1f} MiB after {CHURN_WARMUP} sessions, {end:.1f} MiB after {CHURN_SESSIONS}"
