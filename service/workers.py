"""Worker processes that hold the sessions' estimators and do all GTSAM work.

GTSAM holds the Python GIL while it solves (measured: another thread gets ~2% of its normal rate during a solve), so
no solve may run in the server's process: acknowledgements and health checks would stall. Each
session is pinned to one worker, which keeps its smoother between frames (an IncrementalSmoother
for a session's fixed hand slots, an AssociatingSmoother where the server associates the hands:
``hands`` None in the protocol); a worker
runs one request at a time, so requests to it are sent from one thread per worker, in order.

If a worker dies (a crash inside GTSAM, the OOM killer), the pool starts a new one and bumps
its generation; sessions pinned to it notice the new generation and are rebuilt from their
checkpoint and journal (sessions.py), so no acknowledged frame is lost with the process.

The pool's methods are the protocol (open_stream, add_frames, checkpoint, restore,
close_stream, smooth, kinematics). An exception raised in a worker comes back as itself when its type is
in :data:`CROSSING`, and as a :class:`WorkerFailure` naming its type otherwise.
:class:`InlineWorkerPool` serves the same protocol from threads of this process, for tests.
"""

from __future__ import annotations

import asyncio
import dataclasses
import multiprocessing
import os
import pickle
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from handgraph.estimators.association import FrameObservations
from handgraph.estimators.camera import Rig
from handgraph.estimators.config import ConfigError, EstimatorConfig
from handgraph.estimators.kinematics import Kinematics, KinematicsConfig, KinematicsError
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import Detections, FrameDetections, FramePoses, HandSlot, Poses
from handgraph.v1.convert import KinematicsSpan

from .errors import DeadlineExceeded
from .load import WorkerLoad
from .memory import release_freed_memory

# Frames whose revised estimate moved less than this (max over joints, metres) are not re-sent:
# iSAM2 revisions with the constant-position model are mostly under 0.3 mm (4 cameras, 2 px).
REVISION_TOLERANCE_M = 0.0002
# Committed frames a stream keeps for its motion metrics (GetKinematics): 2 minutes at 30 fps,
# ~0.3 kB per hand and frame (float32 joints, as sent), so ~2 MiB for two hands, in memory and
# in each checkpoint. Older frames drop out: the metrics so far cover at most this many frames.
KINEMATICS_FRAMES = 3600


class WorkerLost(Exception):
    """The worker process died while (or before) handling a request."""


class WorkerFailure(Exception):
    """The worker raised an exception whose type does not cross (see :data:`CROSSING`);
    ``type_name`` is that type's name, for the logs."""

    def __init__(self, type_name: str, message: str):
        super().__init__(f"{type_name}: {message}")
        self.type_name, self.message = type_name, message

    def __reduce__(self):
        return WorkerFailure, (self.type_name, self.message)


class FrameFailure(WorkerFailure):
    """Adding the frame of sequence number ``sequence`` raised (a bug: the estimator answers
    its own numerical failures with an empty estimate); the stream's state may have taken part
    of the frame, so it must be rebuilt without it."""

    def __init__(self, sequence: int, type_name: str, message: str):
        super().__init__(type_name, message)
        self.sequence = sequence

    def __reduce__(self):
        return FrameFailure, (self.sequence, self.type_name, self.message)


# The exception types a worker's caller handles by type (a solve past its deadline, input the
# estimators refuse, a frame that could not be added); they are picklable, so they cross the
# pipe as themselves. Exact types: a subclass is a different failure, which arrives as a
# WorkerFailure.
CROSSING = (DeadlineExceeded, ValueError, ConfigError, KinematicsError, FrameFailure)


def crossing(error: Exception) -> Exception:
    """``error`` as the worker's caller receives it."""
    if type(error) in CROSSING:
        return error
    return WorkerFailure(type(error).__name__, str(error))


StreamKey = tuple[str, str]  # (principal, session id)


# ---- the worker's state: in a worker process, or in-process for tests -------------------------


