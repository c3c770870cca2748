"""The HandGraph servicer: reads requests, calls the session manager, writes responses.

Kept thin on purpose: validation and conversion are in handgraph.v1.convert, state in
sessions.py, the estimators in worker processes. What is here is the shape of each call: which message comes
first, how a stream's reading, processing and writing overlap, and how failures become
statuses with details (one decorator, :func:`reports_failures`, for every handler).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import inspect
import logging
import math
import time
import uuid

import grpc
import numpy as np
from google.protobuf import message_factory, struct_pb2
from google.protobuf.message import DecodeError
from handgraph.estimators.association import FrameObservations
from handgraph.estimators.kinematics import KinematicsConfig
from handgraph.estimators.methods import METHODS
from handgraph.estimators.types import Detections, FrameDetections, Poses
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1 import handgraph_pb2_grpc as pb_grpc
from handgraph.v1.convert import (
    InvalidFields,
    KinematicsSpan,
    WireError,
    json_safe,
    kinematics_config,
    kinematics_to_proto,
    poses_to_proto,
    unassigned_detections,
)

from .auth import current_principal
from .errors import (
    Aborted,
    InvalidArgument,
    QuotaExceeded,
    ServiceError,
    Unavailable,
    from_wire,
)
from .memory import drop_tracebacks
from .metrics import Metrics
from .sessions import Session, SessionManager

log = logging.getLogger("handgraph.service")

# Poses per response chunk at most, and the frames' bytes at which a chunk stops growing (the
# client receives 8 MiB): a frame of two hands is ~0.8 kB (measured), ~5.4 kB with covariances
# and lag covariances, so 1,024 frames of the most hands a session may have would not fit.
POSES_PER_CHUNK = 1024
POSE_CHUNK_BYTES = 4 * 1024 * 1024
# The most a summary's motion metrics may take (~90 bytes a row): the client receives 8 MiB.
KINEMATICS_BYTES = 6 * 1024 * 1024


def reports_failures(handler):
    """The handler (unary, or streaming its responses) with every failure sent as a status:
    a ServiceError (or a conversion error) with its code and details, anything else INTERNAL."""
    if inspect.isasyncgenfunction(handler):

        @functools.wraps(handler)
        async def streaming(self, request, context):
            try:
                # aclosing: a call that ends early closes the handler (its finally runs) at once.
                async with contextlib.aclosing(handler(self, request, context)) as responses:
                    async for response in responses:
                        yield response
            except Exception as error:  # noqa: BLE001 - every failure becomes a status
                await self._fail(context, error)

        return streaming

    @functools.wraps(handler)
    async def unary(self, request, context):
        try:
            return await handler(self, request, context)
        except Exception as error:  # noqa: BLE001 - every failure becomes a status
            await self._fail(context, error)

    return unary


class HandGraphServicer(pb_grpc.HandGraphServicer):
    def __init__(self, manager: SessionManager, metrics: Metrics):
        self.manager = manager
        self.metrics = metrics
        self.draining = False  # set on shutdown: new work is refused with UNAVAILABLE

    # ---- failures -----------------------------------------------------------------------------

    async def _fail(self, context, error: Exception):
        try:
            await self._abort(context, error)
        finally:
            drop_tracebacks(error)  # the status says what the client needs (service/memory.py)

    async def _abort(self, context, error: Exception):
        if isinstance(error, WireError):
            error = from_wire(error)
        if isinstance(error, ServiceError):
            self.metrics.rejections.labels(error.reason).inc()
            # Field paths, not messages: a message may quote the values sent (keypoints).
            fields = [v.field for v in error.violations] if isinstance(error, InvalidArgument) else None
            log.info("refused", extra={"event": "refused", "code": error.code.name, "reason": error.reason, "fields": fields})
            status = error.to_status()
            await context.abort(status.code, status.details, status.trailing_metadata)
        incident = uuid.uuid4().hex[:12]
        log.exception("internal error", extra={"event": "internal_error", "incident": incident})
        await context.abort(grpc.StatusCode.INTERNAL, f"internal error (incident {incident} in the server log)")

    def _check_open(self):
        if self.draining:
            raise Unavailable("the server is shutting down; retry on another instance or after restart")

    # ---- sessions -----------------------------------------------------------------------------

    @reports_failures
    async def CreateSession(self, request, context):
        self._check_open()
        session = await self.manager.create(current_principal.get(), request)
        return session.to_proto(self.manager.limits)

    @reports_failures
    async def GetSession(self, request, context):
        session = self.manager.get(current_principal.get(), request.session_id)
        return session.to_proto(self.manager.limits)

    @reports_failures
    async def CloseSession(self, request, context):
        session = await self.manager.close(current_principal.get(), request.session_id)
        return session.to_proto(self.manager.limits)

    @reports_failures
    async def GetKinematics(self, request, context):
        session = self.manager.get(current_principal.get(), request.session_id)
        since_s = request.since_s if request.HasField("since_s") else None
        if since_s is not None and not np.isfinite(since_s):
            raise InvalidFields.of("since_s", f"must be a finite time in seconds, got {since_s!r}")
        resamples = request.resamples if request.HasField("resamples") else None
        config = kinematics_config(request.window_s, resamples, self.manager.limits.max_live_kinematics_resamples, 0, "window_s", "resamples")
        return kinematics_to_proto(await self.manager.kinematics(session, since_s, config))

    @reports_failures
    async def GetServer(self, request, context):
        """The replica's name and load, for clients that place sessions over several replicas."""
        manager = self.manager
        return pb.ServerInfo(
            replica=manager.replica, open_sessions=len(manager.sessions), live_streams=manager.active_streams,
            stream_capacity=manager.stream_capacity,
        )

    # ---- live streams -------------------------------------------------------------------------

    @reports_failures
    async def Stream(self, request_iterator, context):
        async for response in self._run_stream(request_iterator, live=True):
            yield response

    @reports_failures
    async def Append(self, request_iterator, context):
        committed = -1
        async for response in self._run_stream(request_iterator, live=False):
            if response.WhichOneof("kind") == "ack":
                committed = response.ack.committed_sequence
            elif response.WhichOneof("kind") == "opened":
                committed = response.opened.committed_sequence
        return pb.Ack(committed_sequence=committed)

    async def _run_stream(self, request_iterator, live: bool):
        """The responses of a stream: opened, then per frame an ack and (live) its result and
        any revisions. Reading runs as its own task, so frames queue while one is processed; a
        live stream that falls behind acknowledges the frames it skips, then says which."""
        lease = None
        reader = None
        try:
            self._check_open()
            first = await _first(request_iterator, "open")
            if first.WhichOneof("kind") != "open":
                raise InvalidArgument.of("open", "the first request of a stream must be 'open'")
            session = self.manager.get(current_principal.get(), first.open.session_id, "open.session_id")
            lease = await self.manager.open_stream(session, live=live)
            yield pb.StreamResponse(opened=pb.Opened(session_id=session.session_id, committed_sequence=session.committed))
            if live and first.open.HasField("resend_results_from"):
                for sequence, poses in list(session.recent_results):
                    if sequence >= first.open.resend_results_from:
                        yield pb.StreamResponse(result=poses_to_proto(poses, sequence))
            reader = asyncio.ensure_future(self._read_stream(request_iterator, lease))
            while True:
                item, skipped = await self.manager.next_work(lease)
                if skipped:
                    await self.manager.skip_frames(lease, [s[1] for s in skipped], [s[2] for s in skipped])
                    self.metrics.frames.labels("skipped").inc(len(skipped))
                    lag_s = time.perf_counter() - skipped[0][3]
                    for _, message, _, _ in skipped:
                        yield pb.StreamResponse(ack=_ack(message.sequence, lease))
                    first, last = skipped[0][1].sequence, skipped[-1][1].sequence
                    yield pb.StreamResponse(skipped=pb.Skipped(first_sequence=first, last_sequence=last, lag_s=lag_s))
                kind = item[0]
                if kind == "frame":
                    _, message, frame, received = item
                    outcome = await self.manager.process_frame(lease, message, frame)
                    self.metrics.frame_latency.observe(time.perf_counter() - received)
                    self.metrics.frames.labels("ok").inc()
                    yield pb.StreamResponse(ack=_ack(session.committed, lease))
                    if live:
                        yield pb.StreamResponse(result=poses_to_proto(outcome.poses, outcome.sequence))
                        for sequence, poses in outcome.revisions:
                            yield pb.StreamResponse(revision=poses_to_proto(poses, sequence))
                elif kind == "duplicate":
                    self.metrics.frames.labels("duplicate").inc()
                    yield pb.StreamResponse(ack=_ack(session.committed, lease))
                elif kind == "error":
                    raise item[1]
                elif kind == "superseded":
                    raise Aborted("a newer stream of this session took over")
                else:  # "end": the client half-closed, everything accepted is processed
                    return
        finally:
            if reader is not None:
                reader.cancel()
            if lease is not None:
                self.manager.end_stream(lease)

    async def _read_stream(self, request_iterator, lease):
        """Accept frames into the lease's queue; an error is queued behind the frames already
        accepted, so they are still journaled and acknowledged before the stream fails. A full
        queue is refused: an Append stream's back-pressure, a live stream's flood (a live
        stream skips frames long before its queue is full)."""
        depth = self.manager.limits.queue_depth
        try:
            async for request in request_iterator:
                if lease.superseded:
                    return
                if request.WhichOneof("kind") != "frame":
                    raise InvalidArgument.of("open", "a stream is opened once; later requests must be frames")
                if self.draining:
                    raise Unavailable("the server is shutting down; frames up to the last acknowledgement are durable")
                if lease.waiting() >= depth:
                    # Refused before it is accepted: the client sends it again, nothing is lost.
                    raise QuotaExceeded("stream_queue", f"more than {depth} frames are waiting to be processed; slow down")
                kind, frame = self.manager.accept_frame(lease, request.frame, "frame")
                if kind == "duplicate":
                    lease.wake.put_nowait(("duplicate",))
                    continue
                lease.wake.put_nowait(("frame", request.frame, frame, time.perf_counter()))
            lease.wake.put_nowait(("end",))
        except asyncio.CancelledError:
            raise
        except Exception as error:  # noqa: BLE001 - handed to the writer, which owns the status
            lease.wake.put_nowait(("error", error))

    # ---- batch smoothing ----------------------------------------------------------------------

    @reports_failures
    async def Smooth(self, request_iterator, context):
        """Read the upload (progress after each chunk), solve it (progress as frames are done),
        send the poses in chunks and a summary."""
        self._check_open()
        session, method, kinematics = await self._read_smooth_header(request_iterator)
        frames: list[FrameDetections | FrameObservations] = []
        async for progress in self._read_upload(request_iterator, session, frames):
            yield progress
        if not frames:
            raise InvalidArgument.of("chunk", "no frame was sent")
        # An association session's hands have no identity: the estimator associates them.
        detections = unassigned_detections(frames, session.rig.names) if session.associate else Detections.from_frames(frames)
        deadline = None if context.time_remaining() is None else time.time() + context.time_remaining()
        progress: asyncio.Queue = asyncio.Queue()
        solve = asyncio.ensure_future(
            self.manager.smooth(session, detections, method, deadline, progress.put_nowait, kinematics)
        )
        try:
            async for done in _progress_until(solve, progress):
                yield pb.SmoothResponse(progress=pb.SmoothProgress(frames_received=len(frames), frames_done=done, frames_total=len(frames)))
        finally:
            if not solve.done():
                # The call ended first (deadline, cancel): the worker gives the solve up at its
                # next progress step; its outcome is only for the metrics, not for anyone.
                solve.add_done_callback(lambda task: task.cancelled() or task.exception())
        for response in _smooth_results(*solve.result(), method):
            yield response

    async def _read_smooth_header(self, request_iterator) -> tuple[Session, str, KinematicsConfig | None]:
        """The header's session, method, and the motion metrics' parameters (None: not asked)."""
        first = await _first(request_iterator, "header")
        if first.WhichOneof("kind") != "header":
            raise InvalidArgument.of("header", "the first request of a smooth call must be 'header'")
        session = self.manager.get(current_principal.get(), first.header.session_id, "header.session_id")
        method = first.header.method or "batch"
        if method not in METHODS:
            raise InvalidArgument.of("header.method", f"must be one of {sorted(METHODS)}, got {method[:40]!r}")
        header = first.header
        kinematics = None
        if header.kinematics:
            resamples = header.kinematics_resamples if header.HasField("kinematics_resamples") else None
            kinematics = kinematics_config(
                header.kinematics_window_s, resamples, self.manager.limits.max_kinematics_resamples, KinematicsConfig.resamples,
                "header.kinematics_window_s", "header.kinematics_resamples",
            )  # fmt: skip
        return session, method, kinematics

    async def _read_upload(self, request_iterator, session: Session, frames: list[FrameDetections | FrameObservations]):
        """Append the uploaded frames to ``frames``, checked in order (an association
        session's hands each with a side: batch files them by side); yields the progress
        response after each chunk."""
        last_time, last_frame = -np.inf, -np.inf
        limit = self.manager.limits.max_smooth_frames
        async for request in request_iterator:
            if request.WhichOneof("kind") != "chunk":
                raise InvalidArgument.of("header", "only the first request is a header; later ones must be chunks")
            for i, message in enumerate(request.chunk.frames):
                path = f"chunk.frames[{i}]"
                frame = session.read_next_frame(message, len(frames), last_time, last_frame, path, need_sides=True)
                last_time, last_frame = frame.time, frame.frame
                frames.append(frame)
                if len(frames) > limit:
                    raise QuotaExceeded("smooth_frames", f"at most {limit} frames per smooth call")
            yield pb.SmoothResponse(progress=pb.SmoothProgress(frames_received=len(frames)))


