"""The session manager in-process, on the in-memory seam (MemoryJournal, InlineWorkerPool):
lifecycle, quotas, duplicates and gaps, resuming, restarts from a checkpoint, and admission by
the workers' measured load and live streams that skip frames when behind (through the
servicer's stream loop), with no server and no subprocess. The real servers keep the kill -9,
SIGTERM, TLS and wire tests."""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import pickle
import time

import numpy as np
import pytest
from handgraph.estimators.camera import CalibrationError
from handgraph.estimators.config import ConfigError, EstimatorConfig
from handgraph.estimators.incremental import IncrementalSmoother
from handgraph.service.auth import ANONYMOUS
from handgraph.service.config import Limits
from handgraph.service.errors import AlreadyExists, DeadlineExceeded, InvalidArgument, NotFound, QuotaExceeded
from handgraph.service.journal import Journal, MemoryJournal
from handgraph.service.load import MEASURED_AFTER
from handgraph.service.metrics import Metrics
from handgraph.service.servicer import HandGraphServicer
from handgraph.service.sessions import SessionManager
from handgraph.service.workers import FrameFailure, InlineWorkerPool, WorkerFailure, crossing
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import (
    InvalidFields,
    OverLimit,
    SequenceGap,
    frame_from_proto,
    frame_to_proto,
    hands_to_proto,
    poses_from_proto,
    poses_to_proto,
    rig_to_proto,
)

ALICE, BOB = "alice", "bob"
REVISION_EVERY = 10


class SlowWorkerPool(InlineWorkerPool):
    """In-process workers whose add_frames take ``delay_s`` longer per frame (a busy machine):
    this test file's scaffolding, around the real worker code."""

    def __init__(self, count: int, delay_s: float):
        super().__init__(count)
        self.delay_s = delay_s

    def _serve(self, worker, op, args, on_progress):
        if op == "add_frames":
            time.sleep(self.delay_s * len(args[1]))
        return super()._serve(worker, op, args, on_progress)


@pytest.fixture
def managers():
    """make(journal=None, checkpoint_every=0, checkpoint_every_s=0, clock=time.monotonic, pool=None,
    **limits) -> a SessionManager on the seam (one in-process worker unless ``pool`` is given)."""
    pools = []

    def make(
        journal=None, checkpoint_every: int = 0, checkpoint_every_s: float = 0.0, clock=time.monotonic, pool=None, **limits
    ) -> SessionManager:
        pools.append(pool or InlineWorkerPool(1))
        return SessionManager(
            journal or MemoryJournal(), pools[-1], Limits(**limits), Metrics(), REVISION_EVERY, checkpoint_every,
            checkpoint_every_s, clock,
        )

    yield make
    for pool in pools:
        pool.stop()


@pytest.fixture
def request_for(stream_sequence):
    rig, detections = stream_sequence

    def make(session_id: str = "") -> pb.CreateSessionRequest:
        return pb.CreateSessionRequest(session_id=session_id, rig=rig_to_proto(rig), hands=hands_to_proto(detections.hands))

    return make


@pytest.fixture
def frames(stream_sequence):
    detections = stream_sequence[1]
    return [frame_to_proto(detections.frame(i), i) for i in range(len(detections))]


def run(coroutine):
    return asyncio.run(asyncio.wait_for(coroutine, timeout=60))


async def stream(manager: SessionManager, session, messages) -> list:
    """Open a stream, send ``messages`` through it as the servicer does, end it; the results."""
    lease = await manager.open_stream(session)
    try:
        results = []
        for message in messages:
            kind, frame = manager.accept_frame(lease, message, "frame")
            assert kind == "new"
            results.append(await manager.process_frame(lease, message, frame))
        return results
    finally:
        manager.end_stream(lease)