@dataclass
class _StreamState:
    smoother: Any
    # sequence number of each frame still in the smoother's window, by frame time
    sequence_by_time: dict = field(default_factory=dict)
    sent: dict = field(default_factory=dict)  # sequence -> {hand slot: joints [21, 3] last sent}
    frames_since_revision: int = 0
    # Each added frame's first estimate, as sent (joints float32; its covariances too where the
    # config computes them), for the motion metrics: the last KINEMATICS_FRAMES of them.
    committed: deque = field(default_factory=lambda: deque(maxlen=KINEMATICS_FRAMES))


class WorkerState:
    """The streams' estimators held by one worker, and the requests it serves (one at a time)."""

    OPERATIONS = frozenset({"open_stream", "checkpoint", "restore", "close_stream", "add_frames", "smooth", "kinematics"})
    # After these, what the request held (a stream's estimator, a batch solve) is freed: its
    # pages go back to the system (service/memory.py) rather than stay resident in this process.
    FREEING = frozenset({"close_stream", "smooth"})

    def __init__(self, send_progress: Callable[[int], None]):
        self.streams: dict[StreamKey, _StreamState] = {}
        self.send_progress = send_progress

    def open_stream(self, key: StreamKey, rig: Rig, config: EstimatorConfig, hands: tuple[HandSlot, ...] | None) -> None:
        """A new stream's estimator: for ``hands`` (fixed slots), or associating (None)."""
        if hands is None:
            from handgraph.estimators.multiperson import AssociatingSmoother

            self.streams[key] = _StreamState(AssociatingSmoother(rig, config))
        else:
            from handgraph.estimators.incremental import IncrementalSmoother

            self.streams[key] = _StreamState(IncrementalSmoother(rig, config, hands))

    def checkpoint(self, key: StreamKey) -> bytes:
        """The stream's state as bytes: the smoother's checkpoint, the revision bookkeeping and
        the frames kept for the motion metrics."""
        state = self.streams[key]
        return pickle.dumps((state.smoother.checkpoint(), state.sequence_by_time, state.frames_since_revision, list(state.committed)))

    def restore(self, key: StreamKey, rig: Rig, config: EstimatorConfig, hands: tuple[HandSlot, ...] | None, checkpoint: bytes) -> None:
        """Hold the stream's estimator as :meth:`checkpoint` saved it."""
        smoother, sequence_by_time, frames_since_revision, committed = pickle.loads(checkpoint)
        if hands is None:
            from handgraph.estimators.multiperson import AssociatingSmoother

            restored = AssociatingSmoother.restore(rig, config, smoother)
        else:
            from handgraph.estimators.incremental import IncrementalSmoother

            restored = IncrementalSmoother.restore(rig, config, hands, smoother)
        # An association stream checkpointed before its frames were kept for the metrics has None.
        kept = deque(committed or (), maxlen=KINEMATICS_FRAMES)
        self.streams[key] = _StreamState(restored, sequence_by_time, frames_since_revision=frames_since_revision, committed=kept)

    def close_stream(self, key: StreamKey) -> bool:
        return self.streams.pop(key, None) is not None

    def add_frames(self, key: StreamKey, frames: list[tuple[int, FrameDetections | FrameObservations]], revision_every: int, want_results: bool) -> list:
        """Add frames [(sequence, FrameDetections, or FrameObservations where the stream
        associates)] in order; return, for each, (sequence,
        FramePoses, revisions [(sequence, FramePoses)]), or nothing without ``want_results``.
        A frame that raises stops the request with a :class:`FrameFailure` naming it."""
        state = self.streams[key]
        # No hand re-roots later than 2 windows back, so older frames can no longer be revised.
        revisable = 2 * state.smoother.config.incremental_window + revision_every
        out = []
        for sequence, frame in frames:
            try:
                poses = state.smoother.add(frame)
            except Exception as error:  # noqa: BLE001 - the caller drops this stream's state
                raise FrameFailure(sequence, type(error).__name__, str(error)) from error
            state.sequence_by_time[frame.time] = sequence
            state.committed.append(_as_sent(poses))
            while len(state.sequence_by_time) > revisable:  # oldest first: dicts keep order
                state.sent.pop(state.sequence_by_time.pop(next(iter(state.sequence_by_time))), None)
            revisions = []
            state.frames_since_revision += 1
            if revision_every and state.frames_since_revision >= revision_every:
                state.frames_since_revision = 0
                revisions = self._revisions(state, exclude=sequence) if want_results else []
            if want_results:
                state.sent[sequence] = _by_hand(poses)
                out.append((sequence, poses, revisions))
        return out

    def _revisions(self, state: _StreamState, exclude: int) -> list:
        """The window's frames whose estimate moved since it was last sent."""
        revised = []
        for poses in state.smoother.window_estimates():
            sequence = state.sequence_by_time.get(poses.time)
            if sequence is None or sequence == exclude:
                continue
            if _revised(state.sent.get(sequence), poses):
                revised.append((sequence, poses))
                state.sent.setdefault(sequence, {}).update(_by_hand(poses))
        return revised

    def smooth(
        self, rig: Rig, config: EstimatorConfig, detections: Detections, method: str, deadline_unix_s: float | None,
        kinematics: KinematicsConfig | None = None,
    ) -> tuple[Poses, KinematicsSpan | None]:
        """The whole sequence estimated by ``method``, and its motion metrics where
        ``kinematics`` asks for them; progress is sent as frames are done, and the solve is
        given up (DeadlineExceeded) at the first step after the deadline. Poses the metrics
        refuse (too few frames) still return, the refusal a note of the metrics."""
        from handgraph.estimators.methods import estimate

        def progress(done: int):
            if deadline_unix_s is not None and time.time() > deadline_unix_s:
                raise DeadlineExceeded("the client's deadline passed during the solve")
            self.send_progress(done)

        poses = estimate(rig, detections, method=method, config=config, progress=progress)
        if kinematics is None:
            return poses, None
        try:
            metrics = _metrics(_as_sent_poses(poses), kinematics)
        except KinematicsError as error:
            metrics = KinematicsSpan(Kinematics([], [f"no motion metrics: {error}"]), len(poses), *_span(poses.times))
        return poses, metrics

    def kinematics(self, key: StreamKey, hands: tuple[HandSlot, ...] | None, since_s: float | None, config: KinematicsConfig) -> KinematicsSpan:
        """The motion metrics of the stream's kept frames (from ``since_s`` on, if given) as
        poses of the session's ``hands``, or, in an association stream (``hands`` None), one slot
        per hand track as :func:`~handgraph.estimators.multiperson.poses_by_track` lays them out;
        KinematicsError where they cannot be computed."""
        kept = [f for f in self.streams[key].committed if since_s is None or f.time >= since_s]
        if hands is None:
            from handgraph.estimators.multiperson import poses_by_track

            return _metrics(poses_by_track([f.as_frame_poses() for f in kept]), config)
        shape = (len(kept), len(hands), NUM_JOINTS)

        def stacked(name):  # an uncertainty field where every kept frame has it (compute_covariance), else None
            values = [getattr(f, name) for f in kept]
            return np.stack(values).astype(np.float64) if kept and all(v is not None for v in values) else None

        poses = Poses(
            frames=[f.frame for f in kept], times=[f.time for f in kept],
            joints=np.stack([f.joints for f in kept]) if kept else np.zeros((*shape, 3)),
            valid=np.stack([f.valid for f in kept]) if kept else np.zeros(shape, dtype=bool),
            views=np.zeros(shape, dtype=np.int64), reprojection_error=np.full(shape, np.nan), hands=hands,
            covariance=stacked("covariance"), lag_covariance=stacked("lag_covariance"), smoothing_bias=stacked("smoothing_bias"),
        )  # fmt: skip
        return _metrics(poses, config)


