"""Association sessions on the in-process seam (MemoryJournal, InlineWorkerPool): sessions
whose hands carry no identity, created, checked, streamed (the in-process AssociatingSmoother's
numbers, identities included), restarted from a checkpoint and smoothed; the seam's helpers are
test_sessions.py's."""

from __future__ import annotations

import numpy as np
import pytest
from handgraph.estimators.methods import estimate
from handgraph.estimators.multiperson import AssociatingSmoother, frame_hands
from handgraph.service.errors import InvalidArgument, from_wire
from handgraph.service.journal import MemoryJournal
from handgraph.service.load import MEASURED_AFTER
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import (
    InvalidFields,
    OverLimit,
    hands_to_proto,
    observations_to_proto,
    poses_from_proto,
    poses_to_proto,
    rig_to_proto,
    unassigned_detections,
)
from test_sessions import ALICE, SlowWorkerPool, counter, frames, managers, request_for, run, stream  # noqa: F401  (fixtures)


@pytest.fixture
def associating(stream_sequence):
    """make(**config) -> the CreateSessionRequest of an association session on the 4-camera rig."""

    def make(session_id: str = "", **config) -> pb.CreateSessionRequest:
        request = pb.CreateSessionRequest(session_id=session_id, rig=rig_to_proto(stream_sequence[0]), associate=True)
        request.config.update(config)
        return request

    return make


def test_an_association_session_has_no_slots_and_says_so(managers, associating):
    manager = managers()
    session = run(manager.create(ALICE, associating("crew")))
    shown = session.to_proto(manager.limits)
    assert session.associate and session.hands is None
    assert shown.associate and list(shown.hands) == []
    fixed = run(manager.create(ALICE, pb.CreateSessionRequest(rig=associating().rig)))
    assert not fixed.associate and not fixed.to_proto(manager.limits).associate


def test_an_association_session_refuses_slots_profiles_and_too_many_people(managers, associating, stream_sequence):
    manager = managers(max_people=3)
    with_slots = associating()
    with_slots.hands.extend(hands_to_proto(stream_sequence[1].hands))
    with pytest.raises(InvalidFields) as failure:
        run(manager.create(ALICE, with_slots))
    assert [v.field for v in failure.value.violations] == ["hands"]
    with pytest.raises(InvalidArgument) as failure:
        run(manager.create(ALICE, associating(bone_lengths=[[0.03] * 20] * 2, max_people=1)))  # one profile serves all
    assert [v.field for v in failure.value.violations] == ["config.bone_lengths"]
    with pytest.raises(OverLimit) as failure:  # the config's default, 4 people, over the server's 3
        run(manager.create(ALICE, associating()))
    assert failure.value.subject == "people_per_session"
    assert run(manager.create(ALICE, associating(max_people=3, bone_lengths=[[0.03] * 20]))).config.max_people == 3


# ---- a crew's stream ----------------------------------------------------------------------


@pytest.fixture
def crew_request(crew_sequence):
    def make(session_id: str = "") -> pb.CreateSessionRequest:
        return pb.CreateSessionRequest(session_id=session_id, rig=rig_to_proto(crew_sequence[0]), associate=True)

    return make


@pytest.fixture
def crew_frames(crew_sequence) -> list[pb.Frame]:
    """The crew's frames on the wire: each view's hands with their side labels."""
    detections = crew_sequence[1]
    return [observations_to_proto(frame_hands(detections, t)[0], t) for t in range(len(detections))]


def assert_same_frame(got, expected):
    assert got.hands == expected.hands and (got.frame, got.time) == (expected.frame, expected.time)
    np.testing.assert_array_equal(got.joints, expected.joints)
    np.testing.assert_array_equal(got.valid, expected.valid)
    assert got.solver_failed_hands == expected.solver_failed_hands


def test_a_crew_stream_gives_the_associating_smoothers_hands_and_identities(managers, crew_request, crew_frames):
    manager = managers()

    async def scenario():
        session = await manager.create(ALICE, crew_request())
        return session, await stream(manager, session, crew_frames)

    session, outcomes = run(scenario())
    local = AssociatingSmoother(session.rig, session.config)
    for outcome in outcomes:
        assert_same_frame(outcome.poses, local.add(session.read_frame(crew_frames[outcome.sequence], "frame")))
    last = outcomes[-1].poses
    assert len(last.hands) == 6 and len({hand.person for hand in last.hands}) == 3, "three people, two hands each"
    # On the wire: every pose names its hand, so the client gets the same slots back.
    back = poses_from_proto(poses_to_proto(last, len(outcomes) - 1), None)
    assert back.hands == tuple(h for h, valid in zip(last.hands, last.valid.any(axis=1)) if valid)
    revised = [(sequence, poses) for outcome in outcomes for sequence, poses in outcome.revisions]
    assert revised and all(poses.hands for _, poses in revised), "revisions come with their hands"