async def serve(
    manager: SessionManager, session_id: str, bursts, pause_s: float = 0.0, live: bool = True, settle: bool = False
) -> list:
    """A stream through the servicer's own loop (its reader, skips and answers), its frames
    arriving in ``bursts`` with ``pause_s`` after each; the responses. With ``settle``, each
    burst waits instead until every frame sent before it is acknowledged (estimated or
    skipped), so the bursts stay apart however slow the machine is."""
    responses = []
    sent = 0

    async def settled():
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        while len(kinds(responses, "ack")) < sent:
            assert time.monotonic() < deadline, f"{sent} frames sent, {len(kinds(responses, 'ack'))} acknowledged after {SETTLE_TIMEOUT_S} s"
            await asyncio.sleep(0.005)

    async def requests():
        nonlocal sent
        yield pb.StreamRequest(open=pb.StreamOpen(session_id=session_id))
        for burst in bursts:
            if settle:
                await settled()
            for message in burst:  # no await inside a burst: it arrives all at once
                yield pb.StreamRequest(frame=message)
            sent += len(burst)
            await asyncio.sleep(pause_s)

    servicer = HandGraphServicer(manager, manager.metrics)
    async for response in servicer._run_stream(requests(), live=live):
        responses.append(response)
    return responses


# How long serve(settle=True) waits for a burst's frames to be answered before the test fails.
SETTLE_TIMEOUT_S = 60.0


def looped(frames: list, count: int) -> list:
    """``count`` frames: ``frames`` over and over, numbered and stamped on (1/30 s apart)."""
    out = []
    for sequence in range(count):
        message = pb.Frame()
        message.CopyFrom(frames[sequence % len(frames)])
        message.sequence = message.frame = sequence
        message.time = sequence / 30.0
        out.append(message)
    return out


def kinds(responses: list, kind: str) -> list:
    return [getattr(r, kind) for r in responses if r.WhichOneof("kind") == kind]


def counter(manager: SessionManager, name: str, **labels) -> float:
    return manager.metrics.registry.get_sample_value(name, labels) or 0.0


# ---- lifecycle and quotas -----------------------------------------------------------------


def test_a_session_lives_until_closed_and_its_id_stays_taken(managers, request_for, stream_sequence):
    manager = managers()

    async def scenario():
        session = await manager.create(ALICE, request_for("s-1"))
        assert manager.get(ALICE, "s-1") is session
        shown = session.to_proto(manager.limits)
        assert (shown.state, list(shown.cameras), shown.committed_sequence) == (pb.Session.OPEN, list(stream_sequence[0].names), -1)
        with pytest.raises(NotFound):
            manager.get(BOB, "s-1")  # another principal's session does not exist for the caller
        with pytest.raises(AlreadyExists):
            await manager.create(ALICE, request_for("s-1"))
        await manager.close(ALICE, "s-1")
        assert session.to_proto(manager.limits).state == pb.Session.CLOSED
        with pytest.raises(NotFound):
            manager.get(ALICE, "s-1")
        with pytest.raises(AlreadyExists):  # closed sessions keep their id (the journal has it)
            await manager.create(ALICE, request_for("s-1"))
        generated = await manager.create(ALICE, request_for())
        assert len(generated.session_id) == 32

    run(scenario())


def test_sessions_per_principal_and_in_total(managers, request_for):
    manager = managers(max_sessions=3, max_sessions_per_principal=2)

    async def scenario():
        mine = [await manager.create(ALICE, request_for()) for _ in range(2)]
        with pytest.raises(QuotaExceeded) as failure:
            await manager.create(ALICE, request_for())
        assert failure.value.subject == "sessions_per_principal"
        await manager.create(BOB, request_for())
        with pytest.raises(QuotaExceeded) as failure:
            await manager.create(BOB, request_for())
        assert failure.value.subject == "sessions"
        await manager.close(ALICE, mine[0].session_id)  # frees the quota at once
        await manager.create(BOB, request_for())

    run(scenario())


def test_cameras_over_the_limit(managers, request_for):
    with pytest.raises(OverLimit) as failure:  # the rig's 4 cameras > 3
        run(managers(max_cameras=3).create(ALICE, request_for()))
    assert failure.value.subject == "cameras_per_rig"


def test_bone_lengths_must_match_the_hands(managers, request_for):
    manager = managers()
    request = request_for()
    request.config.update({"bone_lengths": [[0.03] * 20]})  # one profile, two hand slots

    with pytest.raises(InvalidArgument) as failure:
        run(manager.create(ALICE, request))
    assert [v.field for v in failure.value.violations] == ["config.bone_lengths"]