def _metrics(poses: Poses, config: KinematicsConfig) -> KinematicsSpan:
    from handgraph.estimators.kinematics import kinematics

    return KinematicsSpan(kinematics(poses, config), len(poses), *_span(poses.times))


def _as_sent_poses(poses: Poses) -> Poses:
    """The poses as the wire carries them to the client (joints, covariances, lag covariances and
    smoothing bias float32), so that the metrics are those of the poses the client receives."""

    def rounded(values):
        return None if values is None else values.astype(np.float32).astype(np.float64)

    return dataclasses.replace(
        poses, joints=rounded(poses.joints), covariance=rounded(poses.covariance), lag_covariance=rounded(poses.lag_covariance),
        smoothing_bias=rounded(poses.smoothing_bias),
    )  # fmt: skip


def _span(times: np.ndarray) -> tuple[float, float]:
    """The first and last time, s (NaN for none)."""
    return (float(times[0]), float(times[-1])) if len(times) else (float("nan"), float("nan"))


@dataclass(frozen=True)
class _Kept:
    """A frame's estimate kept for the motion metrics, as the wire carries it to the client
    (joints and covariances float32), so that the metrics are those of the results sent."""

    frame: int
    time: float
    joints: np.ndarray  # [H, 21, 3] float32 m
    valid: np.ndarray  # [H, 21]
    # The frame's hands: an association stream's vary by frame. (A checkpoint written before
    # they were kept has none: only fixed-slot streams kept frames then, and theirs are the
    # session's.)
    hands: tuple[HandSlot, ...] = ()
    # [H, 21, 3, 3] and [H, 21, L, 3, 3] float32 m^2 (L lags as the frame has them: a stream's
    # IncrementalSmoothers give 2) where the config computes them, else None (and in checkpoints
    # written before they were kept)
    covariance: np.ndarray | None = None
    lag_covariance: np.ndarray | None = None
    # [H, 21, 3] float32 m where the frame has one (FramePoses.smoothing_bias: batch's, which a
    # stream's smoothers do not compute today), else None (and in checkpoints before it was kept)
    smoothing_bias: np.ndarray | None = None

    def as_frame_poses(self) -> FramePoses:
        shape = self.valid.shape

        def widened(values):
            return None if values is None else values.astype(np.float64)

        return FramePoses(
            self.frame, self.time, self.joints.astype(np.float64), self.valid, np.zeros(shape, dtype=np.int64), np.full(shape, np.nan), self.hands,
            covariance=widened(self.covariance), lag_covariance=widened(self.lag_covariance), smoothing_bias=widened(self.smoothing_bias),
        )  # fmt: skip


