"""Crashes and shutdowns of a real server process: kill -9 loses no acknowledged frame, and
SIGTERM drains (health NOT_SERVING, then a clean exit within the grace period)."""

from __future__ import annotations

import dataclasses
import os
import signal
import sqlite3
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
from handgraph.clients.client import Client, ServiceError
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.methods import estimate
from handgraph.estimators.simulation import simulate
from handgraph.service.sessions import RECENT_RESULTS, REPLAY_BATCH
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import frame_to_proto, poses_from_proto, rig_from_proto, rig_to_proto
from servers import HeldRequests, float32_detections, metric, scrape, scrape_until

WIRE_TOLERANCE_M = 1e-6


def journaled_sequences(data_dir) -> list[int]:
    """What the journal holds, read straight from the SQLite file of the dead server."""
    db = sqlite3.connect(f"file:{data_dir / 'journal.sqlite3'}?mode=ro", uri=True)
    try:
        return [row[0] for row in db.execute("SELECT sequence FROM frames ORDER BY sequence")]
    finally:
        db.close()


@pytest.mark.parametrize("kill_after", [7, 23, 41])
def test_kill_9_mid_stream_loses_no_acknowledged_frame(server_factory, stream_sequence, kill_after):
    """A stream is cut by kill -9 at a different point each trial; the server restarts on the
    same data directory and port; the client resumes by itself. Every frame acknowledged before
    the kill is in the journal, and the stream's results equal an uninterrupted in-process run."""
    rig, detections = stream_sequence
    server = server_factory(name=f"kill{kill_after}", workers=1)
    results = []
    errors = []

    with Client(server.target, reconnect_attempts=40) as client:
        session = client.create_session(rig, hands=detections.hands)

        def run():
            try:
                results.extend(session.stream(detections))
            except Exception as error:  # noqa: BLE001 - reported by the assertion below
                errors.append(error)

        streaming = threading.Thread(target=run)
        streaming.start()
        while len(results) < kill_after and streaming.is_alive():
            time.sleep(0.005)
        acked_before_kill = session.committed
        server.kill()
        journal = journaled_sequences(server.data_dir)
        assert acked_before_kill >= kill_after - 1
        assert journal[: acked_before_kill + 1] == list(range(acked_before_kill + 1)), "an acknowledged frame is missing"
        port = server.port
        server.start(port=port)  # same data directory, same address: the client reconnects
        streaming.join(120)
        assert not streaming.is_alive() and not errors, errors
        assert client.get_session(session.id).committed_sequence == len(detections) - 1
        assert session.reconnects >= 1

    assert [p.frame for p in results] == list(detections.frames), "every result exactly once, in order"
    local = estimate(rig, detections, method="incremental")
    joints = np.stack([p.joints for p in results])
    valid = np.stack([p.valid for p in results])
    # The restarted server rebuilt the estimator by replaying the journal: the same numbers.
    assert np.array_equal(valid, local.valid)
    np.testing.assert_allclose(joints[valid], local.joints[valid], atol=WIRE_TOLERANCE_M, rtol=0)


def test_sessions_survive_a_restart_with_their_estimator_state(server_factory, stream_sequence):
    rig, detections = stream_sequence
    server = server_factory(name="restart", workers=2)
    with Client(server.target) as client:
        session = client.create_session(rig, hands=detections.hands, session_id="kept-across-restarts")
        first = list(session.stream(detections.slice(0, 30)))
    server.kill()
    server.start()
    with Client(server.target) as client:
        resumed = client.resume_session("kept-across-restarts", rig)
        assert resumed.committed == 29
        rest = list(resumed.stream(detections.slice(30, 60)))
        resumed.close()
        with pytest.raises(ServiceError) as closed:
            client.get_session("kept-across-restarts")
        assert closed.value.code == grpc.StatusCode.NOT_FOUND
    local = estimate(rig, detections, method="incremental")
    joints = np.stack([p.joints for p in first + rest])
    np.testing.assert_allclose(np.nan_to_num(joints), np.nan_to_num(local.joints), atol=WIRE_TOLERANCE_M, rtol=0)
    # A closed session does not come back after the next restart.
    server.kill()
    server.start()
    with Client(server.target) as client:
        with pytest.raises(ServiceError) as gone:
            client.get_session("kept-across-restarts")
        assert gone.value.code == grpc.StatusCode.NOT_FOUND