def test_idle_sessions_expire(managers, request_for):
    manager = managers(idle_timeout_s=0.05)

    async def scenario():
        session = await manager.create(ALICE, request_for())
        await asyncio.sleep(0.1)
        assert await manager.expire() == 1
        with pytest.raises(NotFound):
            manager.get(ALICE, session.session_id)

    run(scenario())


# ---- streams ------------------------------------------------------------------------------


def test_live_streams_beyond_capacity_are_refused_and_a_newer_stream_takes_over(managers, request_for):
    manager = managers(max_streams=1)

    async def scenario():
        first, second = await manager.create(ALICE, request_for()), await manager.create(ALICE, request_for())
        held = await manager.open_stream(first)
        with pytest.raises(QuotaExceeded) as failure:
            await manager.open_stream(second)
        assert failure.value.subject == "streams"
        # A reconnect of the same session is no new stream: it supersedes the old one.
        opening = asyncio.ensure_future(manager.open_stream(first))
        await asyncio.sleep(0)
        assert held.superseded and held.wake.get_nowait() == ("superseded",)
        manager.end_stream(held)  # what the old stream's writer does when it sees that
        newer = await opening
        assert manager.active_streams == 1
        manager.end_stream(newer)
        manager.end_stream(await manager.open_stream(second))
        assert manager.active_streams == 0

    run(scenario())


def test_duplicates_are_acknowledged_and_gaps_refused(managers, request_for, frames):
    manager = managers()

    async def scenario():
        session = await manager.create(ALICE, request_for())
        outcomes = await stream(manager, session, frames[:3])
        assert [o.sequence for o in outcomes] == [0, 1, 2] and session.committed == 2
        lease = await manager.open_stream(session)
        try:
            assert lease.accepted == 2
            assert manager.accept_frame(lease, frames[1], "frame") == ("duplicate", None)
            with pytest.raises(SequenceGap) as gap:
                manager.accept_frame(lease, frames[5], "frame")
            assert gap.value.description == "expected sequence number 3, got 5"
            late = pb.Frame()
            late.CopyFrom(frames[3])
            late.time = frames[2].time
            with pytest.raises(InvalidFields) as bad:
                manager.accept_frame(lease, late, "frame")
            assert [v.field for v in bad.value.violations] == ["frame.time"]
            assert lease.accepted == 2  # refused frames are not accepted
        finally:
            manager.end_stream(lease)
        journaled = manager.journal.frames(ALICE, session.session_id, -1, 100, 100)
        assert [sequence for sequence, _ in journaled] == [0, 1, 2]

    run(scenario())


def test_results_are_the_incremental_smoothers(managers, request_for, frames):
    manager = managers()

    async def scenario():
        session = await manager.create(ALICE, request_for())
        return session, await stream(manager, session, frames[:20])

    session, outcomes = run(scenario())
    # The rig and frames as the session holds them (the rig's rotations re-orthonormalised).
    local = IncrementalSmoother(session.rig, EstimatorConfig(), session.hands)
    for outcome in outcomes:
        expected = local.add(frame_from_proto(frames[outcome.sequence], session.rig, session.hands, "frame"))
        np.testing.assert_array_equal(outcome.poses.joints, expected.joints)
    revised = [sequence for outcome in outcomes for sequence, _ in outcome.revisions]
    assert all(sequence < outcome.sequence for outcome in outcomes for sequence, _ in outcome.revisions)
    assert revised, f"a revision pass every {REVISION_EVERY} frames re-sends the window's moved frames"


def test_a_resumed_stream_continues_after_the_last_committed_frame(managers, request_for, frames):
    manager = managers()

    async def scenario():
        session = await manager.create(ALICE, request_for())
        await stream(manager, session, frames[:5])
        lease = await manager.open_stream(session)
        try:
            assert (lease.accepted, lease.last_time) == (4, frames[4].time)
            assert [sequence for sequence, _ in session.recent_results] == [0, 1, 2, 3, 4]
            kind, frame = manager.accept_frame(lease, frames[5], "frame")
            assert kind == "new"
            assert (await manager.process_frame(lease, frames[5], frame)).sequence == 5
        finally:
            manager.end_stream(lease)

    run(scenario())