def _as_sent(poses: FramePoses) -> _Kept:
    def rounded(values):
        return None if values is None else values.astype(np.float32)

    return _Kept(
        int(poses.frame), float(poses.time), poses.joints.astype(np.float32), poses.valid.copy(), tuple(poses.hands),
        rounded(poses.covariance), rounded(poses.lag_covariance), rounded(poses.smoothing_bias),
    )  # fmt: skip


def _by_hand(poses) -> dict:
    """{hand slot: joints [21, 3]} of a frame's poses, as sent."""
    return {hand: poses.joints[h].copy() for h, hand in enumerate(poses.hands)}


def _revised(sent: dict | None, poses) -> bool:
    """Whether a frame's estimate differs from what was sent of it ({hand: joints}, or None:
    never sent, replayed): a hand not sent for that frame (an association session's window
    estimate holds the hands whose smoother still has the frame, under their latest identity),
    a joint moved more than REVISION_TOLERANCE_M, or a joint became valid or invalid."""
    if sent is None:
        return True
    for h, hand in enumerate(poses.hands):
        before = sent.get(hand)
        if before is None:
            return True
        moved = np.nanmax(np.abs(poses.joints[h] - before), initial=0.0)
        if moved > REVISION_TOLERANCE_M or not np.array_equal(np.isfinite(before), np.isfinite(poses.joints[h])):
            return True
    return False


def worker_main(conn) -> None:
    # Ctrl-C and SIGTERM are for the server to handle; it stops its workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    state = WorkerState(lambda done: conn.send(("progress", done)))
    conn.send(("ready", os.getpid()))
    while True:
        try:
            op, args = conn.recv()
        except (EOFError, OSError):
            return  # the server went away
        if op == "stop":
            return
        try:
            if op not in WorkerState.OPERATIONS:
                raise ValueError(f"no worker operation {op!r}")
            conn.send(("ok", getattr(state, op)(*args)))
        except Exception as error:  # noqa: BLE001 - reported to the server, which maps it
            conn.send(("error", crossing(error)))
        if op in WorkerState.FREEING:
            args = None  # the request's arrays go before the trim
            release_freed_memory()


# ---- the pools, in the server process -----------------------------------------------------------


