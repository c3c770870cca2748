"""Several `handgraph serve` replicas on 127.0.0.1 (separate processes, separate journals) and
the client's ReplicaRouter over them: new sessions spread over the replicas, every later call
goes to the replica the session id names, and a replica killed mid-stream comes back on its
journal while the other serves on."""

from __future__ import annotations

import sqlite3
import threading

import grpc
import numpy as np
import pytest
from handgraph.clients.cli.main import main
from handgraph.clients.client import Client, ServiceError
from handgraph.clients.replicas import ReplicaError, ReplicaRouter, UnknownReplica, replica_of
from handgraph.estimators.io import read_poses, write_detections, write_rig_toml
from handgraph.estimators.methods import estimate
from handgraph.v1 import handgraph_pb2 as pb
from servers import ServerProcess

NAMES = ("or3-a", "or3-b")
WIRE_TOLERANCE_M = 1e-6
STREAM_TIMEOUT_S = 120.0


@pytest.fixture(scope="module")
def replicas(tmp_path_factory):
    """Two named replicas for the tests that leave them running (each test cleans up its sessions)."""
    folder = tmp_path_factory.mktemp("replicas")
    started = [ServerProcess(folder / name, "--replica-name", name, workers=1).start() for name in NAMES]
    yield started
    for server in started:
        server.stop()


def assert_equals_in_process(results, rig, detections):
    """Every frame's result exactly once, in order, equal to an uninterrupted in-process run."""
    assert [p.frame for p in results] == list(detections.frames)
    local = estimate(rig, detections, method="incremental")
    valid = np.stack([p.valid for p in results])
    assert np.array_equal(valid, local.valid) and valid.mean() > 0.8
    np.testing.assert_allclose(np.stack([p.joints for p in results])[valid], local.joints[valid], atol=WIRE_TOLERANCE_M, rtol=0)


def test_sessions_spread_over_the_replicas_and_stay_on_the_one_their_id_names(replicas, stream_sequence):
    rig, detections = stream_sequence
    a, b = replicas
    with ReplicaRouter([a.target, b.target]) as router, Client(a.target) as at_a, Client(b.target) as at_b:
        assert router.replicas == {"or3-a": a.target, "or3-b": b.target}, "each address told its own name"
        sessions = [router.create_session(rig, hands=detections.hands) for _ in range(4)]
        # The least loaded replica each time (open sessions per stream slot), ties in list order.
        assert [replica_of(s.id) for s in sessions] == ["or3-a", "or3-b", "or3-a", "or3-b"]
        for session in sessions:
            owner, other = (at_a, at_b) if replica_of(session.id) == "or3-a" else (at_b, at_a)
            assert session.client.target == owner.target, "the session's calls go to its replica"
            assert owner.get_session(session.id).session_id == session.id
            with pytest.raises(ServiceError) as refused:
                other.get_session(session.id)
            assert refused.value.code == grpc.StatusCode.NOT_FOUND
            assert f"this is replica {other.server_info().replica!r}" in refused.value.details

        # A stream, its motion metrics, then get and close by id alone: each on the session's replica.
        streamed = sessions[1]
        results = list(streamed.stream(detections))
        assert_equals_in_process(results, rig, detections)
        assert streamed.kinematics(window_s=1.0).frames == len(detections)
        assert router.get_session(streamed.id).committed_sequence == len(detections) - 1
        assert at_b.server_info().open_sessions == 2 and at_a.server_info().open_sessions == 2
        for session in sessions:
            assert router.close_session(session.id).state == pb.Session.CLOSED
        assert at_a.server_info().open_sessions == 0 and at_b.server_info().open_sessions == 0

        # A session id of a replica not in the list, or of none: a clear error, nothing sent.
        with pytest.raises(UnknownReplica, match="names replica 'or3-z', which is none of \\['or3-a', 'or3-b'\\]"):
            router.get_session("or3-z.0123")
        with pytest.raises(UnknownReplica, match="names replica ''"):
            router.resume_session("0123", rig)

        # An id chosen by the client names its replica, and is created there (a retry then
        # finds it: ALREADY_EXISTS); a replica refuses an id that names another.
        chosen = router.create_session(rig, hands=detections.hands, session_id="or3-b.theatre-7")
        assert chosen.client.target == b.target
        with pytest.raises(ServiceError) as again:
            router.create_session(rig, hands=detections.hands, session_id="or3-b.theatre-7")
        assert again.value.code == grpc.StatusCode.ALREADY_EXISTS
        with pytest.raises(ServiceError) as foreign:
            at_a.create_session(rig, hands=detections.hands, session_id="or3-b.theatre-8")
        assert foreign.value.code == grpc.StatusCode.INVALID_ARGUMENT
        assert "session_id" in foreign.value.details and "must begin with 'or3-a.'" in foreign.value.details
        chosen.close()