@pytest.mark.parametrize("checkpoint_every, restored, replayed", [(0, 0, 12), (5, 1, 2)])
def test_a_restart_restores_the_checkpoint_and_replays_the_rest(managers, request_for, frames, checkpoint_every, restored, replayed):
    """A new manager on the same journal is a restarted server: it finds the session, rebuilds
    its estimator from the newest checkpoint (after frame 9) and the frames after it, and goes
    on with the same numbers as an uninterrupted session."""
    journal = MemoryJournal()
    before, after = managers(journal, checkpoint_every), managers(journal, checkpoint_every)
    uninterrupted = managers()

    async def scenario():
        await stream(before, await before.create(ALICE, request_for("long")), frames[:12])
        assert await after.recover() == 1
        session = after.get(ALICE, "long")
        assert session.committed == 11
        resumed = await stream(after, session, frames[12:20])
        assert [sequence for sequence, _ in session.recent_results] == list(range(20))
        reference = await stream(uninterrupted, await uninterrupted.create(ALICE, request_for()), frames[:20])
        return resumed, reference[12:]

    resumed, reference = run(scenario())
    assert counter(after, "handgraph_restored_checkpoints_total") == restored
    assert counter(after, "handgraph_replayed_frames_total") == replayed
    for mine, theirs in zip(resumed, reference, strict=True):
        np.testing.assert_array_equal(mine.poses.joints, theirs.poses.joints)


def test_a_young_session_is_checkpointed_by_time(managers, request_for, frames):
    """checkpoint_every_s after the estimator was loaded (or last checkpointed), a frame takes a
    checkpoint however few frames the session has: a restart restores it and replays only the
    frames since, with the numbers of an uninterrupted session."""
    journal, now = MemoryJournal(), [0.0]

    def clock() -> float:
        return now[0]

    before, after = (managers(journal, checkpoint_every=1000, checkpoint_every_s=5.0, clock=clock) for _ in range(2))
    uninterrupted = managers()

    async def scenario():
        session = await before.create(ALICE, request_for("young"))
        await stream(before, session, frames[:4])  # loaded at 0 s: no checkpoint yet
        now[0] = 6.0
        await stream(before, session, frames[4:6])  # frame 4 takes one
        now[0] = 8.0
        await stream(before, session, frames[6:9])  # 2 s after it: none
        assert journal.checkpoint(ALICE, "young", 100)[0] == 4
        await after.recover()
        resumed = await stream(after, after.get(ALICE, "young"), frames[9:13])
        reference = await stream(uninterrupted, await uninterrupted.create(ALICE, request_for()), frames[:13])
        return resumed, reference[9:]

    resumed, reference = run(scenario())
    assert counter(after, "handgraph_restored_checkpoints_total") == 1
    assert counter(after, "handgraph_replayed_frames_total") == 4  # frames 5 to 8
    for mine, theirs in zip(resumed, reference, strict=True):
        np.testing.assert_array_equal(mine.poses.joints, theirs.poses.joints)


# ---- frames the estimator cannot take ---------------------------------------------------------


def _times(messages, times) -> list:
    """``messages`` with their times replaced."""
    out = []
    for message, t in zip(messages, times, strict=True):
        changed = pb.Frame()
        changed.CopyFrom(message)
        changed.time = t
        out.append(changed)
    return out


