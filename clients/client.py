"""The Python client of the handgraph service.

    from handgraph.clients.client import Client

    with Client("host:50051", token="...", tls=TlsFiles(ca="ca.pem")) as client:   # "host" alone: port 50051
        with client.session(rig) as session:          # closed on exit
            for poses in session.stream(frames):       # FrameDetections in, FramePoses out
                ...
        poses = client.smooth(rig, detections)         # a whole sequence, smoothed

        with client.session(rig) as session:           # motion metrics (docs/kinematics.md)
            poses, metrics = session.smooth_kinematics(detections, window_s=10)
            rolling = session.kinematics(window_s=10, since_s=t)   # a live session's so far

        with client.session(rig, associate=True) as session:   # several people: hands with no slots
            for poses in session.stream(observations):  # FrameObservations in, FramePoses out,
                ...                                      # each hand's HandSlot(side, track, person)

Several replicas (``handgraph serve --replica-name``): clients/replicas.py's ReplicaRouter
spreads new sessions over them and sends each later call to its session's replica.

``stream`` survives a dropped connection: it keeps every frame not yet acknowledged, reconnects
with backoff, learns the last durably committed frame from the server and sends the rest
again, so no frame is lost or estimated twice, and results lost in transit are asked for again.
"""

from __future__ import annotations

import dataclasses
import itertools
import queue
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import grpc
import numpy as np
from google.protobuf import json_format
from grpc_health.v1 import health_pb2, health_pb2_grpc
from handgraph.estimators.association import FrameObservations
from handgraph.estimators.camera import Rig
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.multiperson import frame_hands
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import (
    Detections,
    FrameDetections,
    FramePoses,
    HandSlot,
    Poses,
)
from handgraph.service.config import ServerConfig
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import (
    DEFAULT_HANDS,
    KinematicsSpan,
    config_to_struct,
    frame_to_proto,
    hands_to_proto,
    kinematics_from_proto,
    observations_to_proto,
    poses_from_proto,
    rig_to_proto,
    slot_from_proto,
)

# Upload chunks of about 3 MiB, under gRPC's 4 MiB default message limit: a frame takes ~260
# bytes per camera-hand on the wire (measured), so 12 cameras x 2 hands make ~480 frames a chunk.
DEFAULT_CHUNK_BYTES = 3 * 1024 * 1024
# Status codes after which a stream reconnects: the connection or the server went away.
RETRYABLE = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.ABORTED, grpc.StatusCode.CANCELLED)
CREATE_SESSION = "create session"  # ServiceError.what of a refused CreateSession
DEFAULT_PORT = ServerConfig.port  # handgraph serve's port unless told otherwise (docs/service.md)
# gRPC's own target syntax (name resolvers): passed through as it is.
_GRPC_SCHEMES = ("dns:", "unix:", "unix-abstract:", "ipv4:", "ipv6:", "vsock:")


def server_address(target: str) -> str:
    """``target`` with handgraph serve's port (:data:`DEFAULT_PORT`) where it names none.

    gRPC alone would dial port 443 (https's) for a bare host such as ``"localhost"``. Accepted:
    ``host``, ``host:port``, ``[IPv6]``, ``[IPv6]:port``, a bare IPv6 address, and gRPC's
    ``scheme:`` targets (``dns:///host:port``, ``unix:/path``), unchanged. Raises ValueError
    for an empty host or a port that is not a number from 1 to 65535.
    """
    if target.startswith(_GRPC_SCHEMES):
        return target
    if target.startswith("["):
        host, _, rest = target[1:].partition("]")
        port = None if not rest else rest[1:] if rest.startswith(":") else ""
    elif target.count(":") > 1:  # a bare IPv6 address has no room for a port
        host, port, target = target, None, f"[{target}]"
    else:
        host, colon, port = target.partition(":")
        port = port if colon else None
    if not host:
        raise ValueError(f"{target!r}: expected HOST or HOST:PORT")
    if port is None:
        return f"{target}:{DEFAULT_PORT}"
    if not (port.isdigit() and 1 <= int(port) <= 65535):
        raise ValueError(f"{target!r}: the port must be a number from 1 to 65535")
    return target