def test_a_replica_list_that_does_not_name_its_replicas_is_refused(replicas, shared_server):
    a, _ = replicas
    with pytest.raises(ReplicaError, match=f"{shared_server.target} has no replica name: start each replica with handgraph serve --replica-name"):
        ReplicaRouter([a.target, shared_server.target])
    with pytest.raises(ReplicaError, match="are both replica 'or3-a': each replica needs its own name"):
        ReplicaRouter([a.target, a.target.replace("127.0.0.1", "localhost")])


def test_smooth_over_replicas_from_the_command_line(replicas, stream_sequence, tmp_path, capsys):
    """`handgraph smooth --servers A,B` gives what `--server A` gives; bad lists exit 2."""
    rig, detections = stream_sequence
    a, b = replicas
    write_rig_toml(rig, tmp_path / "rig.toml")
    write_detections(detections, tmp_path / "det.jsonl")
    common = ["smooth", "--rig", str(tmp_path / "rig.toml"), "--detections", str(tmp_path / "det.jsonl"), "--method", "batch"]
    assert main(common + ["--out", str(tmp_path / "one.npz"), "--server", a.target]) == 0
    assert main(common + ["--out", str(tmp_path / "spread.npz"), "--servers", f"{a.target},{b.target}"]) == 0
    one, spread = read_poses(tmp_path / "one.npz"), read_poses(tmp_path / "spread.npz")
    assert np.array_equal(one.valid, spread.valid) and one.valid.mean() > 0.8
    np.testing.assert_array_equal(one.joints[one.valid], spread.joints[spread.valid])

    capsys.readouterr()
    with pytest.raises(SystemExit) as bad:
        main(common + ["--out", str(tmp_path / "x.npz"), "--servers", f"{a.target},host:0"])
    assert bad.value.code == 2 and "--servers" in capsys.readouterr().err
    assert main(common + ["--out", str(tmp_path / "x.npz"), "--server", a.target, "--servers", b.target]) == 2
    assert "--server and --servers exclude each other" in capsys.readouterr().err
    assert main(common + ["--out", str(tmp_path / "x.npz"), "--servers", f"{a.target},{a.target}"]) == 2
    assert "each replica needs its own name" in capsys.readouterr().err


def test_a_replica_killed_mid_stream_comes_back_on_its_journal_while_the_other_serves(server_factory, stream_sequence):
    """kill -9 of replica A while one of its sessions streams: A's sessions wait (their ids
    still name A), B's sessions and new sessions go on on B; A restarted on its journal (same
    data directory, name and address) resumes the stream with no acknowledged frame lost, and
    it ends with every frame answered once, equal to an uninterrupted run."""
    rig, detections = stream_sequence
    a, b = (server_factory("--replica-name", name, name=name, workers=1) for name in NAMES)
    kill_after = 20
    with ReplicaRouter([a.target, b.target], reconnect_attempts=40) as router:
        streamed, quiet_b, quiet_a = (router.create_session(rig, hands=detections.hands) for _ in range(3))
        assert [replica_of(s.id) for s in (streamed, quiet_b, quiet_a)] == ["or3-a", "or3-b", "or3-a"]
        results, errors = [], []
        reached, killed = threading.Event(), threading.Event()

        def stream():
            try:
                for poses in streamed.stream(detections):
                    results.append(poses)
                    if len(results) == kill_after:
                        reached.set()
                        # Held here (the client sends no new frame until it takes a result), so
                        # the kill lands mid-stream however slowly the test's thread wakes.
                        killed.wait(STREAM_TIMEOUT_S)
            except Exception as error:  # noqa: BLE001 - reported by the assertion below
                errors.append(error)
            finally:
                reached.set()

        streaming = threading.Thread(target=stream)
        streaming.start()
        assert reached.wait(STREAM_TIMEOUT_S) and not errors, errors
        a.kill()
        killed.set()
        acknowledged = streamed.committed
        assert acknowledged >= kill_after - 1

        # A is down: its sessions are still A's (UNAVAILABLE, not unknown); B serves a new
        # session (A is skipped) and a whole stream of it, and its idle session is intact.
        with pytest.raises(ServiceError) as down:
            router.get_session(quiet_a.id)
        assert down.value.code == grpc.StatusCode.UNAVAILABLE
        meanwhile = router.create_session(rig, hands=detections.hands)
        assert replica_of(meanwhile.id) == "or3-b"
        assert_equals_in_process(list(meanwhile.stream(detections)), rig, detections)
        assert meanwhile.reconnects == 0
        assert router.get_session(quiet_b.id).committed_sequence == -1
        assert streaming.is_alive(), "A's stream is waiting for its replica, not failed"

        a.start(port=a.port)  # same journal, same name, same address: the stream reconnects
        streaming.join(STREAM_TIMEOUT_S)
        assert not streaming.is_alive() and not errors, errors
        assert streamed.reconnects >= 1
        assert_equals_in_process(results, rig, detections)
        assert router.get_session(streamed.id).committed_sequence == len(detections) - 1 >= acknowledged
        assert router.get_session(quiet_a.id).session_id == quiet_a.id, "A's other session came back with its journal"