def test_frames_the_solver_cannot_take_are_committed_without_those_hands(managers, request_for, frames):
    """Frames 1e-12 s apart pass every check at the door, yet the temporal factor's sigma makes
    GTSAM's system indeterminant. Each such frame is committed and answered, the failed hands
    named and left without an estimate; a restart replays them to the same answers."""
    journal = MemoryJournal()
    before, after = managers(journal), managers(journal)
    uninterrupted = managers()
    close = _times(frames[:12], [i * 1e-12 for i in range(12)])

    async def scenario():
        session = await before.create(ALICE, request_for("tight"))
        first = await stream(before, session, close[:8])
        assert session.committed == 7 and session.to_proto(before.limits).committed_sequence == 7
        await after.recover()
        restarted = after.get(ALICE, "tight")
        assert restarted.committed == 7
        resumed = await stream(after, restarted, close[8:])
        reference = await stream(uninterrupted, await uninterrupted.create(ALICE, request_for()), close)
        return first + resumed, reference

    outcomes, reference = run(scenario())
    failed = [outcome.poses.solver_failed_hands for outcome in outcomes]
    assert any(failed) and not all(failed), failed
    for outcome in outcomes:
        broken = list(outcome.poses.solver_failed_hands)
        assert not outcome.poses.valid[broken].any() and np.isnan(outcome.poses.joints[broken]).all()
    assert counter(before, "handgraph_solver_failures_total") == sum(len(f) for f in failed[:8])
    for mine, theirs in zip(outcomes, reference, strict=True):
        np.testing.assert_array_equal(mine.poses.joints, theirs.poses.joints)
        assert mine.poses.solver_failed_hands == theirs.poses.solver_failed_hands
    # The stream's answer carries them across the wire.
    wire = poses_from_proto(poses_to_proto(outcomes[1].poses, 1), outcomes[1].poses.hands)
    assert wire.solver_failed_hands == outcomes[1].poses.solver_failed_hands


def test_a_frame_whose_estimate_raises_is_refused_and_leaves_the_journal(managers, request_for, frames):
    """The worker raising on a frame is a bug, not the frame's fault (here: detections whose time
    is not after the last frame's, past accept_frame's check). The frame was journaled while it
    was estimated; it is dropped again and never counts as committed, a restart does not see it,
    and the session goes on from the frame before it with an uninterrupted session's numbers."""
    journal = MemoryJournal()
    manager, restarted, uninterrupted = managers(journal), managers(journal), managers()

    async def scenario():
        session = await manager.create(ALICE, request_for("refused"))
        await stream(manager, session, frames[:3])
        lease = await manager.open_stream(session)
        try:
            kind, frame = manager.accept_frame(lease, frames[3], "frame")
            with pytest.raises(FrameFailure) as failure:
                await manager.process_frame(lease, frames[3], dataclasses.replace(frame, time=frames[1].time))
            assert (failure.value.sequence, failure.value.type_name) == (3, "ValueError")
        finally:
            manager.end_stream(lease)
        assert session.committed == 2
        assert [sequence for sequence, _ in journal.frames(ALICE, "refused", -1, 100, 100)] == [0, 1, 2]
        assert [record.committed for record in journal.open_sessions()] == [2]
        goes_on = await stream(manager, session, frames[3:6])
        await restarted.recover()
        assert restarted.get(ALICE, "refused").committed == 5
        reference = await stream(uninterrupted, await uninterrupted.create(ALICE, request_for()), frames[:6])
        return goes_on, reference[3:]

    goes_on, reference = run(scenario())
    assert counter(manager, "handgraph_refused_frames_total") == 1
    for mine, theirs in zip(goes_on, reference, strict=True):
        np.testing.assert_array_equal(mine.poses.joints, theirs.poses.joints)


def test_journaled_frames_that_cannot_be_replayed_are_skipped(managers, request_for, frames):
    """Frames an older version journaled that this one cannot replay: bytes that do not parse
    (frame 2) and a frame whose estimate raises (frame 3, its time not after frame 1's). The
    session opens all the same, without them, and goes on from its committed number."""
    journal = MemoryJournal()
    older, manager = managers(journal), managers(journal)
    held = [f.SerializeToString() for f in frames[:6]]
    held[2] = b"\xff\xff not a frame"
    held[3] = _times(frames[3:4], [frames[1].time])[0].SerializeToString()

    async def scenario():
        await older.create(ALICE, request_for("old"))
        for sequence, data in enumerate(held):
            await journal.append(ALICE, "old", sequence, data, time.time())
        await manager.recover()
        session = manager.get(ALICE, "old")
        return session, await stream(manager, session, frames[6:9])

    session, resumed = run(scenario())
    assert counter(manager, "handgraph_skipped_replay_frames_total") == 2
    assert [sequence for sequence, _ in session.recent_results] == [0, 1, 4, 5, 6, 7, 8]
    local = IncrementalSmoother(session.rig, EstimatorConfig(), session.hands)
    expected = [local.add(frame_from_proto(frames[i], session.rig, session.hands, "frame")) for i in (0, 1, 4, 5, 6, 7, 8)]
    for mine, theirs in zip(resumed, expected[4:], strict=True):
        np.testing.assert_array_equal(mine.poses.joints, theirs.joints)


