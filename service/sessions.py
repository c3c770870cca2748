"""Sessions: their lifecycle, quotas and expiry, and the durable, ordered processing of frames.

A session is keyed by (principal, session id): another principal's session does not exist for
the caller (NOT_FOUND, never PERMISSION_DENIED, which would confirm the id). Its estimator lives
in a worker process; whether that worker still holds it is told by the worker's generation, and
when it does not (a restart, a worker crash) the session is rebuilt before its next frame: from
its newest checkpoint (every checkpoint_every frames, or checkpoint_every_s seconds, whichever
comes first) and the journaled frames after it.

A frame whose estimate raises (a bug: the estimator answers its own numerical failures with an
empty estimate and FramePoses.solver_failed_hands) is refused after the fact: answered INTERNAL,
dropped from the journal, so a restart neither replays it nor counts it as committed, and the
session's worker state is rebuilt before its next frame. A journaled frame that cannot be
replayed is logged, counted and skipped: no frame makes its session unopenable.
"""

from __future__ import annotations

import asyncio
import logging
import math
import pickle
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from google.protobuf.message import DecodeError
from handgraph.estimators.camera import Rig
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.types import FrameDetections, HandSlot
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import (
    WireError,
    check_session_id,
    config_from_struct,
    frame_from_proto,
    hands_from_proto,
    next_frame_from_proto,
    rig_from_proto,
)

from .config import Limits
from .errors import (
    AlreadyExists,
    DeadlineExceeded,
    InvalidArgument,
    NotFound,
    QuotaExceeded,
    Unavailable,
)
from .journal import BaseJournal, JournalConflict, unix_now
from .metrics import Metrics
from .workers import BaseWorkerPool, FrameFailure, WorkerFailure, WorkerLost

log = logging.getLogger("handgraph.service")

# Results a session keeps for resuming clients: a queue's worth beyond the in-flight frames.
RECENT_RESULTS = 256
# Frames per replay request: large enough to amortise the round trip, small enough to pickle fast.
REPLAY_BATCH = 256


@dataclass(eq=False)
class StreamLease:
    """One live stream's hold on its session. A newer stream supersedes it (a client that
    reconnects before the server has noticed the old connection drop)."""

    session: Session
    accepted: int  # the highest sequence number accepted into processing
    last_time: float
    last_frame: float
    superseded: bool = False
    wake: asyncio.Queue = field(default_factory=asyncio.Queue)  # the stream's work items
    done: asyncio.Event = field(default_factory=asyncio.Event)


@dataclass(eq=False)
class Session:
    principal: str
    session_id: str
    rig: Rig
    config: EstimatorConfig
    hands: tuple[HandSlot, ...]
    created: float
    last_active: float
    worker: int
    committed: int = -1
    last_time: float = -math.inf  # of the last committed frame
    last_frame: float = -math.inf
    loaded_generation: int | None = None
    checkpointed_at: float = -math.inf  # the manager's clock at its last checkpoint or load
    closed: bool = False
    stream: StreamLease | None = None
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    pending: asyncio.Task | None = None  # the frame being processed, if any
    loading: asyncio.Task | None = None  # the estimator's rebuild for a stream, if one runs
    # The latest results sent, for a client that resumes after losing some in transit.
    recent_results: deque = field(default_factory=lambda: deque(maxlen=RECENT_RESULTS))

    def expires_at(self, limits: Limits) -> float:
        return min(self.last_active + limits.idle_timeout_s, self.created + limits.absolute_timeout_s)

    def to_proto(self, limits: Limits) -> pb.Session:
        return pb.Session(
            session_id=self.session_id,
            state=pb.Session.CLOSED if self.closed else pb.Session.OPEN,
            cameras=list(self.rig.names),
            hands=[pb.HandSlot(side=h.side, track=h.track) for h in self.hands],
            committed_sequence=self.committed,
            created_unix_s=self.created,
            expires_unix_s=self.expires_at(limits),
        )


@dataclass
class FrameOutcome:
    sequence: int
    poses: object  # FramePoses
    revisions: list  # [(sequence, FramePoses)]