def worker_pids(server) -> set[int]:
    """The server's worker processes (spawned children; not multiprocessing's resource tracker)."""
    pids = set()
    for children in Path(f"/proc/{server.proc.pid}/task").glob("*/children"):
        for pid in map(int, children.read_text().split()):
            try:
                if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    pids.add(pid)
            except FileNotFoundError:
                pass  # gone meanwhile
    return pids


def test_frames_the_solver_cannot_take_are_acknowledged_and_survive_kill_9(server_factory, stream_sequence):
    """The finding: frames the door lets through but GTSAM cannot take (here 1e-12 s apart, so
    the temporal factor's sigma vanishes) used to be journaled, answered INTERNAL, and then make
    every reopen after a restart fail. Now each is acknowledged with the failed hands named; after
    kill -9 the session reopens at the acknowledged number and replays to the same answers."""
    rig, detections = stream_sequence
    tight = dataclasses.replace(detections.slice(0, 20), times=np.arange(20) * 1e-12)
    server = server_factory(name="tight", workers=1)
    with Client(server.target) as client:
        session = client.create_session(rig, hands=tight.hands, session_id="tight")
        first = list(session.stream(tight.slice(0, 12)))
        assert session.committed == 11
    server.kill()
    server.start()
    with Client(server.target) as client:
        resumed = client.resume_session("tight", rig)
        assert resumed.committed == 11
        rest = list(resumed.stream(tight.slice(12, 20)))
    # Ill-posed frames amplify any difference, so the rig as the server holds it (re-orthonormalised).
    local = IncrementalSmoother(rig_from_proto(rig_to_proto(rig), len(rig)), None, tight.hands)
    expected = [local.add(frame) for frame in tight]
    assert any(p.solver_failed_hands for p in expected) and not all(p.solver_failed_hands for p in expected)
    for mine, theirs in zip(first + rest, expected, strict=True):
        assert mine.solver_failed_hands == theirs.solver_failed_hands
        assert np.array_equal(mine.valid, theirs.valid)
        np.testing.assert_allclose(mine.joints[mine.valid], theirs.joints[theirs.valid], atol=WIRE_TOLERANCE_M, rtol=0)


def test_a_refused_frame_does_not_move_committed_across_kill_9(server_factory, stream_sequence):
    """A frame whose estimate fails (here: its worker is killed, and so is the one started in
    its place, so the retry fails too) is answered INTERNAL and leaves the journal. After kill -9
    the restarted server counts only the acknowledged frames, and the client goes on from there."""
    rig, detections = stream_sequence
    server = server_factory(name="refused", workers=1)
    messages = [frame_to_proto(detections.frame(i), i) for i in range(10)]
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        stub.CreateSession(pb.CreateSessionRequest(session_id="refused", rig=rig_to_proto(rig)), timeout=10)
        opening = pb.StreamRequest(open=pb.StreamOpen(session_id="refused"))
        acked = list(stub.Stream(iter([opening, *(pb.StreamRequest(frame=m) for m in messages[:5])]), timeout=60))
        assert acked[-2].ack.committed_sequence == 4
        (stopped,) = worker_pids(server)
        os.kill(stopped, signal.SIGSTOP)  # frame 5 will wait in it
        with HeldRequests(opening, pb.StreamRequest(frame=messages[5])) as requests:
            call = stub.Stream(iter(requests), timeout=60)
            time.sleep(0.5)  # frame 5 is journaled and sent to the stopped worker
            os.kill(stopped, signal.SIGKILL)
            deadline = time.monotonic() + 30
            while not (replacements := worker_pids(server) - {stopped}) and time.monotonic() < deadline:
                time.sleep(0.002)
            for pid in replacements:
                os.kill(pid, signal.SIGKILL)  # before it has taken frame 5 again
            with pytest.raises(grpc.RpcError) as refused:
                list(call)
        assert refused.value.code() == grpc.StatusCode.INTERNAL and "incident" in refused.value.details()
        assert stub.GetSession(pb.GetSessionRequest(session_id="refused"), timeout=10).committed_sequence == 4
    server.kill()
    assert journaled_sequences(server.data_dir) == [0, 1, 2, 3, 4]
    server.start()
    with Client(server.target) as client:
        resumed = client.resume_session("refused", rig)
        assert resumed.committed == 4
        rest = list(resumed.stream(detections.slice(5, 10)))
    local = estimate(rig, detections.slice(0, 10), method="incremental")
    joints = np.stack([p.joints for p in rest])
    np.testing.assert_allclose(np.nan_to_num(joints), np.nan_to_num(local.joints[5:]), atol=WIRE_TOLERANCE_M, rtol=0)