@pytest.mark.parametrize("kind", ["memory", "sqlite"])
def test_a_discarded_frame_is_neither_replayed_nor_committed(kind, tmp_path):
    async def scenario():
        journal = MemoryJournal() if kind == "memory" else Journal(tmp_path / "journal.sqlite3")
        try:
            await journal.create_session(ALICE, "s", b"request", 0.0)
            for sequence in range(3):
                await journal.append(ALICE, "s", sequence, b"frame %d" % sequence, 0.0)
            await journal.discard(ALICE, "s", 2)
            await journal.discard(ALICE, "s", 7)  # never kept: nothing to do
            assert [record.committed for record in journal.open_sessions()] == [1]
            assert journal.frames(ALICE, "s", -1, 10, 10) == [(0, b"frame 0"), (1, b"frame 1")]
        finally:
            journal.close()

    run(scenario())


# ---- batch smoothing and the worker's exceptions -----------------------------------------------


def test_smooth_gives_up_at_the_deadline_and_refuses_what_the_estimators_refuse(managers, request_for, stream_sequence):
    manager = managers()
    detections = stream_sequence[1]

    async def scenario():
        session = await manager.create(ALICE, request_for())
        done = []
        poses, metrics = await manager.smooth(session, detections, "incremental", None, done.append)
        assert metrics is None  # not asked for
        assert len(poses) == len(detections) and sum(done) == len(detections)
        with pytest.raises(DeadlineExceeded):
            await manager.smooth(session, detections, "incremental", time.time() - 1.0, done.append)
        with pytest.raises(InvalidArgument) as refused:
            await manager.smooth(session, detections, "magic", None, None)
        assert [v.field for v in refused.value.violations] == ["chunk"]

    run(scenario())
    assert counter(manager, "handgraph_abandoned_solves_total", reason="deadline") == 1.0


def test_worker_exceptions_cross_by_type():
    assert type(crossing(ConfigError("sigma_px: must be > 0", "sigma_px"))) is ConfigError
    assert type(crossing(ValueError("x"))) is ValueError
    # A subclass is another failure: it arrives as a WorkerFailure that keeps its type's name.
    failure = crossing(CalibrationError("rotation is not proper"))
    assert isinstance(failure, WorkerFailure) and failure.type_name == "CalibrationError"
    copied = pickle.loads(pickle.dumps(failure))  # it crosses the pipe
    assert (copied.type_name, copied.message) == ("CalibrationError", "rotation is not proper")
    assert str(copied) == "CalibrationError: rotation is not proper"  # what the logs show
    copied = pickle.loads(pickle.dumps(crossing(DeadlineExceeded("late"))))
    assert type(copied) is DeadlineExceeded and copied.message == "late"

    pool = InlineWorkerPool(1)
    try:
        with pytest.raises(WorkerFailure) as unknown:
            run(pool.add_frames(0, (ALICE, "never-opened"), [], revision_every=0, want_results=True))
        assert unknown.value.type_name == "KeyError"
        assert run(pool.close_stream(0, (ALICE, "never-opened"))) is False
    finally:
        pool.stop()


# ---- admission by measured load, and live streams that fall behind -------------------------------