class SessionManager:
    def __init__(
        self, journal: BaseJournal, pool: BaseWorkerPool, limits: Limits, metrics: Metrics, revision_every: int,
        checkpoint_every: int = 0, checkpoint_every_s: float = 0.0, clock: Callable[[], float] = time.monotonic,
    ):
        self.journal = journal
        self.pool = pool
        self.limits = limits
        self.metrics = metrics
        self.revision_every = revision_every
        self.checkpoint_every = checkpoint_every  # frames; 0: not by frames
        self.checkpoint_every_s = checkpoint_every_s  # seconds on ``clock``; 0: not by time
        self.clock = clock
        self.sessions: dict[tuple[str, str], Session] = {}
        self.stream_capacity = limits.stream_capacity(len(pool.workers))
        self.active_streams = 0

    # ---- lifecycle ---------------------------------------------------------------------------

    def _parse_request(self, request: pb.CreateSessionRequest):
        rig = rig_from_proto(request.rig, self.limits.max_cameras, "rig")
        config = config_from_struct(request.config, "config")
        hands = hands_from_proto(request.hands, self.limits.max_hands, "hands")
        if config.bone_lengths is not None and len(config.bone_lengths) != len(hands):
            raise InvalidArgument.of("config.bone_lengths", f"must hold one profile per hand slot ({len(hands)}), got {len(config.bone_lengths)}")
        return rig, config, hands

    async def create(self, principal: str, request: pb.CreateSessionRequest) -> Session:
        session_id = check_session_id(request.session_id, allow_empty=True) or uuid.uuid4().hex
        rig, config, hands = self._parse_request(request)
        if (principal, session_id) in self.sessions:
            raise AlreadyExists(f"session {session_id!r} exists")
        if len(self.sessions) >= self.limits.max_sessions:
            raise QuotaExceeded("sessions", f"the server holds its maximum of {self.limits.max_sessions} open sessions")
        mine = sum(1 for p, _ in self.sessions if p == principal)
        if mine >= self.limits.max_sessions_per_principal:
            raise QuotaExceeded(
                "sessions_per_principal", f"this principal holds its maximum of {self.limits.max_sessions_per_principal} open sessions; close one"
            )
        now = unix_now()
        stored = pb.CreateSessionRequest()
        stored.CopyFrom(request)
        stored.session_id = session_id
        try:
            # The request as sent (its id filled in): a restart rebuilds the session from it.
            await self.journal.create_session(principal, session_id, stored.SerializeToString(), now)
        except JournalConflict:
            raise AlreadyExists(f"session {session_id!r} exists (closed sessions keep their id for a while)") from None
        session = Session(principal, session_id, rig, config, hands, now, now, self.pool.assign())
        self.sessions[(principal, session_id)] = session
        self.metrics.sessions.set(len(self.sessions))
        log.info("session created", extra={"event": "session_created", "principal": principal, "session": session_id, "cameras": len(rig), "worker": session.worker})
        return session

    def get(self, principal: str, session_id: str, field: str = "session_id") -> Session:
        check_session_id(session_id, field)
        session = self.sessions.get((principal, session_id))
        if session is None or session.closed:
            raise NotFound(f"session {session_id!r} not found")
        if unix_now() > session.expires_at(self.limits) and session.stream is None:
            raise NotFound(f"session {session_id!r} expired")
        return session

    async def close(self, principal: str, session_id: str) -> Session:
        session = self.get(principal, session_id)
        await self._close(session)
        return session

    async def _close(self, session: Session) -> None:
        session.closed = True
        self.sessions.pop((session.principal, session.session_id), None)
        self.metrics.sessions.set(len(self.sessions))
        if session.stream is not None:
            self.supersede(session.stream)
        await self.journal.close_session(session.principal, session.session_id)
        async with session.lock:
            if session.loaded_generation == self.pool.generation(session.worker):
                try:
                    await self.pool.close_stream(session.worker, (session.principal, session.session_id))
                except (WorkerLost, WorkerFailure):
                    pass  # its state is gone either way
            session.loaded_generation = None
        self.pool.release(session.worker)
        log.info("session closed", extra={"event": "session_closed", "principal": session.principal, "session": session.session_id})

    async def recover(self) -> int:
        """Sessions from the journal after a restart; their estimators are rebuilt lazily."""
        records = await asyncio.to_thread(self.journal.open_sessions)
        now = unix_now()
        for record in records:
            request = pb.CreateSessionRequest.FromString(record.request)
            try:
                rig, config, hands = self._parse_request(request)
            except (WireError, InvalidArgument) as error:
                # Accepted by a version with looser checks (a rig or config now out of range, a
                # lower limit): left in the journal as it is, for an operator, but not served.
                fields = [v.field for v in getattr(error, "violations", ())]
                log.warning(
                    "session not recovered",
                    extra={"event": "recovery_refused", "principal": record.principal, "session": record.session_id, "fields": fields},
                )
                continue
            session = Session(
                record.principal, record.session_id, rig, config, hands,
                record.created, record.last_active, self.pool.assign(), committed=record.committed,
            )
            if now > session.expires_at(self.limits):
                await self._close(session)
                continue
            self.sessions[(record.principal, record.session_id)] = session
        self.metrics.sessions.set(len(self.sessions))
        if records:
            log.info("sessions recovered", extra={"event": "recovered", "sessions": len(self.sessions)})
        return len(self.sessions)

    async def expire(self) -> int:
        """Close every expired session without a live stream; returns how many."""
        now = unix_now()
        expired = [s for s in self.sessions.values() if now > s.expires_at(self.limits) and s.stream is None]
        for session in expired:
            log.info("session expired", extra={"event": "session_expired", "principal": session.principal, "session": session.session_id})
            await self._close(session)
        return len(expired)

    # ---- the estimator in the worker ----------------------------------------------------------

    def _rebuild(self, session: Session) -> asyncio.Task:
        """The session's estimator made current, as one task that every opener shares.

        A long session's replay can outlast its client's patience; were it cancelled with the
        opener that gave up, each reconnect would start it again and it might never finish.
        """
        if session.loading is None or session.loading.done():

            async def load():
                async with session.lock:
                    await self._ensure_loaded(session)

            session.loading = asyncio.ensure_future(load())
            # Its failure reaches the openers still waiting; if none is, it is not worth a warning.
            session.loading.add_done_callback(lambda task: task.cancelled() or task.exception())
        return session.loading

    async def _restore_checkpoint(self, session: Session, upto: int) -> int:
        """Start the session's estimator in its worker from its newest checkpoint that has seen
        no frame after ``upto``, or afresh; returns the last sequence number it has seen."""
        key = (session.principal, session.session_id)
        checkpoints = self.checkpoint_every or self.checkpoint_every_s
        saved = await asyncio.to_thread(self.journal.checkpoint, *key, upto) if checkpoints else None
        if saved is not None:
            sequence, estimator, kept = saved
            try:
                await self.pool.restore(session.worker, key, session.rig, session.config, session.hands, estimator)
            except (WorkerFailure, ValueError) as failure:  # e.g. written by another version: replay it all
                log.warning("checkpoint not restored", extra={"event": "checkpoint_refused", "session": session.session_id, "error": str(failure)})
            else:
                kept = pickle.loads(kept)
                session.recent_results.extend(kept["recent_results"])
                session.last_time, session.last_frame = kept["last_time"], kept["last_frame"]
                self.metrics.restored_checkpoints.inc()
                return sequence
        await self.pool.open_stream(session.worker, key, session.rig, session.config, session.hands)
        return -1

    async def _save_checkpoint(self, session: Session) -> None:
        """Checkpoint the session's estimator after its last committed frame (session.lock held)."""
        key = (session.principal, session.session_id)
        estimator = await self.pool.checkpoint(session.worker, key)
        kept = pickle.dumps({
            "recent_results": list(session.recent_results),
            "last_time": session.last_time,
            "last_frame": session.last_frame,
        })
        await self.journal.save_checkpoint(*key, session.committed, estimator, kept)

    async def _ensure_loaded(self, session: Session, upto: int | None = None) -> None:
        """Make the session's worker hold its estimator, replaying journaled frames up to
        ``upto`` (default: every committed frame). Call with session.lock held.

        A journaled frame whose replay raises (written by an older version, say) must not make
        the session unopenable: it is logged, counted and skipped, and as adding it may have
        left part of it in the estimator, the estimator is rebuilt once more without it."""
        generation = self.pool.generation(session.worker)
        if session.loaded_generation == generation:
            return
        upto = session.committed if upto is None else upto
        skipped: set[int] = set()
        while True:
            try:
                replayed = await self._replay(session, upto, skipped)
                break
            except FrameFailure as failure:
                if failure.sequence in skipped:  # it was not sent: the failure is not the frame's
                    raise
                skipped.add(failure.sequence)
                self._skipped_in_replay(session, failure.sequence, f"{failure.type_name}: {failure.message}")
        session.loaded_generation = generation
        session.checkpointed_at = self.clock()
        if replayed:
            log.info("session replayed", extra={"event": "replayed", "session": session.session_id, "frames": replayed})

    async def _replay(self, session: Session, upto: int, skipped: set[int]) -> int:
        """Start the estimator from the newest checkpoint and add the journaled frames after it up
        to ``upto``, leaving out ``skipped`` (and adding to it the frames that no longer parse);
        returns how many frames were added."""
        key = (session.principal, session.session_id)
        session.recent_results.clear()
        after = await self._restore_checkpoint(session, upto)
        # Sequence numbers have no gaps, so the last RECENT_RESULTS of them are the frames whose
        # results are kept: a client resuming after a restart gets them.
        keep_from = upto - RECENT_RESULTS + 1
        replayed = 0
        while rows := await asyncio.to_thread(self.journal.frames, *key, after, upto, REPLAY_BATCH):
            after = rows[-1][0]
            batch = []
            for sequence, data in rows:
                if sequence in skipped:
                    continue
                try:
                    frame = frame_from_proto(pb.Frame.FromString(data), session.rig, session.hands, "journal")
                except (DecodeError, WireError) as error:
                    skipped.add(sequence)
                    self._skipped_in_replay(session, sequence, str(error))
                    continue
                session.last_time, session.last_frame = frame.time, frame.frame
                batch.append((sequence, frame))
            replayed += len(batch)
            # Results travel back only for the frames whose results are kept.
            old = [item for item in batch if item[0] < keep_from]
            recent = batch[len(old):]
            if old:
                await self.pool.add_frames(session.worker, key, old, revision_every=self.revision_every, want_results=False)
            if recent:
                results = await self.pool.add_frames(session.worker, key, recent, revision_every=self.revision_every, want_results=True)
                session.recent_results.extend((sequence, poses) for sequence, poses, _ in results)
            self.metrics.replayed_frames.inc(len(batch))
        return replayed

    def _skipped_in_replay(self, session: Session, sequence: int, error: str) -> None:
        self.metrics.skipped_replay_frames.inc()
        log.error(
            "journaled frame skipped",
            extra={"event": "replay_skipped", "session": session.session_id, "sequence": sequence, "error": error},
        )

    # ---- streams ----------------------------------------------------------------------------

    async def open_stream(self, session: Session) -> StreamLease:
        previous = session.stream
        if previous is None and self.active_streams >= self.stream_capacity:
            raise QuotaExceeded(
                "streams", f"the server holds {self.stream_capacity} live streams, its capacity; retry later or elsewhere"
            )
        # Claim the session before the first await: two opens racing must not both hold it
        # (their frames would interleave), nor both pass the capacity check.
        lease = StreamLease(session, accepted=-1, last_time=-math.inf, last_frame=-math.inf)
        session.stream = lease
        if previous is None:
            self.active_streams += 1
            self.metrics.streams.set(self.active_streams)
        try:
            if previous is not None:
                self.supersede(previous)
                await previous.done.wait()
            if session.pending is not None and not session.pending.done():
                # A frame of a stream that died mid-frame is finishing: start after it.
                await asyncio.wait({session.pending})
            await asyncio.shield(self._rebuild(session))
        except BaseException:
            self.end_stream(lease)  # the opener gave up (cancelled, replay failed): free the slot
            raise
        lease.accepted, lease.last_time, lease.last_frame = session.committed, session.last_time, session.last_frame
        return lease

    def supersede(self, lease: StreamLease) -> None:
        if not lease.superseded:
            lease.superseded = True
            lease.wake.put_nowait(("superseded",))

    def end_stream(self, lease: StreamLease) -> None:
        session = lease.session
        if session.stream is lease:
            session.stream = None
            self.active_streams -= 1
            self.metrics.streams.set(self.active_streams)
        lease.done.set()

    def accept_frame(self, lease: StreamLease, message: pb.Frame, field: str) -> tuple[str, FrameDetections | None]:
        """Check a streamed frame before it is queued: ("duplicate", None) for a sequence number
        already accepted, ("new", detections) for the next one; raise for anything else."""
        expected = lease.accepted + 1
        if 0 <= message.sequence < expected:
            return "duplicate", None
        session = lease.session
        frame = next_frame_from_proto(message, expected, lease.last_time, lease.last_frame, session.rig, session.hands, field)
        lease.accepted, lease.last_time, lease.last_frame = message.sequence, frame.time, frame.frame
        return "new", frame

    async def process_frame(self, lease: StreamLease, message: pb.Frame, frame: FrameDetections) -> FrameOutcome:
        """Journal the frame and estimate it (concurrently); returns once both are done.

        Shielded: a stream cancelled mid-frame (its connection dropped) must not leave the
        estimator a frame ahead of session.committed, or the client's resend would be
        estimated twice. The frame finishes; the reconnecting stream waits on session.lock.
        """
        task = asyncio.ensure_future(self._process_frame(lease, message, frame))
        lease.session.pending = task
        return await asyncio.shield(task)

    async def _process_frame(self, lease: StreamLease, message: pb.Frame, frame: FrameDetections) -> FrameOutcome:
        session = lease.session
        key = (session.principal, session.session_id)
        sequence = message.sequence
        async with session.lock:
            await self._ensure_loaded(session)
            tick = time.perf_counter()

            async def journal():
                await self.journal.append(session.principal, session.session_id, sequence, message.SerializeToString(), unix_now())
                self.metrics.journal_latency.observe(time.perf_counter() - tick)

            estimate = asyncio.ensure_future(
                self.pool.add_frames(session.worker, key, [(sequence, frame)], revision_every=self.revision_every, want_results=True)
            )
            journal_error = None
            try:
                await journal()
            except Exception as error:  # noqa: BLE001 - re-raised below, once the estimate is settled
                journal_error = error
            try:
                try:
                    results = await estimate
                except WorkerLost:
                    # The worker died: rebuild from the journal (this frame excluded) and retry.
                    self.metrics.worker_restarts.inc()
                    session.loaded_generation = None
                    await self._ensure_loaded(session, upto=sequence - 1)
                    results = await self.pool.add_frames(session.worker, key, [(sequence, frame)], revision_every=self.revision_every, want_results=True)
            except Exception:  # noqa: BLE001 - re-raised: the client gets INTERNAL with an incident id
                await self._refuse(session, sequence)
                raise
            if journal_error is not None:
                # The estimator has seen a frame the journal lacks: rebuild it before the next.
                session.loaded_generation = None
                log.error("journal append failed", extra={"event": "journal_error", "session": session.session_id, "error": str(journal_error)})
                raise Unavailable("the frame could not be journaled; it was not acknowledged, send it again") from None
            session.committed = sequence
            session.last_time, session.last_frame = frame.time, frame.frame
            session.last_active = unix_now()
            _, poses, revisions = results[0]
            self.metrics.solver_failures.inc(len(poses.solver_failed_hands))
            # Kept here, inside the shielded part: a result computed for a stream that died is
            # still there for the client that resumes.
            session.recent_results.append((sequence, poses))
            if self._checkpoint_due(session, sequence):
                session.checkpointed_at = self.clock()
                try:
                    await self._save_checkpoint(session)
                except Exception as error:  # noqa: BLE001 - the frame is durable; a checkpoint is an optimisation
                    log.warning("checkpoint failed", extra={"event": "checkpoint_error", "session": session.session_id, "error": str(error)})
        return FrameOutcome(sequence, poses, revisions)

    async def _refuse(self, session: Session, sequence: int) -> None:
        """The frame's estimate raised (a bug, or a worker that died on it twice). It was never
        acknowledged, so it leaves the journal: a restart must neither replay it nor count it as
        committed. The worker's state for the session may hold part of it: it is rebuilt from
        the checkpoint and the journal before the next frame."""
        session.loaded_generation = None
        self.metrics.refused_frames.inc()
        log.error("frame refused", extra={"event": "frame_refused", "session": session.session_id, "sequence": sequence})
        try:
            await self.journal.discard(session.principal, session.session_id, sequence)
        except Exception as error:  # noqa: BLE001 - still journaled: a replay that fails on it skips it
            log.error("journal discard failed", extra={"event": "journal_error", "session": session.session_id, "error": str(error)})

    def _checkpoint_due(self, session: Session, sequence: int) -> bool:
        """Every checkpoint_every frames, and checkpoint_every_s after the last checkpoint (or
        the estimator's load): a restart then replays at most that many frames or seconds."""
        by_frames = self.checkpoint_every and (sequence + 1) % self.checkpoint_every == 0
        by_time = self.checkpoint_every_s and self.clock() - session.checkpointed_at >= self.checkpoint_every_s
        return bool(by_frames or by_time)

    # ---- batch smoothing --------------------------------------------------------------------

    async def smooth(self, session: Session, detections, method: str, deadline_unix_s: float | None, on_progress):
        try:
            poses = await self.pool.smooth(session.worker, session.rig, session.config, detections, method, deadline_unix_s, on_progress)
        except DeadlineExceeded:
            self.metrics.abandoned_solves.labels("deadline").inc()
            raise
        except ValueError as error:  # ConfigError too: input the estimators refuse
            raise InvalidArgument.of("chunk", str(error)) from None
        except WorkerLost:
            self.metrics.worker_restarts.inc()
            session.loaded_generation = None
            raise Unavailable("the worker solving this sequence died; the session is intact, retry") from None
        session.last_active = unix_now()
        self.metrics.smoothed_frames.inc(len(detections))
        return poses