def _ack(committed: int, lease) -> pb.Ack:
    return pb.Ack(committed_sequence=committed, lag_frames=lease.waiting(), skipped_frames=lease.skipped)


async def _progress_until(task: asyncio.Future, progress: asyncio.Queue):
    """The frames done so far, each time ``progress`` gets more, until ``task`` finishes."""
    done = 0
    while not task.done():
        waiter = asyncio.ensure_future(progress.get())
        finished, _ = await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
        if waiter in finished:
            done += waiter.result()
            yield done
        else:
            waiter.cancel()


def _smooth_results(poses: Poses, kinematics: KinematicsSpan | None, method: str):
    """The responses that carry a solved sequence: poses in chunks, then the summary (with the
    motion metrics, if asked for)."""
    chunk, size = pb.PoseChunk(), 0
    for i in range(len(poses)):
        message = poses_to_proto(poses.frame(i), i)
        if chunk.frames and (len(chunk.frames) == POSES_PER_CHUNK or size + message.ByteSize() > POSE_CHUNK_BYTES):
            yield pb.SmoothResponse(chunk=chunk)
            chunk, size = pb.PoseChunk(), 0
        chunk.frames.append(message)
        size += message.ByteSize()
    if chunk.frames:
        yield pb.SmoothResponse(chunk=chunk)
    info = struct_pb2.Struct()
    info.update(_jsonable(poses.info))
    summary = pb.SmoothSummary(frames=len(poses), method=method, solve_s=float(poses.info.get("wall_s", 0.0)), info=info)
    if kinematics is not None:
        summary.kinematics.CopyFrom(_fitting(kinematics_to_proto(kinematics)))
    yield pb.SmoothResponse(summary=summary)


