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

A stream is admitted where a worker has room for it (service/load.py): a session whose worker
is full moves, by checkpoint, to one that is not, and when none has room the stream is refused.
A live stream that falls behind skips to its newest frame; the frames it skips are journaled,
acknowledged and marked in the journal, so that a replay skips them too.

The motion metrics of a session's results so far (:meth:`SessionManager.kinematics`) are computed
in its worker, from the last workers.KINEMATICS_FRAMES frames' estimates that the worker keeps
(in its checkpoints too, so a restart or a move rebuilds the same span).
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
from handgraph.estimators.association import FrameObservations
from handgraph.estimators.camera import Rig
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.kinematics import KinematicsConfig, KinematicsError
from handgraph.estimators.multiperson import config_for_hands
from handgraph.estimators.types import FrameDetections, HandSlot, Poses
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import (
    InvalidFields,
    KinematicsSpan,
    OverLimit,
    WireError,
    association_hands,
    check_session_id,
    config_from_struct,
    frame_from_proto,
    hands_from_proto,
    hands_to_proto,
    next_frame_from_proto,
    next_observations_from_proto,
    observations_from_proto,
    rig_from_proto,
)

from .config import Limits
from .errors import (
    AlreadyExists,
    DeadlineExceeded,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    QuotaExceeded,
    Unavailable,
)
from .journal import BaseJournal, JournalConflict, unix_now
from .load import StreamLoad, place
from .metrics import Metrics
from .workers import BaseWorkerPool, FrameFailure, WorkerFailure, WorkerLost

log = logging.getLogger("handgraph.service")

# Results a session keeps for resuming clients: a queue's worth beyond the in-flight frames.
RECENT_RESULTS = 256
# Frames per replay request: large enough to amortise the round trip, small enough to pickle fast.
REPLAY_BATCH = 256


@dataclass(eq=False)
class StreamLease:
    """One stream's hold on its session. A newer stream supersedes it (a client that
    reconnects before the server has noticed the old connection drop)."""

    session: Session
    accepted: int  # the highest sequence number accepted into processing
    last_time: float
    last_frame: float
    worker: int  # where its load is counted: its session's worker once the stream is open
    live: bool = True  # a live stream skips frames when behind; an Append stream never does
    load: StreamLoad = field(default_factory=StreamLoad)
    skipped: int = 0  # frames acknowledged without an estimate, this stream's so far
    superseded: bool = False
    wake: asyncio.Queue = field(default_factory=asyncio.Queue)  # the stream's work items
    # Items taken from ``wake`` but not yet handled: a live stream looks at them to see its lag.
    backlog: deque = field(default_factory=deque)
    done: asyncio.Event = field(default_factory=asyncio.Event)

    def waiting(self) -> int:
        """Work items received and not yet handled (frames, but for at most the stream's end)."""
        return len(self.backlog) + self.wake.qsize()