def test_three_streams_of_one_worker_are_admitted_only_where_they_fit_and_none_is_cut(managers, request_for, frames):
    """The finding: three streams whose sessions sit on one worker were all admitted, then all
    cut. Now the second moves to the idle worker, the third (no worker has room) is refused at
    once, and the two admitted streams get every frame acknowledged."""
    pool = SlowWorkerPool(2, delay_s=0.015)  # >= 15 ms per frame at 30 fps: >= 45% of a worker
    manager = managers(pool=pool)

    async def scenario():
        created = [await manager.create(ANONYMOUS, request_for()) for _ in range(5)]
        first, second, third = created[0], created[2], created[4]
        assert (first.worker, second.worker, third.worker) == (0, 0, 0)
        # 30 fps in real time: the first stream (4 s) outlasts the second's measurement (2 s).
        longer = [[message] for message in looped(frames, 2 * len(frames))]
        paced = [[message] for message in frames]
        streaming = [asyncio.ensure_future(serve(manager, first.session_id, longer, pause_s=1 / 30))]
        while first.stream is None or first.stream.load.served < MEASURED_AFTER:
            await asyncio.sleep(0.01)
        assert pool.workers[0].load.utilisation(manager.limits.new_stream_load) > 0.45
        streaming.append(asyncio.ensure_future(serve(manager, second.session_id, paced, pause_s=1 / 30)))
        while second.stream is None or second.stream.load.served < MEASURED_AFTER:
            await asyncio.sleep(0.01)
        assert second.worker == 1  # moved: its own worker had no room
        # Refused at once: on the opener's first step, before it awaits anything (a worker, a
        # measurement), which a wall-clock bound could only approximate on a loaded machine.
        opening = manager.open_stream(third)
        with pytest.raises(QuotaExceeded) as refused:
            opening.send(None)
        assert refused.value.subject == "streams"
        assert "no worker has room" in refused.value.description
        return await asyncio.gather(*streaming)

    for responses, sent in zip(run(scenario()), (2 * len(frames), len(frames)), strict=True):
        assert [ack.committed_sequence for ack in kinds(responses, "ack")] == list(range(sent))
        skipped = sum(s.last_sequence - s.first_sequence + 1 for s in kinds(responses, "skipped"))
        assert len(kinds(responses, "result")) + skipped == sent
    assert counter(manager, "handgraph_moved_sessions_total") == 1
    assert manager.active_streams == 0
    assert all(not worker.load.streams for worker in pool.workers)  # each stream's load left with it


def test_a_session_moves_to_a_worker_with_room_by_checkpoint_and_keeps_its_numbers(managers, request_for, frames):
    pool = SlowWorkerPool(2, delay_s=0.015)
    manager, uninterrupted = managers(pool=pool), managers()

    async def scenario():
        moving = await manager.create(ALICE, request_for())  # worker 0
        await manager.create(ALICE, request_for())  # worker 1
        busy = await manager.create(ALICE, request_for())  # worker 0
        before = await stream(manager, moving, frames[:20])  # its estimator is on worker 0
        lease = await manager.open_stream(busy)
        try:
            for message in frames[:MEASURED_AFTER]:  # worker 0 is now measured busy
                kind, frame = manager.accept_frame(lease, message, "frame")
                await manager.process_frame(lease, message, frame)
            after = await stream(manager, moving, frames[20:40])
            assert moving.worker == 1 and busy.worker == 0
        finally:
            manager.end_stream(lease)
        reference = await stream(uninterrupted, await uninterrupted.create(ALICE, request_for()), frames[:40])
        return before + after, reference

    moved, reference = run(scenario())
    assert counter(manager, "handgraph_moved_sessions_total") == 1
    assert counter(manager, "handgraph_replayed_frames_total") == 0  # by checkpoint, no replay
    assert [pool.workers[i].sessions for i in (0, 1)] == [1, 2]
    for mine, theirs in zip(moved, reference, strict=True):
        np.testing.assert_array_equal(mine.poses.joints, theirs.poses.joints)