def _fitting(kinematics: pb.Kinematics) -> pb.Kinematics:
    """The metrics, or, where their rows would not fit a response, none and a note saying
    which window would fit (the rows grow with the number of windows)."""
    size = kinematics.ByteSize()
    if size <= KINEMATICS_BYTES:
        return kinematics
    windows = len({row.window_start_s for row in kinematics.rows})  # the whole span starts with the first window
    fitting = math.ceil((kinematics.last_time_s - kinematics.first_time_s) / max(1, int(windows * KINEMATICS_BYTES / size)))
    del kinematics.rows[:]
    kinematics.notes.append(f"the metrics' {size} bytes exceed a response's {KINEMATICS_BYTES}: ask for windows of at least {fitting} s")
    return kinematics


async def _first(request_iterator, expected: str):
    try:
        return await request_iterator.__anext__()
    except StopAsyncIteration:
        raise InvalidArgument.of(expected, f"the call ended before its first request ({expected!r})") from None


def _jsonable(info: dict) -> dict:
    """The solver figures that Struct can hold (numbers, strings, lists of them)."""
    out = {}
    for key, value in json_safe(info).items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out[key] = float(value) if np.isfinite(value) else None
        elif isinstance(value, (str, bool)) or value is None:
            out[key] = value
        elif isinstance(value, list) and all(isinstance(v, (int, float, str)) for v in value):
            out[key] = value
    return out