LONG_FRAMES, STREAMED = 600, 560  # streamed before the kill; the rest after the restart


@pytest.fixture(scope="module")
def long_stream():
    seq = simulate(LONG_FRAMES, 4, noise_px=2.0, dropout=0.03, seed=14)
    rig, detections = seq.rig, float32_detections(seq.detections)
    return rig, detections, estimate(rig, detections, method="incremental")


def _killed_after_streaming(server_factory, tmp_path, rig, detections, checkpoint_every: int):
    """A server that took STREAMED frames of session "long", was killed -9 and restarted."""
    config = tmp_path / "server.toml"
    # Checkpoints by frames only: the frames after the last one are what these tests count. The
    # resume sends its 40 frames at once: a lag bound above that keeps a live stream from
    # skipping any (docs/service.md), so that every one of them is estimated and compared.
    config.write_text(
        f"[server]\ncheckpoint_every = {checkpoint_every}\ncheckpoint_every_s = 0\n[limits]\nmax_lag_frames = {LONG_FRAMES - STREAMED}\n"
    )
    server = server_factory("--metrics-port", "0", "--config", str(config), name=f"long-{checkpoint_every}", workers=1)
    with Client(server.target) as client:
        session = client.create_session(rig, hands=detections.hands, session_id="long")
        list(session.stream(detections.slice(0, STREAMED)))
    server.kill()
    server.start()
    return server


def _resume_asking_for_every_result(stub, detections) -> list:
    rest = [pb.StreamRequest(frame=frame_to_proto(detections.frame(i), i)) for i in range(STREAMED, len(detections))]
    ask_for_everything = pb.StreamRequest(open=pb.StreamOpen(session_id="long", resend_results_from=0))
    responses = list(stub.Stream(iter([ask_for_everything, *rest]), timeout=120))
    assert responses[0].opened.committed_sequence == STREAMED - 1
    return [r.result for r in responses if r.WhichOneof("kind") == "result"]


def _assert_kept_results_and_the_rest_equal(results, detections, local) -> None:
    """Exactly the last RECENT_RESULTS before the restart, then every later frame, each equal
    to the uninterrupted in-process run."""
    assert [r.sequence for r in results] == list(range(STREAMED - RECENT_RESULTS, len(detections)))
    for message in results:
        poses = poses_from_proto(message, detections.hands)
        assert np.array_equal(poses.valid, local.valid[message.sequence])
        expected = local.joints[message.sequence]
        np.testing.assert_allclose(poses.joints[poses.valid], expected[poses.valid], atol=WIRE_TOLERANCE_M, rtol=0)