@pytest.mark.parametrize("kind", ["memory", "sqlite"])
def test_a_live_stream_that_falls_behind_skips_to_its_newest_frame_and_a_replay_skips_the_same(managers, request_for, frames, kind, tmp_path):
    """Bursts of 8 frames with at most 3 allowed to wait: the stream goes on with the newest of
    each burst; every frame is acknowledged, the skipped ones are said, counted and journaled
    as skipped, and a restarted server's replay rebuilds the very same estimator."""
    journal = MemoryJournal() if kind == "memory" else Journal(tmp_path / "journal.sqlite3")
    live = managers(journal, max_lag_frames=3)

    async def scenario():
        session = await live.create(ANONYMOUS, request_for("behind"))
        bursts = [frames[0:8], frames[8:10], frames[10:18], frames[18:20], frames[20:30]]
        responses = await serve(live, "behind", bursts, settle=True)
        restarted = managers(journal, max_lag_frames=3)
        assert await restarted.recover() == 1
        resumed = await stream(restarted, restarted.get(ANONYMOUS, "behind"), frames[30:45])
        continued = await stream(live, session, frames[30:45])
        return responses, resumed, continued

    responses, resumed, continued = run(scenario())
    acks = kinds(responses, "ack")
    assert [ack.committed_sequence for ack in acks] == list(range(30))
    skipped = [(s.first_sequence, s.last_sequence) for s in kinds(responses, "skipped")]
    assert skipped == [(0, 6), (10, 16), (20, 28)]
    assert all(s.lag_s > 0 for s in kinds(responses, "skipped"))
    assert [r.sequence for r in kinds(responses, "result")] == [7, 8, 9, 17, 18, 19, 29]
    assert acks[-1].skipped_frames == 23
    # The lag seen at each frame the estimator took (7 of them): the three bursts' 7, 7 and 9.
    assert counter(live, "handgraph_stream_lag_frames_count") == 7
    assert counter(live, "handgraph_stream_lag_frames_bucket", le="4.0") == 4
    assert counter(live, "handgraph_skipped_frames_total") == 23
    assert counter(live, "handgraph_frames_total", outcome="skipped") == 23
    assert journal.skipped(ANONYMOUS, "behind", -1, 100) == {*range(0, 7), *range(10, 17), *range(20, 29)}
    for mine, theirs in zip(resumed, continued, strict=True):
        np.testing.assert_array_equal(mine.poses.joints, theirs.poses.joints)
    run(journal.close_session(ANONYMOUS, "behind"))
    assert journal.skipped(ANONYMOUS, "behind", -1, 100) == set()  # a closed session's marks go with it
    journal.close()


def test_an_append_stream_estimates_every_frame_however_far_behind(managers, request_for, frames):
    manager = managers(max_lag_frames=3)

    async def scenario():
        session = await manager.create(ANONYMOUS, request_for())
        return session, await serve(manager, session.session_id, [frames[:20]], live=False)

    session, responses = run(scenario())
    assert [ack.committed_sequence for ack in kinds(responses, "ack")] == list(range(20))
    assert not kinds(responses, "skipped") and counter(manager, "handgraph_skipped_frames_total") == 0
    assert [sequence for sequence, _ in session.recent_results] == list(range(20))


def test_a_named_replica_begins_its_ids_with_its_name_and_serves_a_journal_of_another_name(request_for, caplog):
    """Session ids carry their replica (clients route by it); a journal recovered under another
    name is still served, and the log says that clients will route its sessions elsewhere."""
    journal, pool = MemoryJournal(), InlineWorkerPool(1)
    named = SessionManager(journal, pool, Limits(), Metrics(), REVISION_EVERY, replica="or3-a")

    async def scenario():
        fresh = await named.create(ANONYMOUS, request_for())
        assert fresh.session_id.startswith("or3-a.") and len(fresh.session_id) == len("or3-a.") + 32
        chosen = await named.create(ANONYMOUS, request_for("or3-a.theatre-7"))
        with pytest.raises(InvalidFields, match="session_id.*must begin with 'or3-a.' on replica 'or3-a'"):
            await named.create(ANONYMOUS, request_for("or3-b.theatre-8"))
        with pytest.raises(NotFound, match="this is replica 'or3-a', whose session ids begin 'or3-a.'"):
            named.get(ANONYMOUS, "or3-b.theatre-8")
        renamed = SessionManager(journal, pool, Limits(), Metrics(), REVISION_EVERY, replica="or3-b")
        with caplog.at_level(logging.WARNING, logger="handgraph.service"):
            assert await renamed.recover() == 2
        assert renamed.get(ANONYMOUS, chosen.session_id).session_id == chosen.session_id
        warnings = [record for record in caplog.records if getattr(record, "event", None) == "unroutable_sessions"]
        assert len(warnings) == 1 and warnings[0].sessions == 2 and warnings[0].replica == "or3-b"

    try:
        run(scenario())
    finally:
        pool.stop()