class ServiceError(Exception):
    """The service refused a call: ``code`` is the gRPC status, ``details`` its message."""

    def __init__(self, error: grpc.RpcError, what: str):
        self.code = error.code()
        self.details = error.details()
        self.what = what  # the call refused, e.g. CREATE_SESSION
        super().__init__(f"{what}: {self.code.name}: {self.details}")
        self.rpc_error = error


@dataclass(frozen=True)
class TlsFiles:
    """PEM files: ``ca`` verifies the server; ``cert`` and ``key`` identify this client (mTLS)."""

    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    server_name: str | None = None  # when the certificate's name differs from the target host

    def credentials(self) -> grpc.ChannelCredentials:
        read = lambda p: Path(p).read_bytes() if p else None
        return grpc.ssl_channel_credentials(read(self.ca), read(self.key), read(self.cert))


class _Bearer(grpc.AuthMetadataPlugin):
    def __init__(self, token: str):
        self._header = (("authorization", f"Bearer {token}"),)

    def __call__(self, context, callback):
        callback(self._header, None)


class Client:
    def __init__(
        self,
        target: str,
        token: str | None = None,
        tls: TlsFiles | bool | None = None,
        timeout_s: float = 60.0,
        reconnect_attempts: int = 20,
    ):
        """target: host:port, or host alone for port 50051 (:func:`server_address`). tls: True
        for the system's CAs, TlsFiles for given ones. A token without TLS is sent in the clear:
        allowed for loopback tests only."""
        self.target = target = server_address(target)
        self.timeout_s = timeout_s
        self.reconnect_attempts = reconnect_attempts
        options = [("grpc.max_receive_message_length", 8 * 1024 * 1024)]
        self._metadata: tuple = ()
        if tls:
            files = tls if isinstance(tls, TlsFiles) else TlsFiles()
            credentials = files.credentials()
            if token:
                credentials = grpc.composite_channel_credentials(credentials, grpc.metadata_call_credentials(_Bearer(token)))
            if files.server_name:
                options.append(("grpc.ssl_target_name_override", files.server_name))
            self._channel = grpc.secure_channel(target, credentials, options=options)
        else:
            self._channel = grpc.insecure_channel(target, options=options)
            if token:
                self._metadata = (("authorization", f"Bearer {token}"),)
        self._stub = pb_grpc.HandGraphStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    # -- plumbing ---------------------------------------------------------------------------

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def _unary(self, method, request, what: str):
        try:
            return method(request, timeout=self.timeout_s, metadata=self._metadata)
        except grpc.RpcError as error:
            raise ServiceError(error, what) from None

    def health(self, service: str = "") -> str:
        """SERVING, NOT_SERVING, ...; needs no token."""
        response = self._health.Check(health_pb2.HealthCheckRequest(service=service), timeout=self.timeout_s)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)

    def server_info(self, timeout_s: float | None = None) -> pb.ServerInfo:
        """The server's replica name and load (clients/replicas.py places sessions by them)."""
        try:
            return self._stub.GetServer(pb.GetServerRequest(), timeout=timeout_s or self.timeout_s, metadata=self._metadata)
        except grpc.RpcError as error:
            raise ServiceError(error, f"server info of {self.target}") from None

    # -- sessions ---------------------------------------------------------------------------

    def create_session(
        self,
        rig: Rig,
        config: EstimatorConfig | None = None,
        hands: tuple[HandSlot, ...] = DEFAULT_HANDS,
        session_id: str = "",
        associate: bool = False,
    ) -> RemoteSession:
        """``associate``: the hands carry no identity (the session has no hand slots; ``hands``
        is ignored) and the server associates them; frames are then FrameObservations."""
        request = pb.CreateSessionRequest(session_id=session_id, rig=rig_to_proto(rig), config=config_to_struct(config), associate=associate)
        if not associate:
            request.hands.extend(hands_to_proto(hands))
        message = self._unary(self._stub.CreateSession, request, CREATE_SESSION)
        return RemoteSession(self, message, rig)

    def session(
        self, rig: Rig, config: EstimatorConfig | None = None, hands=DEFAULT_HANDS, session_id: str = "", associate: bool = False
    ) -> RemoteSession:
        """A new session, for ``with``: it is closed when the block ends."""
        return self.create_session(rig, config, hands, session_id, associate)

    def get_session(self, session_id: str) -> pb.Session:
        return self._unary(self._stub.GetSession, pb.GetSessionRequest(session_id=session_id), f"get session {session_id!r}")

    def close_session(self, session_id: str) -> pb.Session:
        return self._unary(self._stub.CloseSession, pb.CloseSessionRequest(session_id=session_id), f"close session {session_id!r}")

    def resume_session(self, session_id: str, rig: Rig) -> RemoteSession:
        """A handle on an existing session (after the client process restarted)."""
        return RemoteSession(self, self.get_session(session_id), rig)

    # -- batch ------------------------------------------------------------------------------

    def smooth(
        self,
        rig: Rig,
        detections: Detections,
        config: EstimatorConfig | None = None,
        method: str = "batch",
        progress: Callable[[int], None] | None = None,
        timeout_s: float | None = None,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    ) -> Poses:
        """Smooth a whole sequence remotely: the same result as estimators.methods.estimate.
        Detections without identities (``assigned`` False) go to an association session."""
        if tuple(detections.cameras) != rig.names:
            detections = detections.select_cameras(rig.names)
        associate = not detections.assigned
        with self.session(rig, config, detections.hands, associate=associate) as session:
            frames = [frame_hands(detections, t)[0] for t in range(len(detections))] if associate else detections
            return session.smooth(frames, method=method, progress=progress, timeout_s=timeout_s, chunk_bytes=chunk_bytes)