class BaseWorkerPool:
    """Workers that hold the sessions' estimators; a session is pinned to one by its index.

    A subclass says how a request reaches a worker (:meth:`_serve`, on the worker's own
    thread); the protocol is here. Each worker's ``load`` is measured here too: the time its
    ``add_frames`` requests take, by stream (service/load.py).
    """

    # each with .index, .generation (bumped when its state is lost), .sessions, .load
    # (WorkerLoad) and .executor (its one thread)
    workers: list

    def assign(self) -> int:
        """Pin a new session to the least loaded worker."""
        worker = min(self.workers, key=lambda w: (w.sessions, w.index))
        worker.sessions += 1
        return worker.index

    def release(self, index: int) -> None:
        self.workers[index].sessions = max(0, self.workers[index].sessions - 1)

    def move(self, source: int, target: int) -> None:
        """Count a session moved from worker ``source`` to ``target``."""
        self.release(source)
        self.workers[target].sessions += 1

    def generation(self, index: int) -> int:
        return self.workers[index].generation

    async def open_stream(self, worker: int, key: StreamKey, rig: Rig, config: EstimatorConfig, hands: tuple[HandSlot, ...] | None) -> None:
        await self._call(worker, "open_stream", (key, rig, config, hands))

    async def restore(self, worker: int, key: StreamKey, rig: Rig, config: EstimatorConfig, hands: tuple[HandSlot, ...] | None, checkpoint: bytes) -> None:
        await self._call(worker, "restore", (key, rig, config, hands, checkpoint))

    async def checkpoint(self, worker: int, key: StreamKey) -> bytes:
        return await self._call(worker, "checkpoint", (key,))

    async def close_stream(self, worker: int, key: StreamKey) -> bool:
        return await self._call(worker, "close_stream", (key,))

    async def add_frames(
        self, worker: int, key: StreamKey, frames: list[tuple[int, FrameDetections | FrameObservations]], *, revision_every: int,
        want_results: bool,
    ) -> list:
        """See :meth:`WorkerState.add_frames`; the time it took counts in the stream's load."""
        results, seconds = await self._timed_call(worker, "add_frames", (key, frames, revision_every, want_results))
        self.workers[worker].load.observe(key, len(frames), seconds)
        return results

    async def smooth(
        self, worker: int, rig: Rig, config: EstimatorConfig, detections: Detections, method: str,
        deadline_unix_s: float | None, on_progress: Callable[[int], None] | None = None, kinematics: KinematicsConfig | None = None,
    ) -> tuple[Poses, KinematicsSpan | None]:
        """See :meth:`WorkerState.smooth`; ``on_progress(frames_done)`` runs on the event loop."""
        return await self._call(worker, "smooth", (rig, config, detections, method, deadline_unix_s, kinematics), on_progress)

    async def kinematics(self, worker: int, key: StreamKey, hands: tuple[HandSlot, ...] | None, since_s: float | None, config: KinematicsConfig) -> KinematicsSpan:
        """See :meth:`WorkerState.kinematics`."""
        return await self._call(worker, "kinematics", (key, hands, since_s, config))

    async def _call(self, index: int, op: str, args: tuple, on_progress: Callable[[int], None] | None = None):
        result, _ = await self._timed_call(index, op, args, on_progress)
        return result

    async def _timed_call(self, index: int, op: str, args: tuple, on_progress: Callable[[int], None] | None = None):
        """(result, seconds the worker spent on it): timed on the worker's thread, so a request
        that waits behind another stream's does not count the wait as its own work."""
        worker = self.workers[index]
        forward = self._forwarder(on_progress)

        def timed():
            tick = time.perf_counter()
            result = self._serve(worker, op, args, forward)
            return result, time.perf_counter() - tick

        return await asyncio.get_running_loop().run_in_executor(worker.executor, timed)

    def _serve(self, worker, op: str, args: tuple, on_progress: Callable[[int], None] | None):
        """Run ``op`` on ``worker`` (called on the worker's thread)."""
        raise NotImplementedError

    @staticmethod
    def _forwarder(on_progress: Callable[[int], None] | None) -> Callable[[int], None] | None:
        """``on_progress`` made callable from a worker's thread (it runs on the event loop)."""
        if on_progress is None:
            return None
        loop = asyncio.get_running_loop()
        return lambda done: loop.call_soon_threadsafe(on_progress, done)


