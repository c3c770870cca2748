"""Streams and batch smoothing against a real server: the same numbers as in-process."""

from __future__ import annotations

import socket
import threading

import grpc
import numpy as np
import pytest
from handgraph.clients.client import Client, ServiceError
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.estimators.methods import estimate
from handgraph.estimators.multiperson import AssociatingSmoother, frame_hands
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import frame_to_proto, observations_to_proto
from servers import HeldRequests

# The wire carries float32: 1 um is far below anything a hand estimate resolves, far above
# float32 rounding of metres (~6e-8 at 1 m).
WIRE_TOLERANCE_M = 1e-6


def assert_same_poses(remote_joints, remote_valid, local_joints, local_valid):
    assert np.array_equal(remote_valid, local_valid)
    np.testing.assert_allclose(remote_joints[local_valid], local_joints[local_valid], atol=WIRE_TOLERANCE_M, rtol=0)


def test_stream_equals_in_process_incremental(shared_server, stream_sequence):
    rig, detections = stream_sequence
    revisions = []
    with Client(shared_server.target) as client, client.session(rig, hands=detections.hands) as session:
        streamed = list(session.stream(detections, on_revision=lambda seq, poses: revisions.append((seq, poses))))
    local = estimate(rig, detections, method="incremental")
    assert len(streamed) == len(detections)
    assert [p.frame for p in streamed] == list(detections.frames)
    assert_same_poses(np.stack([p.joints for p in streamed]), np.stack([p.valid for p in streamed]), local.joints, local.valid)
    assert local.valid.mean() > 0.8  # the comparison covers real estimates, not empty frames


def test_revisions_equal_in_process_window_estimates(shared_server, stream_sequence):
    rig, detections = stream_sequence
    received = []  # (sequence of the latest result, revised sequence, poses)
    with Client(shared_server.target) as client, client.session(rig, hands=detections.hands) as session:
        latest = [-1]
        for poses in session.stream(detections, on_revision=lambda seq, p: received.append((latest[0], seq, p))):
            latest[0] += 1
    assert received, "a 60-frame noisy stream revises some frame by more than 0.2 mm"
    smoother = IncrementalSmoother(rig, None, detections.hands)
    windows = {}
    for i, frame in enumerate(detections):
        smoother.add(frame)
        if (i + 1) % 10 == 0:  # the server's revision_every
            windows[i] = {p.time: p for p in smoother.window_estimates()}
    for after, sequence, poses in received:
        assert sequence < after + 1, "a revision is of an earlier frame"
        # Revisions are computed right after frame `after + 1`'s result is yielded... or with it.
        candidates = [w for i, w in windows.items() if i in (after, after + 1)]
        assert candidates, f"revision after frame {after} outside the revision schedule"
        local = candidates[-1][float(detections.times[sequence])]
        assert_same_poses(poses.joints, poses.valid, local.joints, local.valid)


def test_batch_equals_in_process_batch(shared_server, stream_sequence):
    rig, detections = stream_sequence
    done = []
    with Client(shared_server.target) as client:
        remote = client.smooth(rig, detections, progress=done.append)
    local = estimate(rig, detections, method="batch")
    assert_same_poses(remote.joints, remote.valid, local.joints, local.valid)
    assert sum(done) == len(detections)
    assert remote.info["method"] == "batch" and remote.info["iterations"] == local.info["iterations"]


def test_a_crew_streams_and_smooths_with_identities(shared_server, crew_sequence):
    """Three people's hands without identities: each streamed frame's hands are the in-process
    AssociatingSmoother's, slots (side, track, person) included; the batch result is
    estimate()'s; a bad side label is INVALID_ARGUMENT naming the field."""
    rig, detections = crew_sequence
    observations = [frame_hands(detections, t)[0] for t in range(len(detections))]
    with Client(shared_server.target) as client:
        with client.session(rig, associate=True) as session:
            assert session.associate and session.hands is None
            streamed = list(session.stream(observations))
        bad = observations_to_proto(observations[0], 0)
        bad.views[1].hands[0].side = "centre"
        with client.session(rig, associate=True) as session, pytest.raises(ServiceError) as refused:
            list(session.stream_messages([bad]))
        remote = client.smooth(rig, detections)
    assert refused.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert refused.value.details.startswith("frame.views[1].hands[0].side: ")
    local = AssociatingSmoother(rig)
    for poses, frame in zip(streamed, observations, strict=True):
        expected = local.add(frame)
        shown = expected.valid.any(axis=1)
        assert poses.hands == tuple(hand for hand, valid in zip(expected.hands, shown) if valid)
        assert_same_poses(poses.joints, poses.valid, expected.joints[shown], expected.valid[shown])
    assert len({hand.person for hand in streamed[-1].hands}) == 3
    batch = estimate(rig, detections, method="batch")
    columns = [remote.hands.index(hand) for hand in batch.hands if hand in remote.hands]
    assert len(columns) == sum(batch.valid.any(axis=(0, 2))), "every hand found comes back, with its person"
    seen = [hand for hand in batch.hands if hand in remote.hands]
    keep = [batch.hands.index(hand) for hand in seen]
    assert_same_poses(remote.joints[:, columns], remote.valid[:, columns], batch.joints[:, keep], batch.valid[:, keep])