class RemoteSession:
    def __init__(self, client: Client, message: pb.Session, rig: Rig):
        self.client = client
        self.id = message.session_id
        self.rig = rig
        self.associate = message.associate
        # None in an association session: each frame's poses name their own hands.
        self.hands = None if self.associate else tuple(slot_from_proto(h) for h in message.hands)
        self.committed = message.committed_sequence
        self.reconnects = 0
        # A live stream that falls behind skips frames (journaled, acknowledged, not estimated:
        # they yield no estimate); how many so far, and the lag the server last reported.
        self.skipped = 0
        self.lag_frames = 0

    def __enter__(self) -> RemoteSession:
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.client.close_session(self.id)
        except ServiceError:
            pass  # already closed or expired: nothing left to free

    def close(self) -> None:
        self.client.close_session(self.id)

    # -- live -------------------------------------------------------------------------------

    def stream(
        self,
        frames: Iterable[FrameDetections] | Iterable[FrameObservations],
        on_revision: Callable[[int, FramePoses], None] | None = None,
        first_sequence: int | None = None,
        window: int = 8,
    ) -> Iterator[FramePoses]:
        """Send frames (cameras in rig order; hands as the session's, or in an association
        session each view's list of hands with their side labels and hints); yield each frame's
        estimate as it comes back, in order (in an association session, the hands estimated in
        that frame, each with its HandSlot(side, track, person)). Revisions of earlier frames go to on_revision
        (sequence, poses). Reconnects and resends after a dropped connection. Frames the server
        skipped because the stream fell behind yield nothing (``skipped`` counts them; they are
        journaled, and batch smoothing estimates them).

        The frames continue the session: the first gets the sequence number after the last
        one the server committed (``first_sequence`` overrides it). ``window``: frames in flight
        (see :meth:`stream_messages`); a live source whose next frame is not ready yet wants 1,
        since the next result is read only once the next frame is sent."""

        def numbered():
            # Numbered on first use, after the server's "opened" told the committed number:
            # the frames given continue the session, wherever an earlier client left it.
            start = self.committed + 1 if first_sequence is None else first_sequence
            to_proto = observations_to_proto if self.associate else frame_to_proto
            for sequence, frame in zip(itertools.count(start), frames):
                yield to_proto(frame, sequence)

        messages = numbered()
        yield from self.stream_messages(messages, on_revision, window)

    def stream_messages(self, messages: Iterable[pb.Frame], on_revision=None, window: int = 8) -> Iterator[FramePoses]:
        """:meth:`stream` on wire frames. At most ``window`` frames are in flight (sent, their
        result not yet back): the server skips frames of a live stream with more than its
        max_lag_frames (8 by default) waiting, and a deeper pipeline would only add latency."""
        yield from _ResumableStream(self, messages, on_revision, window).results()

    # -- batch ------------------------------------------------------------------------------

    def smooth(
        self,
        detections: Detections | list[FrameObservations],
        method: str = "batch",
        progress=None,
        timeout_s: float | None = None,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    ) -> Poses:
        """The whole sequence smoothed by the server, uploaded in chunks of about chunk_bytes.
        In an association session: FrameObservations (every hand with its side), and the
        result's hands are every hand the server found, each with its person."""
        header = pb.SmoothHeader(session_id=self.id, method=method)
        return self._smooth(detections, header, progress, timeout_s, chunk_bytes)[0]

    def smooth_kinematics(
        self,
        detections: Detections | list[FrameObservations],
        method: str = "batch",
        window_s: float = 0.0,
        resamples: int | None = None,
        progress=None,
        timeout_s: float | None = None,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    ) -> tuple[Poses, KinematicsSpan]:
        """:meth:`smooth`, and the motion metrics of its poses, computed by the server over the
        whole sequence and windows of ``window_s`` (0: 10 s), with intervals from ``resamples``
        noise draws (None: 100): what estimators.kinematics.kinematics gives for those poses."""
        header = pb.SmoothHeader(session_id=self.id, method=method, kinematics=True, kinematics_window_s=window_s)
        if resamples is not None:
            header.kinematics_resamples = resamples
        poses, summary = self._smooth(detections, header, progress, timeout_s, chunk_bytes)
        return poses, kinematics_from_proto(summary.kinematics)

    def kinematics(self, window_s: float = 0.0, since_s: float | None = None, resamples: int | None = None) -> KinematicsSpan:
        """The motion metrics of this live session's results so far (the frames the server
        keeps: the last 3600), from ``since_s`` on, over that span and windows of ``window_s``
        (0: 10 s), with intervals from ``resamples`` noise draws (None: 0, values alone)."""
        request = pb.GetKinematicsRequest(session_id=self.id, window_s=window_s)
        if since_s is not None:
            request.since_s = since_s
        if resamples is not None:
            request.resamples = resamples
        return kinematics_from_proto(self.client._unary(self.client._stub.GetKinematics, request, f"kinematics of session {self.id!r}"))

    def _smooth(self, detections, header: pb.SmoothHeader, progress, timeout_s: float | None, chunk_bytes: int) -> tuple[Poses, pb.SmoothSummary]:
        """The upload under ``header``; the poses and the summary."""
        hands = self.hands
        if self.associate:
            frames = [observations_to_proto(frame, i) for i, frame in enumerate(detections)]
        else:
            frames = [frame_to_proto(detections.frame(i), i) for i in range(len(detections))]

        def requests():
            yield pb.SmoothRequest(header=header)
            chunk, size = [], 0
            for message in frames:
                chunk.append(message)
                size += message.ByteSize()
                if size >= chunk_bytes:
                    yield pb.SmoothRequest(chunk=pb.FrameChunk(frames=chunk))
                    chunk, size = [], 0
            if chunk:
                yield pb.SmoothRequest(chunk=pb.FrameChunk(frames=chunk))

        results: list[FramePoses] = []
        summary = None
        done = 0
        try:
            for response in self.client._stub.Smooth(requests(), timeout=timeout_s, metadata=self.client._metadata):
                kind = response.WhichOneof("kind")
                if kind == "progress" and progress is not None and response.progress.frames_done > done:
                    progress(response.progress.frames_done - done)
                    done = response.progress.frames_done
                elif kind == "chunk":
                    results.extend(poses_from_proto(m, hands) for m in response.chunk.frames)
                elif kind == "summary":
                    summary = response.summary
        except grpc.RpcError as error:
            raise ServiceError(error, f"smooth in session {self.id!r}") from None
        if summary is None or len(results) != len(frames):
            raise RuntimeError(f"smooth ended after {len(results)} of {len(frames)} frames without a summary")
        if progress is not None and done < len(frames):
            progress(len(frames) - done)
        poses = Poses.from_frames(_uncertainty_filled(results), hands=hands) if hands is not None else _every_hand(results)
        poses.info.update(json_format.MessageToDict(summary.info))
        poses.info.update(method=summary.method, server=self.client.target)
        return poses, summary