@pytest.fixture
def full_and_free(server_factory, tmp_path):
    """Replica or3-a, which has no room for any live stream (a new stream's expected load,
    new_stream_load, is over its worker_utilisation target), and replica or3-b, which has."""
    config = tmp_path / "full.toml"
    config.write_text("[limits]\nnew_stream_load = 0.9\nworker_utilisation = 0.7\n")
    a = server_factory("--replica-name", "or3-a", "--config", str(config), name="or3-a", workers=1)
    b = server_factory("--replica-name", "or3-b", name="or3-b", workers=1)
    return a, b


def test_a_stream_refused_at_open_for_want_of_room_moves_to_the_other_replica(full_and_free, stream_sequence):
    rig, detections = stream_sequence
    a, b = full_and_free
    with ReplicaRouter([a.target, b.target]) as router, Client(a.target) as at_a, Client(b.target) as at_b:
        session = router.create_session(rig, hands=detections.hands)
        placed = session.id
        assert replica_of(placed) == "or3-a", "placed on the first of two empty replicas"
        half = len(detections) // 2
        frames = list(detections)
        results = list(session.stream(frames[:half]))
        # Refused at open on or3-a (no worker has room): the session moved, as a new one, to or3-b.
        assert replica_of(session.id) == "or3-b" and session.client.target == b.target
        assert at_b.get_session(session.id).committed_sequence == half - 1
        assert at_a.server_info().open_sessions == 0, "the empty session left behind on or3-a was closed"
        with pytest.raises(ServiceError) as gone:
            at_a.get_session(placed)
        assert gone.value.code == grpc.StatusCode.NOT_FOUND

        # Once it holds frames it is pinned: its next stream goes on on or3-b, where its frames are.
        moved = session.id
        results += list(session.stream(frames[half:]))
        assert session.id == moved and session.client.target == b.target
        assert_equals_in_process(results, rig, detections)
        session.close()

        # An id chosen by the caller is the caller's: it never moves, the refusal is the caller's.
        chosen = router.create_session(rig, hands=detections.hands, session_id="or3-a.theatre-1")
        with pytest.raises(ServiceError) as refused:
            list(chosen.stream(detections))
        assert refused.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED and "no worker has room" in refused.value.details
        assert chosen.id == "or3-a.theatre-1"
        chosen.close()


def test_a_create_that_times_out_on_one_replica_is_made_on_the_other(full_and_free, stream_sequence):
    """or3-a answers GetServer (the router's probe) but its CreateSession cannot finish: its
    journal's write lock is held here. The create's deadline passes and or3-b makes the session."""
    rig, detections = stream_sequence
    a, b = full_and_free
    journal = sqlite3.connect(a.data_dir / "journal.sqlite3", isolation_level=None)
    try:
        with ReplicaRouter([a.target, b.target], timeout_s=2.0) as router:
            journal.execute("BEGIN IMMEDIATE")  # the server's next write waits for it (SQLite's busy timeout)
            try:
                session = router.create_session(rig, hands=detections.hands)
            finally:
                journal.execute("ROLLBACK")
            assert replica_of(session.id) == "or3-b" and session.client.target == b.target
            with Client(b.target) as at_b:
                assert at_b.get_session(session.id).session_id == session.id
            # A batch upload's create too: or3-a made to time out again, or3-b smooths.
            journal.execute("BEGIN IMMEDIATE")
            try:
                poses = router.smooth(rig, detections, method="batch")
            finally:
                journal.execute("ROLLBACK")
            assert poses.valid.mean() > 0.8
            session.close()
    finally:
        journal.close()
