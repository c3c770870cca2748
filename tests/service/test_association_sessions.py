"""Association sessions on the in-process seam (MemoryJournal, InlineWorkerPool): sessions
whose hands carry no identity, created, checked and streamed; the seam's helpers are
test_sessions.py's."""

from __future__ import annotations

import pytest
from handgraph.service.errors import InvalidArgument
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import InvalidFields, OverLimit, hands_to_proto, rig_to_proto
from test_sessions import ALICE, managers, run  # noqa: F401  (managers: the seam's fixture)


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