# The uncertainty fields a Smooth result may carry (with the smoothing bias, which says what the
# covariances are those of). The wire carries them with each hand sent, so a frame without a valid
# hand has none: it gets NaN ones where other frames have them, so that the sequence keeps them
# (Poses.from_frames drops a field that a frame lacks), of the first frame's shape that has them
# (the lag covariances' [21, L, 3, 3], L that of the result's).
_UNCERTAINTY = ("covariance", "lag_covariance", "smoothing_bias")


def _hand_shape(frames: list[FramePoses], name: str) -> tuple[int, ...] | None:
    """One hand's shape of the field ``name`` in the first of the frames that has it; None if none has."""
    values = next((getattr(frame, name) for frame in frames if getattr(frame, name) is not None), None)
    return None if values is None else np.shape(values)[1:]


def _uncertainty_filled(frames: list[FramePoses]) -> list[FramePoses]:
    """The frames, each with the uncertainty fields any of them has (NaN where it had none)."""
    for name in _UNCERTAINTY:
        shape = _hand_shape(frames, name)
        if shape is not None:
            empty = {name: np.full((len(frames[0].hands), *shape), np.nan)}
            frames = [frame if getattr(frame, name) is not None else dataclasses.replace(frame, **empty) for frame in frames]
    return frames