def test_other_methods_run_remotely(shared_server, stream_sequence):
    rig, detections = stream_sequence
    with Client(shared_server.target) as client:
        remote = client.smooth(rig, detections.slice(0, 20), method="robust-dlt")
    local = estimate(rig, detections.slice(0, 20), method="robust-dlt")
    assert_same_poses(remote.joints, remote.valid, local.joints, local.valid)


def _frames(detections, start=0, stop=None):
    stop = len(detections) if stop is None else stop
    return [frame_to_proto(detections.frame(i), i) for i in range(start, stop)]


def test_duplicate_is_acknowledged_again_and_a_gap_names_the_expected_number(shared_server, stream_sequence):
    rig, detections = stream_sequence
    frames = _frames(detections, 0, 4)
    with Client(shared_server.target) as client, client.session(rig, hands=detections.hands) as session:
        stub = pb_grpc.HandGraphStub(client._channel)
        requests = [pb.StreamRequest(open=pb.StreamOpen(session_id=session.id))]
        requests += [pb.StreamRequest(frame=f) for f in frames[:3]]
        requests += [pb.StreamRequest(frame=frames[1])]  # a duplicate: acknowledged, not estimated
        gap = pb.Frame()
        gap.CopyFrom(frames[3])
        gap.sequence = 5
        requests += [pb.StreamRequest(frame=gap)]
        responses = []
        with pytest.raises(grpc.RpcError) as failure:
            for response in stub.Stream(iter(requests)):
                responses.append(response)
        assert failure.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "expected sequence number 3, got 5" in failure.value.details()
        kinds = [r.WhichOneof("kind") for r in responses]
        assert kinds.count("result") == 3, "the duplicate is not estimated again"
        acks = [r.ack.committed_sequence for r in responses if r.WhichOneof("kind") == "ack"]
        assert acks == [0, 1, 2, 2], "the duplicate is acknowledged with the committed number"
        assert client.get_session(session.id).committed_sequence == 2