class _Worker:
    def __init__(self, index: int, context):
        self.index = index
        self._context = context
        self.generation = 0
        # One thread per worker: its requests go one at a time, in order.
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"worker-{index}")
        self.process = None
        self.conn = None
        self.sessions = 0
        self.load = WorkerLoad()

    def start(self) -> None:
        parent, child = self._context.Pipe(duplex=True)
        self.process = self._context.Process(target=worker_main, args=(child,), name=f"handgraph-worker-{self.index}", daemon=True)
        self.process.start()
        child.close()
        self.conn = parent
        kind, _ = self.conn.recv()  # imports done: the first request is not slowed by them
        if kind != "ready":
            raise RuntimeError(f"worker {self.index} sent {kind!r} instead of 'ready'")
        self.generation += 1

    def roundtrip(self, op: str, args: tuple, on_progress: Callable[[int], None] | None):
        try:
            self.conn.send((op, args))
            while True:
                kind, payload = self.conn.recv()
                if kind == "progress":
                    if on_progress:
                        on_progress(payload)
                    continue
                break
        except (EOFError, OSError, BrokenPipeError):
            self._restart()
            raise WorkerLost(f"worker {self.index} died during {op!r}") from None
        if kind == "error":
            raise payload  # a type of CROSSING, or a WorkerFailure
        return payload

    def _restart(self) -> None:
        if self.process is not None:
            self.process.join(timeout=1)
            if self.process.is_alive():
                self.process.kill()
        self.start()

    def stop(self) -> None:
        try:
            self.conn.send(("stop", ()))
        except (OSError, BrokenPipeError):
            pass
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=5)
        self.executor.shutdown(wait=False, cancel_futures=True)


class WorkerPool(BaseWorkerPool):
    """``count`` worker processes."""

    def __init__(self, count: int):
        if count < 1:
            raise ValueError(f"workers must be >= 1, got {count}")
        # spawn, not fork: the server process has gRPC's threads, which a fork would copy broken.
        context = multiprocessing.get_context("spawn")
        self.workers = [_Worker(i, context) for i in range(count)]

    def start(self) -> None:
        threads = [threading.Thread(target=w.start) for w in self.workers]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    def stop(self) -> None:
        for worker in self.workers:
            worker.stop()

    def _serve(self, worker: _Worker, op: str, args: tuple, on_progress: Callable[[int], None] | None):
        return worker.roundtrip(op, args, on_progress)


class _InlineWorker:
    """A worker's state in this process, served by one thread: requests run one at a time, in
    order, and GTSAM holds the GIL only while the thread solves."""

    def __init__(self, index: int):
        self.index = index
        self.generation = 1  # its state lives as long as the pool: never lost
        self.sessions = 0
        self.load = WorkerLoad()
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"inline-worker-{index}")
        self._on_progress: Callable[[int], None] | None = None
        self.state = WorkerState(self._progress)

    def _progress(self, done: int) -> None:
        if self._on_progress is not None:
            self._on_progress(done)

    def handle(self, op: str, args: tuple, on_progress: Callable[[int], None] | None):
        self._on_progress = on_progress
        try:
            return getattr(self.state, op)(*args)
        except Exception as error:  # noqa: BLE001 - mapped as a worker process maps it
            mapped = crossing(error)
            if mapped is error:
                raise
            raise mapped from error
        finally:
            self._on_progress = None


class InlineWorkerPool(BaseWorkerPool):
    """``count`` workers in this process, for tests of the session logic without subprocesses.

    The same :class:`WorkerState` code and the same exceptions as :class:`WorkerPool`; the
    requests' arguments are not pickled, so results share objects with the caller.
    """

    def __init__(self, count: int = 1):
        if count < 1:
            raise ValueError(f"workers must be >= 1, got {count}")
        self.workers = [_InlineWorker(i) for i in range(count)]

    def stop(self) -> None:
        for worker in self.workers:
            worker.executor.shutdown(wait=True)

    def _serve(self, worker: _InlineWorker, op: str, args: tuple, on_progress: Callable[[int], None] | None):
        return worker.handle(op, args, on_progress)