def _every_hand(frames: list[FramePoses]) -> Poses:
    """Frames whose hands vary (an association session's) as one Poses over every hand any of
    them has, in order of first appearance; [T, H, ...] not valid (covariances NaN) where a frame
    lacks a hand."""
    hands = tuple(dict.fromkeys(hand for frame in frames for hand in frame.hands))
    row = {hand: h for h, hand in enumerate(hands)}
    T, H = len(frames), len(hands)
    joints, valid = np.full((T, H, NUM_JOINTS, 3), np.nan), np.zeros((T, H, NUM_JOINTS), dtype=bool)
    views, reprojection = np.zeros((T, H, NUM_JOINTS), dtype=np.int64), np.full((T, H, NUM_JOINTS), np.nan)
    single_view = np.zeros((T, H), dtype=bool)
    shapes = {name: _hand_shape(frames, name) for name in _UNCERTAINTY}
    uncertainty = {name: np.full((T, H, *shape), np.nan) for name, shape in shapes.items() if shape is not None}
    for t, frame in enumerate(frames):
        rows = [row[hand] for hand in frame.hands]
        joints[t, rows], valid[t, rows], views[t, rows], reprojection[t, rows] = frame.joints, frame.valid, frame.views, frame.reprojection_error
        if frame.single_view is not None:
            single_view[t, rows] = frame.single_view
        for name, values in uncertainty.items():
            if getattr(frame, name) is not None:
                values[t, rows] = getattr(frame, name)
    return Poses(
        frames=np.array([f.frame for f in frames]), times=np.array([f.time for f in frames]), joints=joints, valid=valid,
        views=views, reprojection_error=reprojection, hands=hands, single_view=single_view, **uncertainty,
    )