def test_a_long_session_is_replayed_in_batches_and_keeps_its_last_results(server_factory, tmp_path, long_stream):
    """Without checkpoints: more frames than one replay batch and than the results kept. An
    opener that gives up while the journal is replayed does not cancel the replay: the next one
    finds it done or running, and nothing is replayed twice."""
    rig, detections, local = long_stream
    assert STREAMED > 2 * REPLAY_BATCH and STREAMED > RECENT_RESULTS
    server = _killed_after_streaming(server_factory, tmp_path, rig, detections, checkpoint_every=0)
    replayed = "handgraph_replayed_frames_total"
    with grpc.insecure_channel(server.target) as channel:
        stub = pb_grpc.HandGraphStub(channel)
        impatient = pb.StreamRequest(open=pb.StreamOpen(session_id="long"))
        with pytest.raises(grpc.RpcError) as gave_up:
            list(stub.Stream(iter([impatient]), timeout=0.2))  # ~3 s of replay to wait for
        assert gave_up.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        assert metric(scrape_until(server, {replayed: STREAMED}, timeout=60), replayed) == STREAMED
        results = _resume_asking_for_every_result(stub, detections)
    assert metric(scrape(server), replayed) == STREAMED, "replayed once, not again for the next opener"
    _assert_kept_results_and_the_rest_equal(results, detections, local)


def test_a_checkpointed_session_replays_only_the_frames_after_its_checkpoint(server_factory, tmp_path, long_stream):
    """With a checkpoint every 100 frames, the restart restores the one after frame 499 and
    replays 60 frames, not 560; the numbers are the uninterrupted run's all the same."""
    rig, detections, local = long_stream
    server = _killed_after_streaming(server_factory, tmp_path, rig, detections, checkpoint_every=100)
    with grpc.insecure_channel(server.target) as channel:
        results = _resume_asking_for_every_result(pb_grpc.HandGraphStub(channel), detections)
    text = scrape(server)
    assert metric(text, "handgraph_restored_checkpoints_total") == 1.0
    assert metric(text, "handgraph_replayed_frames_total") == STREAMED % 100
    _assert_kept_results_and_the_rest_equal(results, detections, local)


def test_sigterm_drains_then_exits_cleanly(server_factory, stream_sequence):
    rig, detections = stream_sequence
    server = server_factory(name="sigterm", workers=1)  # --grace 3 (conftest), drain 1 s default
    frames = [frame_to_proto(detections.frame(i), i) for i in range(3)]
    channel = grpc.insecure_channel(server.target)
    stub = pb_grpc.HandGraphStub(channel)
    session = stub.CreateSession(pb.CreateSessionRequest(rig=rig_to_proto(rig)), timeout=10)
    # The stream stays open (frame 1 goes out after the signal) until the test ends it.
    with HeldRequests(pb.StreamRequest(open=pb.StreamOpen(session_id=session.session_id)), pb.StreamRequest(frame=frames[0])) as requests:
        call = stub.Stream(iter(requests), timeout=30)
        responses = iter(call)
        assert [next(responses).WhichOneof("kind") for _ in range(3)] == ["opened", "ack", "result"]

        signalled = time.monotonic()
        server.proc.send_signal(15)
        status = None
        while time.monotonic() - signalled < 1.0:
            try:
                status = server.health(timeout=0.5)
            except grpc.RpcError:
                break
            if status == "NOT_SERVING":
                break
            time.sleep(0.02)
        assert status == "NOT_SERVING", "health turns NOT_SERVING as soon as the drain starts"
        requests.send(pb.StreamRequest(frame=frames[1]))  # refused: its client resumes elsewhere
        with pytest.raises(grpc.RpcError) as failure:
            list(responses)
        assert failure.value.code() == grpc.StatusCode.UNAVAILABLE
    assert server.proc.wait(10) == 0
    elapsed = time.monotonic() - signalled
    assert elapsed < 1.0 + 3.0 + 2.0, f"exit took {elapsed:.1f} s, beyond drain + grace"
    channel.close()
    # The frame acknowledged before the drain is durable.
    assert journaled_sequences(server.data_dir) == [0]