def test_a_restarted_crew_session_continues_from_its_checkpoint_identically(managers, crew_request, crew_frames):
    journal = MemoryJournal()
    before, after, uninterrupted = managers(journal, checkpoint_every=10), managers(journal, checkpoint_every=10), managers()

    async def scenario():
        await stream(before, await before.create(ALICE, crew_request("crew")), crew_frames[:15])
        assert await after.recover() == 1
        resumed = await stream(after, after.get(ALICE, "crew"), crew_frames[15:])
        reference = await stream(uninterrupted, await uninterrupted.create(ALICE, crew_request()), crew_frames)
        return resumed, reference[15:]

    resumed, reference = run(scenario())
    assert counter(after, "handgraph_restored_checkpoints_total") == 1
    assert counter(after, "handgraph_replayed_frames_total") == 5  # frames 10-14, after the checkpoint
    for mine, theirs in zip(resumed, reference, strict=True):
        assert_same_frame(mine.poses, theirs.poses)


def test_a_crew_session_moves_to_a_worker_with_room_by_checkpoint(managers, crew_request, crew_frames, request_for, frames):
    pool = SlowWorkerPool(2, delay_s=0.015)
    manager, uninterrupted = managers(pool=pool), managers()

    async def scenario():
        moving = await manager.create(ALICE, crew_request())  # worker 0
        await manager.create(ALICE, request_for())  # worker 1
        busy = await manager.create(ALICE, request_for())  # worker 0
        before = await stream(manager, moving, crew_frames[:15])
        lease = await manager.open_stream(busy)
        try:
            for message in frames[:MEASURED_AFTER]:  # worker 0 is now measured busy
                kind, frame = manager.accept_frame(lease, message, "frame")
                await manager.process_frame(lease, message, frame)
            after = await stream(manager, moving, crew_frames[15:])
            assert moving.worker == 1
        finally:
            manager.end_stream(lease)
        reference = await stream(uninterrupted, await uninterrupted.create(ALICE, crew_request()), crew_frames)
        return before + after, reference

    moved, reference = run(scenario())
    assert counter(manager, "handgraph_moved_sessions_total") == 1
    assert counter(manager, "handgraph_replayed_frames_total") == 0  # by checkpoint, no replay
    for mine, theirs in zip(moved, reference, strict=True):
        assert_same_frame(mine.poses, theirs.poses)


def test_bad_sides_and_too_many_hands_are_refused_by_name(managers, crew_request, crew_frames):
    manager = managers()

    async def scenario():
        session = await manager.create(ALICE, crew_request())
        lease = await manager.open_stream(session)
        try:
            refused = []
            for edit in (
                lambda f: setattr(f.views[2].hands[1], "side", "Left"),
                lambda f: f.views[0].hands.extend([f.views[0].hands[0]] * 10),  # 2 x 4 people + 2 = 10 at most
            ):
                bad = pb.Frame()
                bad.CopyFrom(crew_frames[0])
                edit(bad)
                with pytest.raises(InvalidFields) as failure:
                    manager.accept_frame(lease, bad, "frame")
                refused.append(from_wire(failure.value))
            assert lease.accepted == -1
            return refused
        finally:
            manager.end_stream(lease)

    side, crowd = run(scenario())
    assert side.code.name == crowd.code.name == "INVALID_ARGUMENT"
    assert [v.field for v in side.violations] == ["frame.views[2].hands[1].side"]
    assert [v.field for v in crowd.violations] == ["frame.views[0].hands"]


def test_smoothing_a_crew_session_associates_as_in_process(managers, crew_request, crew_frames, crew_sequence):
    manager = managers()
    rig, detections = crew_sequence

    async def scenario():
        session = await manager.create(ALICE, crew_request())
        # What the servicer makes of the upload: each frame's hands filed by side.
        upload = [session.read_frame(message, "chunk") for message in crew_frames]
        poses, _ = await manager.smooth(session, unassigned_detections(upload, session.rig.names), "batch", None, None)
        return session, poses

    session, remote = run(scenario())
    local = estimate(session.rig, detections, method="batch")
    assert remote.hands == local.hands and len({hand.person for hand in local.hands}) == 3
    np.testing.assert_array_equal(remote.joints, local.joints)