class _ResumableStream:
    """One :meth:`RemoteSession.stream_messages`: the frames of one stream over as many
    connections as it takes.

    Each connection opens the stream (asking for the results from ``next_result`` again after a
    reconnect), resends the frames not yet durable, then keeps ``window`` frames in flight: a
    new frame goes out whenever a result comes back. The server's "opened" and "ack" messages
    say which frames are durable; results already given to the caller are skipped.
    """

    def __init__(self, session: RemoteSession, messages: Iterable[pb.Frame], on_revision, window: int):
        self.session = session
        self.source = iter(messages)
        self.on_revision = on_revision
        self.window = window
        self.unacked: deque[pb.Frame] = deque()  # sent, not yet durable: resent after a reconnect
        self.last_sent = -1  # the sequence of the last frame taken from the source and sent
        self.next_result: int | None = None  # the sequence whose result the caller gets next
        self.exhausted = False  # every message taken from the source
        self.attempts = 0  # failed connections since the last result

    def results(self) -> Iterator[FramePoses]:
        client = self.session.client
        while True:
            outbox: queue.Queue = queue.Queue()  # frames for this connection; None half-closes it
            call = client._stub.Stream(self._requests(outbox, self.next_result), metadata=client._metadata)
            try:
                yield from self._receive(call, outbox)
                return
            except grpc.RpcError as error:
                outbox.put(None)
                if error.code() not in RETRYABLE or self.attempts >= client.reconnect_attempts:
                    raise ServiceError(error, f"stream of session {self.session.id!r}") from None
                self.attempts += 1
                self.session.reconnects += 1
                time.sleep(min(2.0, 0.05 * 2**self.attempts))

    def _requests(self, outbox: queue.Queue, resend_from: int | None) -> Iterator[pb.StreamRequest]:
        open_ = pb.StreamOpen(session_id=self.session.id)
        if resend_from is not None:
            open_.resend_results_from = resend_from
        yield pb.StreamRequest(open=open_)
        while (item := outbox.get()) is not None:
            yield pb.StreamRequest(frame=item)

    def _receive(self, call, outbox: queue.Queue) -> Iterator[FramePoses]:
        hands = self.session.hands
        for response in call:
            kind = response.WhichOneof("kind")
            if kind == "opened":
                self._opened(response.opened.committed_sequence, outbox)
            elif kind == "ack":
                self._acknowledged(response.ack.committed_sequence)
                self.session.lag_frames = response.ack.lag_frames
            elif kind == "skipped":
                skipped = response.skipped
                count = skipped.last_sequence - skipped.first_sequence + 1
                self.session.skipped += count
                self.next_result = max(self.next_result, skipped.last_sequence + 1)
                if not self.exhausted:
                    self._feed(outbox)
            elif kind == "result":
                if response.result.sequence < self.next_result:
                    continue  # resent, and the caller has it already
                self.next_result = response.result.sequence + 1
                self.attempts = 0  # progress: the next failure starts a fresh backoff
                yield poses_from_proto(response.result, hands)
                if not self.exhausted:
                    self._feed(outbox)
            elif kind == "revision" and self.on_revision is not None:
                self.on_revision(response.revision.sequence, poses_from_proto(response.revision, hands))

    def _opened(self, committed: int, outbox: queue.Queue) -> None:
        """The connection is open: resend what is not durable yet, then fill the window."""
        self._acknowledged(committed)
        if self.next_result is None:
            self.next_result = committed + 1
        for message in self.unacked:
            outbox.put(message)
        if self.exhausted:
            outbox.put(None)
        else:
            self._feed(outbox)

    @property
    def in_flight(self) -> int:
        """Frames sent whose result (or skip) has not come back: counted by sequence number, so
        that results re-sent after a reconnect do not open the window wider."""
        return max(0, self.last_sent - self.next_result + 1)

    def _feed(self, outbox: queue.Queue) -> None:
        """Send new frames until ``window`` are in flight; half-close once the source is empty
        (the server then answers what it has and ends the call)."""
        for _ in range(self.window - self.in_flight):
            message = next(self.source, None)
            if message is None:
                self.exhausted = True
                break
            self.unacked.append(message)
            outbox.put(message)
            self.last_sent = message.sequence
        if self.exhausted:
            outbox.put(None)

    def _acknowledged(self, committed: int) -> None:
        """Frames up to ``committed`` are durable on the server: no need to resend them."""
        self.session.committed = max(self.session.committed, committed)
        while self.unacked and self.unacked[0].sequence <= committed:
            self.unacked.popleft()