class SeverableProxy:
    """A TCP proxy on 127.0.0.1 whose live connections can be cut, as a network would."""

    def __init__(self, upstream_port: int):
        self.upstream = ("127.0.0.1", upstream_port)
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.connections: list[socket.socket] = []
        self.lock = threading.Lock()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                downstream, _ = self.listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(self.upstream)
            with self.lock:
                self.connections += [downstream, upstream]
            for a, b in ((downstream, upstream), (upstream, downstream)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(source, sink):
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for s in (source, sink):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def sever(self):
        with self.lock:
            for s in self.connections:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                    s.close()
                except OSError:
                    pass
            self.connections.clear()

    def close(self):
        self.sever()
        self.listener.close()


def test_stream_resumes_after_dropped_connections(shared_server, stream_sequence):
    rig, detections = stream_sequence
    proxy = SeverableProxy(shared_server.port)
    try:
        with Client(f"127.0.0.1:{proxy.port}") as client, client.session(rig, hands=detections.hands) as session:
            streamed = []
            for poses in session.stream(detections):
                streamed.append(poses)
                if len(streamed) in (15, 40):
                    proxy.sever()  # mid-stream, with frames in flight
            assert session.reconnects >= 2
            assert client.get_session(session.id).committed_sequence == len(detections) - 1
    finally:
        proxy.close()
    local = estimate(rig, detections, method="incremental")
    assert [p.frame for p in streamed] == list(detections.frames), "every frame's result once, in order"
    # Equal to an uninterrupted run: no frame was lost or estimated twice by the server.
    assert_same_poses(np.stack([p.joints for p in streamed]), np.stack([p.valid for p in streamed]), local.joints, local.valid)


def test_a_newer_stream_takes_the_session_over(shared_server, stream_sequence):
    rig, detections = stream_sequence
    frames = _frames(detections, 0, 6)
    with Client(shared_server.target) as client, client.session(rig, hands=detections.hands) as session:
        stub = pb_grpc.HandGraphStub(client._channel)
        # The old stream stays open, as a client whose network died would keep it.
        with HeldRequests(pb.StreamRequest(open=pb.StreamOpen(session_id=session.id)), *[pb.StreamRequest(frame=f) for f in frames[:3]]) as first_stream:
            old = stub.Stream(iter(first_stream))
            seen = [next(old) for _ in range(1 + 3 * 2)]  # opened, then ack + result per frame
            assert seen[-1].WhichOneof("kind") == "result"
            newer = stub.Stream(iter([pb.StreamRequest(open=pb.StreamOpen(session_id=session.id))] + [pb.StreamRequest(frame=f) for f in frames[3:]]))
            opened = next(newer)
            assert opened.opened.committed_sequence == 2
            with pytest.raises(grpc.RpcError) as failure:
                list(old)
            assert failure.value.code() == grpc.StatusCode.ABORTED
            rest = [r for r in newer if r.WhichOneof("kind") == "result"]
        assert [r.result.sequence for r in rest] == [3, 4, 5]


def test_append_journals_without_results(shared_server, stream_sequence):
    rig, detections = stream_sequence
    frames = _frames(detections, 0, 8)
    with Client(shared_server.target) as client, client.session(rig, hands=detections.hands) as session:
        stub = pb_grpc.HandGraphStub(client._channel)
        requests = [pb.StreamRequest(open=pb.StreamOpen(session_id=session.id))] + [pb.StreamRequest(frame=f) for f in frames]
        ack = stub.Append(iter(requests))
        assert ack.committed_sequence == 7
        # The live stream continues where the upload ended, with the estimator's state intact.
        streamed = list(session.stream(detections.slice(8, 12)))
    local = estimate(rig, detections.slice(0, 12), method="incremental")
    assert_same_poses(np.stack([p.joints for p in streamed]), np.stack([p.valid for p in streamed]), local.joints[8:], local.valid[8:])


def test_racing_opens_of_one_session_never_interleave(shared_server, stream_sequence):
    """Several clients open the same session at once, each sending frames 0-5: one stream holds
    the session at a time, so every frame is estimated once, none fails INTERNAL, and the slots
    are all given back (a later stream opens)."""
    rig, detections = stream_sequence
    frames = _frames(detections, 0, 6)
    with Client(shared_server.target) as client, client.session(rig, hands=detections.hands) as session:
        stub = pb_grpc.HandGraphStub(client._channel)
        codes = []

        def one_client():
            requests = [pb.StreamRequest(open=pb.StreamOpen(session_id=session.id))] + [pb.StreamRequest(frame=f) for f in frames]
            try:
                list(stub.Stream(iter(requests), timeout=30))
                codes.append(grpc.StatusCode.OK)
            except grpc.RpcError as error:
                codes.append(error.code())

        threads = [threading.Thread(target=one_client) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert set(codes) <= {grpc.StatusCode.OK, grpc.StatusCode.ABORTED} and grpc.StatusCode.OK in codes, codes
        assert client.get_session(session.id).committed_sequence == 5
        rest = list(session.stream(detections.slice(6, 10)))
    local = estimate(rig, detections.slice(0, 10), method="incremental")
    assert_same_poses(np.stack([p.joints for p in rest]), np.stack([p.valid for p in rest]), local.joints[6:], local.valid[6:])


def test_long_uploads_and_answers_travel_in_chunks(shared_server):
    """1,100 frames: ~35 upload chunks of 64 kB and two pose chunks back (1,024 frames each),
    every frame returned once, in order, equal to in-process."""
    from servers import float32_detections

    from handgraph.estimators.simulation import simulate

    seq = simulate(1100, 4, noise_px=1.0, seed=13)
    detections = float32_detections(seq.detections)
    with Client(shared_server.target) as client:
        remote = client.smooth(seq.rig, detections, method="dlt", chunk_bytes=64 * 1024)
    local = estimate(seq.rig, detections, method="dlt")
    assert np.array_equal(remote.frames, detections.frames)
    assert_same_poses(remote.joints, remote.valid, local.joints, local.valid)