# ---- registration: requests parsed by us, so bad bytes are INVALID_ARGUMENT ----------------


def _parser(message_class, name: str):
    def parse(data: bytes):
        try:
            return message_class.FromString(data)
        except DecodeError:
            raise InvalidArgument.of(name, f"the bytes are not a valid {message_class.DESCRIPTOR.full_name} message") from None

    return parse


def _serialize(message) -> bytes:
    return message.SerializeToString()


async def _parsed_stream(request_iterator, parse):
    """The requests parsed; closed by the handler when its call ends, so that a failed call
    (whose exception grpc keeps in a reference cycle for a while) holds no request (8 MiB)."""
    async for data in request_iterator:
        yield parse(data)


def method_handlers(servicer: HandGraphServicer) -> grpc.GenericRpcHandler:
    """The HandGraph methods, taking raw request bytes: gRPC answers a request it cannot parse
    itself with INTERNAL, which tells the client nothing; here it gets INVALID_ARGUMENT."""
    service = pb.DESCRIPTOR.services_by_name["HandGraph"]
    handlers = {}
    for method in service.methods:
        request_class = message_factory.GetMessageClass(method.input_type)
        parse = _parser(request_class, "request")
        behaviour = getattr(servicer, method.name)
        if method.client_streaming and method.server_streaming:

            async def bidi(request_iterator, context, behaviour=behaviour, parse=parse):
                async with contextlib.aclosing(_parsed_stream(request_iterator, parse)) as requests:
                    async for response in behaviour(requests, context):
                        yield response

            handlers[method.name] = grpc.stream_stream_rpc_method_handler(bidi, None, _serialize)
        elif method.client_streaming:

            async def client_stream(request_iterator, context, behaviour=behaviour, parse=parse):
                async with contextlib.aclosing(_parsed_stream(request_iterator, parse)) as requests:
                    return await behaviour(requests, context)

            handlers[method.name] = grpc.stream_unary_rpc_method_handler(client_stream, None, _serialize)
        else:

            async def unary(data, context, behaviour=behaviour, parse=parse):
                try:
                    request = parse(data)
                except InvalidArgument as error:
                    await servicer._fail(context, error)
                return await behaviour(request, context)

            handlers[method.name] = grpc.unary_unary_rpc_method_handler(unary, None, _serialize)
    return grpc.method_handlers_generic_handler(service.full_name, handlers)