@dataclass(eq=False)
class Session:
    principal: str
    session_id: str
    rig: Rig
    config: EstimatorConfig
    hands: tuple[HandSlot, ...] | None  # None: an association session (hands carry no identity)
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

    @property
    def associate(self) -> bool:
        """The hands carry no identity and the server associates them."""
        return self.hands is None

    def read_frame(self, message: pb.Frame, field: str) -> FrameDetections | FrameObservations:
        """A frame of this session's kind: fixed-slot detections, or each view's hands."""
        if self.associate:
            return observations_from_proto(message, self.rig, association_hands(self.config), field)
        return frame_from_proto(message, self.rig, self.hands, field)

    def read_next_frame(
        self, message: pb.Frame, expected: int, last_time: float, last_frame: float, field: str, need_sides: bool = False
    ) -> FrameDetections | FrameObservations:
        """:meth:`read_frame` for the frame that must come next (convert.next_frame_from_proto);
        ``need_sides``: an association session's hands must all name their side."""
        if self.associate:
            max_hands = association_hands(self.config)
            return next_observations_from_proto(message, expected, last_time, last_frame, self.rig, max_hands, field, need_sides)
        return next_frame_from_proto(message, expected, last_time, last_frame, self.rig, self.hands, field)

    def expires_at(self, limits: Limits) -> float:
        return min(self.last_active + limits.idle_timeout_s, self.created + limits.absolute_timeout_s)

    def to_proto(self, limits: Limits) -> pb.Session:
        return pb.Session(
            session_id=self.session_id,
            state=pb.Session.CLOSED if self.closed else pb.Session.OPEN,
            cameras=list(self.rig.names),
            hands=hands_to_proto(self.hands or ()),
            committed_sequence=self.committed,
            created_unix_s=self.created,
            expires_unix_s=self.expires_at(limits),
            associate=self.associate,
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
        replica: str = "",
    ):
        """replica: this server's name among several (ServerConfig.replica_name); its session
        ids begin with it and a dot. Empty: a server run alone, ids as the client gives them."""
        self.journal = journal
        self.pool = pool
        self.limits = limits
        self.metrics = metrics
        self.revision_every = revision_every
        self.checkpoint_every = checkpoint_every  # frames; 0: not by frames
        self.checkpoint_every_s = checkpoint_every_s  # seconds on ``clock``; 0: not by time
        self.clock = clock
        self.replica = replica
        self.sessions: dict[tuple[str, str], Session] = {}
        self.stream_capacity = limits.stream_capacity(len(pool.workers))
        self.active_streams = 0
        for worker in pool.workers:
            metrics.worker_utilisation.labels(str(worker.index)).set_function(
                lambda load=worker.load: load.utilisation(limits.new_stream_load)
            )

    # ---- lifecycle ---------------------------------------------------------------------------

    def _parse_request(self, request: pb.CreateSessionRequest):
        rig = rig_from_proto(request.rig, self.limits.max_cameras, "rig")
        config = config_from_struct(request.config, "config")
        if request.associate:
            self._check_association(request, config)
            return rig, config, None
        hands = hands_from_proto(request.hands, self.limits.max_hands, "hands")
        if config.bone_lengths is not None and len(config.bone_lengths) != len(hands):
            raise InvalidArgument.of("config.bone_lengths", f"must hold one profile per hand slot ({len(hands)}), got {len(config.bone_lengths)}")
        return rig, config, hands

    def _check_association(self, request: pb.CreateSessionRequest, config: EstimatorConfig) -> None:
        """An association session has no hand slots (one hand profile, if any, serves every
        hand), and its people are within the limit."""
        if request.hands:
            raise InvalidFields.of("hands", "must be empty in an association session (associate = true): the server finds the hands")
        try:
            config_for_hands(config, 1)
        except ValueError as error:
            raise InvalidArgument.of("config.bone_lengths", str(error)) from None
        if config.max_people > self.limits.max_people:
            raise OverLimit("people_per_session", f"at most {self.limits.max_people} people per session (config.max_people), got {config.max_people}")

    async def create(self, principal: str, request: pb.CreateSessionRequest) -> Session:
        session_id = self._new_session_id(request.session_id)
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

    def _new_session_id(self, requested: str) -> str:
        """The client's id for a new session, or a fresh one. On a named replica it begins with
        the replica's name and a dot: the client routes every later call by it."""
        session_id = check_session_id(requested, allow_empty=True)
        if not self.replica:
            return session_id or uuid.uuid4().hex
        if not session_id:
            return f"{self.replica}.{uuid.uuid4().hex}"
        if not session_id.startswith(f"{self.replica}."):
            raise InvalidFields.of(
                "session_id", f"must begin with {self.replica + '.'!r} on replica {self.replica!r} (or be empty), got {session_id!r}"
            )
        return session_id

    def get(self, principal: str, session_id: str, field: str = "session_id") -> Session:
        check_session_id(session_id, field)
        session = self.sessions.get((principal, session_id))
        if session is None or session.closed:
            if self.replica and not session_id.startswith(f"{self.replica}."):
                raise NotFound(f"session {session_id!r} not found: this is replica {self.replica!r}, whose session ids begin {self.replica + '.'!r}")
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
        unroutable = [session_id for _, session_id in self.sessions if self.replica and not session_id.startswith(f"{self.replica}.")]
        if unroutable:
            # Served, but a client routing by id sends their calls elsewhere: the journal was
            # written under another name (or none). A replica keeps its name with its journal.
            log.warning(
                "sessions of another replica name", extra={"event": "unroutable_sessions", "replica": self.replica, "sessions": len(unroutable)}
            )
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
        unreplayable: set[int] = set()
        while True:
            try:
                replayed = await self._replay(session, upto, unreplayable)
                break
            except FrameFailure as failure:
                if failure.sequence in unreplayable:  # it was not sent: the failure is not the frame's
                    raise
                unreplayable.add(failure.sequence)
                self._skipped_in_replay(session, failure.sequence, f"{failure.type_name}: {failure.message}")
        session.loaded_generation = generation
        session.checkpointed_at = self.clock()
        if replayed:
            log.info("session replayed", extra={"event": "replayed", "session": session.session_id, "frames": replayed})

    async def _replay(self, session: Session, upto: int, unreplayable: set[int]) -> int:
        """Start the estimator from the newest checkpoint and add the journaled frames after it up
        to ``upto``, leaving out ``unreplayable`` (and adding to it the frames that no longer parse)
        and the frames the live stream skipped;
        returns how many frames were added."""
        key = (session.principal, session.session_id)
        session.recent_results.clear()
        after = await self._restore_checkpoint(session, upto)
        # Journaled and acknowledged while the live stream was behind, never estimated.
        skipped_live = await asyncio.to_thread(self.journal.skipped, *key, after, upto)
        # Sequence numbers have no gaps, so the last RECENT_RESULTS of them are the frames whose
        # results are kept: a client resuming after a restart gets them.
        keep_from = upto - RECENT_RESULTS + 1
        replayed = 0
        while rows := await asyncio.to_thread(self.journal.frames, *key, after, upto, REPLAY_BATCH):
            after = rows[-1][0]
            batch = []
            for sequence, data in rows:
                if sequence in unreplayable:
                    continue
                try:
                    frame = session.read_frame(pb.Frame.FromString(data), "journal")
                except (DecodeError, WireError) as error:
                    unreplayable.add(sequence)
                    self._skipped_in_replay(session, sequence, str(error))
                    continue
                session.last_time, session.last_frame = frame.time, frame.frame
                if sequence not in skipped_live:  # the live stream skipped it: so does the replay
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

    def _admit(self, session: Session) -> int:
        """The worker a new stream of ``session`` goes to, or QuotaExceeded (at once, no await)."""
        if self.active_streams >= self.stream_capacity:
            raise QuotaExceeded(
                "streams", f"the server holds {self.stream_capacity} live streams, its capacity; retry later or elsewhere"
            )
        loads = [worker.load for worker in self.pool.workers]
        prior, target = self.limits.new_stream_load, self.limits.worker_utilisation
        worker = place(loads, session.worker, prior, target)
        if worker is None:
            least = min(load.utilisation(prior) for load in loads)
            raise QuotaExceeded(
                "streams",
                f"no worker has room for another live stream (the least busy is at {least:.0%} of its time, "
                f"the target {target:.0%}); retry later or elsewhere",
            )
        return worker

    async def open_stream(self, session: Session, live: bool = True) -> StreamLease:
        previous = session.stream
        key = (session.principal, session.session_id)
        # A reconnect keeps its stream's place and measured load; a new stream must find room.
        worker = self._admit(session) if previous is None else previous.worker
        # Claim the session and the worker's room before the first await: two opens racing must
        # not both hold the session (their frames would interleave), nor both take the room.
        lease = StreamLease(
            session, accepted=-1, last_time=-math.inf, last_frame=-math.inf, worker=worker, live=live,
            load=previous.load if previous is not None else StreamLoad(),
        )
        session.stream = lease
        self.pool.workers[worker].load.streams[key] = lease.load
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
            if worker != session.worker:
                await asyncio.shield(self._move(session, worker))
            await asyncio.shield(self._rebuild(session))
        except BaseException:
            self.end_stream(lease)  # the opener gave up (cancelled, replay failed): free the slot
            raise
        lease.accepted, lease.last_time, lease.last_frame = session.committed, session.last_time, session.last_frame
        return lease

    async def _move(self, session: Session, target: int) -> None:
        """Pin the session to worker ``target``, its estimator moved there by checkpoint (the
        numbers go on bit-identical); if that fails it is rebuilt there from the journal."""
        async with session.lock:
            source = session.worker
            if source == target:
                return  # a racing opener moved it already
            key = (session.principal, session.session_id)
            state = None
            if session.loaded_generation == self.pool.generation(source):
                try:
                    state = await self.pool.checkpoint(source, key)
                    await self.pool.close_stream(source, key)
                except (WorkerLost, WorkerFailure):
                    state = None  # its state is gone with the worker: the journal has it
            session.worker, session.loaded_generation = target, None
            self.pool.move(source, target)
            if state is not None:
                try:
                    await self.pool.restore(target, key, session.rig, session.config, session.hands, state)
                    session.loaded_generation = self.pool.generation(target)
                except (WorkerLost, WorkerFailure, ValueError) as failure:
                    log.warning("move by checkpoint failed", extra={"event": "move_refused", "session": session.session_id, "error": str(failure)})
            self.metrics.moved_sessions.inc()
            log.info("session moved", extra={"event": "session_moved", "session": session.session_id, "worker": target, "from": source})

    def supersede(self, lease: StreamLease) -> None:
        if not lease.superseded:
            lease.superseded = True
            lease.wake.put_nowait(("superseded",))

    def end_stream(self, lease: StreamLease) -> None:
        session = lease.session
        if session.stream is lease:
            session.stream = None
            self.pool.workers[lease.worker].load.remove((session.principal, session.session_id), lease.load)
            self.active_streams -= 1
            self.metrics.streams.set(self.active_streams)
        lease.done.set()

    def accept_frame(self, lease: StreamLease, message: pb.Frame, field: str) -> tuple[str, FrameDetections | FrameObservations | None]:
        """Check a streamed frame before it is queued: ("duplicate", None) for a sequence number
        already accepted, ("new", detections) for the next one; raise for anything else."""
        expected = lease.accepted + 1
        if 0 <= message.sequence < expected:
            return "duplicate", None
        session = lease.session
        frame = session.read_next_frame(message, expected, lease.last_time, lease.last_frame, field)
        lease.accepted, lease.last_time, lease.last_frame = message.sequence, frame.time, frame.frame
        lease.load.arrived(frame.time)
        return "new", frame

    async def next_work(self, lease: StreamLease) -> tuple[tuple, list]:
        """The stream's next work item, and the frame items skipped to reach it.

        A live stream with more than ``max_lag_frames`` frames waiting behind the next one has
        fallen behind: it goes on with the newest of them and skips the others (see
        :meth:`skip_frames`), so that its answers are about now, not about the past.
        """
        item = lease.backlog.popleft() if lease.backlog else await lease.wake.get()
        while not lease.wake.empty():
            lease.backlog.append(lease.wake.get_nowait())
        if item[0] != "frame" or not lease.live:
            return item, []
        behind = 0
        for queued in lease.backlog:
            if queued[0] != "frame":
                break
            behind += 1
        self.metrics.stream_lag.observe(behind)
        if behind <= self.limits.max_lag_frames:
            return item, []
        skipped = [item] + [lease.backlog.popleft() for _ in range(behind - 1)]
        return lease.backlog.popleft(), skipped

    async def skip_frames(self, lease: StreamLease, messages: list[pb.Frame], frames: list[FrameDetections]) -> None:
        """Journal and commit frames without estimating them: the estimator treats the gap as
        time passing. Marked skipped in the journal, so a replay leaves them out too and
        rebuilds the same state. Shielded like :meth:`process_frame`."""
        task = asyncio.ensure_future(self._skip_frames(lease, messages, frames))
        lease.session.pending = task
        await asyncio.shield(task)

    async def _skip_frames(self, lease: StreamLease, messages: list[pb.Frame], frames: list[FrameDetections]) -> None:
        session = lease.session
        key = (session.principal, session.session_id)
        sequences = [message.sequence for message in messages]
        async with session.lock:
            now = unix_now()
            try:
                await asyncio.gather(*(self.journal.append(*key, m.sequence, m.SerializeToString(), now) for m in messages))
                # After the frames: a crash between the two leaves frames never acknowledged,
                # which a replay then estimates (the state the journal describes).
                await self.journal.mark_skipped(*key, sequences)
            except Exception as error:  # noqa: BLE001 - the frames are not acknowledged: the client resends them
                log.error("journal append failed", extra={"event": "journal_error", "session": session.session_id, "error": str(error)})
                raise Unavailable("the frames could not be journaled; they were not acknowledged, send them again") from None
            session.committed = sequences[-1]
            session.last_time, session.last_frame = frames[-1].time, frames[-1].frame
            session.last_active = now
        lease.skipped += len(sequences)
        self.metrics.skipped_frames.inc(len(sequences))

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

    async def smooth(
        self, session: Session, detections, method: str, deadline_unix_s: float | None, on_progress,
        kinematics: KinematicsConfig | None = None,
    ) -> tuple[Poses, KinematicsSpan | None]:
        """The sequence solved in the session's worker, and its motion metrics where
        ``kinematics`` asks for them (computed there too)."""
        try:
            poses, metrics = await self.pool.smooth(
                session.worker, session.rig, session.config, detections, method, deadline_unix_s, on_progress, kinematics
            )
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
        return poses, metrics

    # ---- motion metrics ---------------------------------------------------------------------

    async def kinematics(self, session: Session, since_s: float | None, config: KinematicsConfig) -> KinematicsSpan:
        """The motion metrics of the session's committed results (from ``since_s`` on), from
        the frames its worker keeps; FailedPrecondition where there are too few of them."""
        key = (session.principal, session.session_id)
        async with session.lock:  # after the frame in progress, on the estimator it left
            await self._ensure_loaded(session)
            try:
                span = await self.pool.kinematics(session.worker, key, session.hands, since_s, config)  # hands None: associating
            except WorkerLost:
                self.metrics.worker_restarts.inc()
                session.loaded_generation = None
                raise Unavailable("the worker holding this session died; the session is intact, retry") from None
            except KinematicsError as error:
                raise FailedPrecondition("KINEMATICS", "frames", str(error)) from None
        session.last_active = unix_now()
        return span
