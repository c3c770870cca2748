"""handgraph.v1.convert in-process: every malformed field is named by its path, counts over a
limit and sequence gaps are told apart, the domain objects survive the round trip, and the
server reports each conversion error with the status and details of docs/service.md."""

from __future__ import annotations

import dataclasses

import grpc
import numpy as np
import pytest
from google.protobuf import struct_pb2
from google.rpc import error_details_pb2
from handgraph.estimators.association import FrameObservations, ViewHands
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.types import FramePoses, HandSlot, Poses
from handgraph.service.errors import from_wire
from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import (
    DEFAULT_HANDS,
    InvalidFields,
    OverLimit,
    SequenceGap,
    check_session_id,
    config_from_struct,
    config_to_struct,
    frame_from_proto,
    frame_to_proto,
    hands_from_proto,
    hands_to_proto,
    next_frame_from_proto,
    next_observations_from_proto,
    observations_from_proto,
    observations_to_proto,
    poses_from_proto,
    poses_to_proto,
    rig_from_proto,
    rig_to_proto,
    unassigned_detections,
)
from wire_cases import BAD_RIG_FIELDS, rig_with

MAX_CAMERAS = 6


@pytest.fixture
def rig(stream_sequence):
    return stream_sequence[0]


@pytest.fixture
def hands(stream_sequence):
    return stream_sequence[1].hands


@pytest.fixture
def frames(stream_sequence):
    detections = stream_sequence[1]
    return [frame_to_proto(detections.frame(i), i) for i in range(len(detections))]


def violated_fields(call, *args) -> list[str]:
    with pytest.raises(InvalidFields) as failure:
        call(*args)
    return [v.field for v in failure.value.violations]


def _broken(frame: pb.Frame, edit) -> pb.Frame:
    copy = pb.Frame()
    copy.CopyFrom(frame)
    edit(copy)
    return copy


# ---- rigs ------------------------------------------------------------------------------------


@pytest.mark.parametrize("camera, changes, field", BAD_RIG_FIELDS)
def test_bad_rig_fields_are_named(rig, camera, changes, field):
    assert field in violated_fields(rig_from_proto, rig_with(rig, camera, **changes), MAX_CAMERAS)


def test_every_bad_camera_is_reported_at_once(rig):
    message = rig_with(rig, 1, width=0)
    del message.cameras[3].matrix[:]
    with pytest.raises(InvalidFields) as failure:
        rig_from_proto(message, MAX_CAMERAS)
    assert [v.field for v in failure.value.violations] == ["rig.cameras[1].width", "rig.cameras[3].matrix"]
    assert str(failure.value).startswith("rig.cameras[1].width: ") and str(failure.value).endswith(" (and 1 more)")


def test_duplicate_names_and_too_few_cameras(rig):
    message = rig_to_proto(rig)
    message.cameras[2].name = message.cameras[0].name
    assert violated_fields(rig_from_proto, message, MAX_CAMERAS) == ["rig.cameras[2].name"]
    single = pb.Rig(cameras=[rig_to_proto(rig).cameras[0]])
    assert violated_fields(rig_from_proto, single, MAX_CAMERAS) == ["rig.cameras"]
    assert violated_fields(rig_from_proto, pb.Rig(), MAX_CAMERAS) == ["rig.cameras"]


def test_cameras_over_the_limit(rig):
    with pytest.raises(OverLimit) as failure:
        rig_from_proto(rig_to_proto(rig), max_cameras=len(rig) - 1)
    assert failure.value.subject == "cameras_per_rig"


def test_a_rig_survives_the_round_trip(rig):
    back = rig_from_proto(rig_to_proto(rig), MAX_CAMERAS)
    assert back.names == rig.names
    for camera, original in zip(back, rig):
        for name in ("K", "dist", "t"):
            np.testing.assert_array_equal(getattr(camera, name), getattr(original, name))
        np.testing.assert_allclose(camera.R, original.R, rtol=0, atol=1e-15)  # re-orthonormalised
        assert tuple(camera.size) == tuple(original.size)


# ---- configuration, hands, session ids ----------------------------------------------------------


@pytest.mark.parametrize(
    "values, field",
    [
        ({"robust_kernel": "lorentzian"}, "config.robust_kernel"),
        ({"max_iterations": 2.5}, "config.max_iterations"),
        ({"sigma_px": -1.0}, "config.sigma_px"),
        ({"no_such_field": 1.0}, "config.no_such_field"),
    ],
)
def test_bad_config_fields_are_named(values, field):
    struct = struct_pb2.Struct()
    struct.update(values)
    with pytest.raises(InvalidFields) as failure:
        config_from_struct(struct)
    (violation,) = failure.value.violations
    assert violation.field == field and field.split(".")[1] in violation.description


def test_a_config_survives_the_round_trip_and_integral_numbers_are_ints():
    config = EstimatorConfig(sigma_px=3.5, max_iterations=7)
    assert config_from_struct(config_to_struct(config)) == config
    assert config_to_struct(None) == struct_pb2.Struct()


def test_bad_hands_and_session_ids():
    assert violated_fields(hands_from_proto, [pb.HandSlot(side="middle")], 4) == ["hands[0].side"]
    assert violated_fields(hands_from_proto, hands_to_proto([HandSlot("left"), HandSlot("left")]), 4) == ["hands"]
    with pytest.raises(OverLimit) as failure:
        hands_from_proto(hands_to_proto([HandSlot("left"), HandSlot("right"), HandSlot("left", 1)]), 2)
    assert failure.value.subject == "hands_per_session"
    assert hands_from_proto([], 4) == DEFAULT_HANDS
    assert violated_fields(check_session_id, "bad id!") == ["session_id"]
    assert violated_fields(check_session_id, "") == ["session_id"]
    assert check_session_id("", allow_empty=True) == ""


# ---- frames ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda f: setattr(f.views[0], "camera", 9), "frame.views[0].camera"),
        (lambda f: f.views[0].hands[0].keypoints.pop(), "frame.views[0].hands[0].keypoints"),
        (lambda f: f.views[1].hands[0].confidence.__setitem__(3, 1.5), "frame.views[1].hands[0].confidence[3]"),
        (lambda f: f.views[0].hands[0].confidence.__setitem__(0, float("nan")), "frame.views[0].hands[0].confidence[0]"),
        (lambda f: f.views[0].hands[0].keypoints.__setitem__(4, float("inf")), "frame.views[0].hands[0].keypoints[4]"),
        (lambda f: setattr(f.views[0].hands[0], "hand", 7), "frame.views[0].hands[0].hand"),
        (lambda f: f.views[0].hands[0].keypoints.__setitem__(6, 1e9), "frame.views[0].hands[0].keypoints[6]"),
        (lambda f: setattr(f, "time", float("nan")), "frame.time"),
        (lambda f: f.views.append(f.views[0]), "frame.views[{last}].camera"),
    ],
)
def test_bad_frame_fields_are_named(rig, hands, frames, edit, field):
    bad = _broken(frames[2], edit)
    assert field.format(last=len(bad.views) - 1) in violated_fields(frame_from_proto, bad, rig, hands, "frame")


def test_a_confident_joint_needs_a_position(rig, hands, frames):
    def unplace(f):
        f.views[0].hands[0].confidence[5] = 0.9
        f.views[0].hands[0].keypoints[10] = float("nan")

    assert violated_fields(frame_from_proto, _broken(frames[2], unplace), rig, hands, "frame") == ["frame.views[0].hands[0].keypoints[10]"]


def test_the_next_frame_must_follow_the_last(rig, hands, frames):
    with pytest.raises(SequenceGap) as gap:
        next_frame_from_proto(frames[3], 1, frames[0].time, frames[0].frame, rig, hands, "frame")
    assert gap.value.field == "frame.sequence"
    assert gap.value.description == "expected sequence number 1, got 3"
    late = _broken(frames[1], lambda f: setattr(f, "time", frames[0].time))
    assert violated_fields(next_frame_from_proto, late, 1, frames[0].time, frames[0].frame, rig, hands, "frame") == ["frame.time"]
    same = _broken(frames[1], lambda f: setattr(f, "frame", frames[0].frame))
    assert violated_fields(next_frame_from_proto, same, 1, frames[0].time, frames[0].frame, rig, hands, "frame") == ["frame.frame"]


def test_frames_and_poses_survive_the_round_trip(rig, hands, stream_sequence):
    detections = stream_sequence[1]  # float32 values already: the wire keeps them exactly
    frame = detections.frame(5)
    back = frame_from_proto(frame_to_proto(frame, 5), rig, hands, "frame")
    assert (back.frame, back.time, back.cameras, back.hands) == (frame.frame, frame.time, frame.cameras, frame.hands)
    confident = frame.confidence > 0
    np.testing.assert_array_equal(back.confidence, np.where(confident, frame.confidence, 0.0))
    np.testing.assert_array_equal(back.keypoints[confident], frame.keypoints[confident])
    assert np.isnan(back.keypoints[~confident]).all()

    from handgraph.estimators.incremental import IncrementalSmoother

    poses = IncrementalSmoother(rig, EstimatorConfig(), hands).add(back)
    again = poses_from_proto(poses_to_proto(poses, 5), hands)
    np.testing.assert_array_equal(again.valid, poses.valid)
    np.testing.assert_allclose(again.joints[poses.valid], poses.joints[poses.valid], rtol=0, atol=1e-6)  # float32 on the wire


# ---- association sessions: hands with sides and hints, poses with slots --------------------------

MAX_VIEW_HANDS = 4


@pytest.fixture
def observations(stream_sequence) -> FrameObservations:
    """Frame 5 as each view's list of hands, the second view's first hand with no side label,
    the first view's hands with a 2D track id and one body."""
    frame = FrameObservations.from_detections(stream_sequence[1].frame(5))
    views = list(frame.views)
    first, second = views[0], views[1]
    views[0] = ViewHands(first.keypoints, first.confidence, first.sides, view_tracks=[7, 8][: len(first)], bodies=[0] * len(first))
    views[1] = ViewHands(second.keypoints, second.confidence, (None,) + second.sides[1:])
    return FrameObservations(frame.frame, frame.time, tuple(views))


def test_observations_survive_the_round_trip(rig, observations):
    back = observations_from_proto(observations_to_proto(observations, 5), rig, MAX_VIEW_HANDS, "frame")
    assert (back.frame, back.time, len(back.views)) == (observations.frame, observations.time, len(observations.views))
    for got, sent in zip(back.views, observations.views):
        assert got.sides == sent.sides
        np.testing.assert_array_equal(got.view_tracks, sent.view_tracks)
        np.testing.assert_array_equal(got.bodies, sent.bodies)
        np.testing.assert_array_equal(got.confidence, sent.confidence)
        np.testing.assert_array_equal(got.keypoints, np.where((sent.confidence > 0)[..., None], sent.keypoints, np.nan))
    assert observations.views[0].view_tracks[0] == 7 and observations.views[1].sides[0] is None


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda f: setattr(f.views[0].hands[0], "side", "middle"), "frame.views[0].hands[0].side"),
        (lambda f: setattr(f.views[1].hands[0], "view_track", -1), "frame.views[1].hands[0].view_track"),
        (lambda f: setattr(f.views[1].hands[0], "body", -3), "frame.views[1].hands[0].body"),
        (lambda f: setattr(f.views[0].hands[0], "hand", 1), "frame.views[0].hands[0].hand"),
        (lambda f: f.views[0].hands[0].confidence.__setitem__(3, 1.5), "frame.views[0].hands[0].confidence[3]"),
        (lambda f: f.views[2].hands.extend([f.views[2].hands[0]] * MAX_VIEW_HANDS), "frame.views[2].hands"),
        (lambda f: setattr(f.views[0], "camera", 9), "frame.views[0].camera"),
    ],
)
def test_bad_association_fields_are_named(rig, observations, edit, field):
    bad = _broken(observations_to_proto(observations, 5), edit)
    assert field in violated_fields(observations_from_proto, bad, rig, MAX_VIEW_HANDS, "frame")


def test_hints_belong_to_association_sessions_and_batch_needs_sides(rig, hands, frames, observations):
    hinted = _broken(frames[2], lambda f: setattr(f.views[0].hands[0], "body", 1))
    assert violated_fields(frame_from_proto, hinted, rig, hands, "frame") == ["frame.views[0].hands[0].body"]
    # Batch smoothing files each hand under its side: the unlabelled one is refused by name.
    unlabelled = observations_to_proto(observations, 0)
    assert violated_fields(next_observations_from_proto, unlabelled, 0, -np.inf, -np.inf, rig, MAX_VIEW_HANDS, "f", True) == [
        "f.views[1].hands[0].side"
    ]
    with pytest.raises(SequenceGap):
        next_observations_from_proto(unlabelled, 1, -np.inf, -np.inf, rig, MAX_VIEW_HANDS, "f")


def test_unassigned_detections_fill_each_sides_slots_in_listed_order(rig):
    def view(us, sides, **hints):
        """A view listing one hand per ``us``, every joint at pixel (u, u)."""
        return ViewHands(np.repeat(np.asarray(us, dtype=np.float64), 42).reshape(-1, 21, 2), np.ones((len(us), 21)), sides, **hints)

    unseen = (view([], ()),) * (len(rig) - 1)
    one = FrameObservations(0, 0.0, (view([1, 2, 3], ("left", "right", "left"), view_tracks=[4, -1, 6], bodies=[0, 0, 1]),) + unseen)
    two = FrameObservations(1, 0.1, (view([5], ("right",)),) + unseen)
    detections = unassigned_detections([one, two], rig.names)
    assert not detections.assigned
    assert detections.hands == (HandSlot("left", 0), HandSlot("left", 1), HandSlot("right", 0))
    assert detections.keypoints[0, 0, :, 0, 0].tolist() == [1.0, 3.0, 2.0]
    assert detections.view_track[0, 0].tolist() == [4, 6, -1] and detections.body[0, 0].tolist() == [0, 1, 0]
    assert np.isnan(detections.keypoints[1, 0, :2]).all() and detections.keypoints[1, 0, 2, 0, 0] == 5.0
    assert (detections.confidence[:, 1:] == 0).all()


def test_poses_carry_their_slots(hands):
    def poses(slots, failed=()):
        H = len(slots)
        valid = np.ones((H, 21), dtype=bool)
        valid[list(failed)] = False
        joints = np.where(valid[..., None], np.arange(H * 21 * 3, dtype=np.float64).reshape(H, 21, 3), np.nan)
        return FramePoses(3, 0.1, joints, valid, np.full((H, 21), 2), np.ones((H, 21)), tuple(slots), solver_failed_hands=tuple(failed))

    # A fixed-slot session: each pose names the session's slot too; nothing else changes.
    fixed = poses_to_proto(poses(hands), 3)
    assert [(p.hand, p.slot.side, p.slot.track, p.slot.HasField("person")) for p in fixed.hands] == [(0, "left", 0, False), (1, "right", 0, False)]
    # An association session: the frame's own hands, the one the solver failed on named by its slot.
    slots = (HandSlot("left", 4, person=2), HandSlot("right", 5, person=2), HandSlot("left", 9, person=0))
    sent = poses(slots, failed=(1,))
    message = poses_to_proto(sent, 3)
    assert [p.slot.person for p in message.hands] == [2, 0] and [s.track for s in message.solver_failed_slots] == [5]
    back = poses_from_proto(message, None)
    assert back.hands == (slots[0], slots[2], slots[1]) and back.solver_failed_hands == (2,)
    np.testing.assert_array_equal(back.joints[:2], sent.joints[[0, 2]])
    assert not back.valid[2].any()


def test_poses_carry_their_validity_class(hands):
    valid = np.ones((2, 21), dtype=bool)
    joints = np.arange(2 * 21 * 3, dtype=np.float64).reshape(2, 21, 3)
    sent = FramePoses(3, 0.1, joints, valid, np.ones((2, 21)), np.ones((2, 21)), tuple(hands), single_view=np.array([False, True]))
    assert [p.single_view for p in poses_to_proto(sent, 3).hands] == [False, True]
    assert poses_from_proto(poses_to_proto(sent, 3), hands).single_view.tolist() == [False, True]


def frame_with_lags(hands, count=2) -> FramePoses:
    """Frame 3 of a batch result with covariances and ``count`` lags: the second hand's lags NaN
    as a hand's first frame has them, the first hand's a NaN at one entry too (its value there is
    undefined)."""
    rng = np.random.default_rng(3)
    valid = np.ones((2, 21), dtype=bool)
    joints = rng.normal(size=(2, 21, 3))
    covariance = rng.normal(size=(2, 21, 3, 3))
    lags = rng.normal(size=(2, 21, count, 3, 3))
    lags[1], lags[0, 4, 1, 2, 0] = np.nan, np.nan
    return FramePoses(3, 0.1, joints, valid, np.ones((2, 21)), np.ones((2, 21)), tuple(hands), covariance=covariance, lag_covariance=lags)


def test_poses_carry_their_lag_covariances(hands):
    sent = frame_with_lags(hands)
    message = poses_to_proto(sent, 3)
    assert [len(p.lag_covariance) for p in message.hands] == [21 * 2 * 3 * 3] * 2
    back = poses_from_proto(pb.FramePoses.FromString(message.SerializeToString()), hands)
    np.testing.assert_array_equal(back.lag_covariance, sent.lag_covariance.astype(np.float32))  # float32 on the wire, NaN kept
    np.testing.assert_array_equal(back.covariance, sent.covariance.astype(np.float32))
    # Without lag covariances (incremental, DLT, a config without covariances) none is sent.
    plain = poses_to_proto(dataclasses.replace(sent, lag_covariance=None), 3)
    assert [len(p.lag_covariance) for p in plain.hands] == [0, 0]
    assert poses_from_proto(plain, hands).lag_covariance is None


def as_an_older_server_sends(sent: pb.FramePoses, OldHandPose) -> pb.FramePoses:
    """``sent`` as a server whose schema is ``OldHandPose`` (schema_without) would send it: each
    hand without the fields that schema lacks."""
    written = pb.FramePoses(sequence=3, frame=3, time=0.1)
    for hand in sent.hands:
        old = OldHandPose.FromString(hand.SerializeToString())
        old.DiscardUnknownFields()  # an older server never had the field to send
        written.hands.add().MergeFromString(old.SerializeToString())
    return pb.FramePoses.FromString(written.SerializeToString())


def schema_without(*names: str):
    """The HandPose message of an older schema, before the fields ``names`` (e.g. field 9,
    lag_covariance, and those after it), built from today's descriptor without them in a pool of
    its own: what an older peer compiled."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    file = descriptor_pb2.FileDescriptorProto(name="old/handgraph.proto", package="handgraph.v1", syntax="proto3")
    pb.HandSlot.DESCRIPTOR.CopyToProto(file.message_type.add())
    hand = file.message_type.add()
    pb.HandPose.DESCRIPTOR.CopyToProto(hand)
    kept = [field for field in hand.field if field.name not in names]
    assert len(kept) == len(hand.field) - len(names)
    del hand.field[:]
    hand.field.extend(kept)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("handgraph.v1.HandPose"))


def test_the_lag_covariances_are_compatible_with_the_schema_before_them(hands):
    """An older client reads a HandPose with lag covariances as before (the field is unknown to
    it); a HandPose an older server wrote reads as poses without lag covariances, covariances kept."""
    OldHandPose = schema_without("lag_covariance", "smoothing_bias")
    sent = poses_to_proto(frame_with_lags(hands), 3)
    old = OldHandPose.FromString(sent.hands[0].SerializeToString())
    assert list(old.joints) == list(sent.hands[0].joints) and list(old.covariance) == list(sent.hands[0].covariance)
    assert old.slot.side == "left" and not hasattr(old, "lag_covariance")

    back = poses_from_proto(as_an_older_server_sends(sent, OldHandPose), hands)
    assert back.lag_covariance is None
    np.testing.assert_array_equal(back.covariance, poses_from_proto(sent, hands).covariance)


def test_lag_covariances_of_the_wrong_size_are_named(hands):
    message = poses_to_proto(frame_with_lags(hands), 3)
    del message.hands[1].lag_covariance[-9:]
    with pytest.raises(InvalidFields) as refused:
        poses_from_proto(message, hands)
    assert [v.field for v in refused.value.violations] == ["hands[1].lag_covariance"]
    assert "378 values" in str(refused.value) and "got 369" in str(refused.value)


def test_a_sequence_keeps_its_lag_covariances_frame_by_frame(hands):
    """Poses.frame gives each frame its row and Poses.from_frames stacks them back, only when
    every frame has one (as covariance)."""
    frames = [dataclasses.replace(frame_with_lags(hands), frame=t, time=t / 30) for t in range(3)]
    poses = Poses.from_frames(frames, hands)
    np.testing.assert_array_equal(poses.lag_covariance, np.stack([f.lag_covariance for f in frames]))
    np.testing.assert_array_equal(poses.frame(1).lag_covariance, frames[1].lag_covariance)
    frames[2] = dataclasses.replace(frames[2], lag_covariance=None)
    assert Poses.from_frames(frames, hands).lag_covariance is None


def test_poses_carry_four_lags_in_two_fields(hands):
    """A lag covariance of 4 lags (batch's debiased kind): lags 1 and 2 in field 9 as before,
    lags 3 and 4 in field 11, read back as 4 lags; 2 lags send no field 11."""
    sent = frame_with_lags(hands, count=4)
    sent.lag_covariance[0, 7, 3] = np.nan  # a NaN in a further lag too
    message = poses_to_proto(sent, 3)
    assert [(len(p.lag_covariance), len(p.further_lag_covariance)) for p in message.hands] == [(21 * 2 * 9, 21 * 2 * 9)] * 2
    np.testing.assert_array_equal(np.reshape(message.hands[0].further_lag_covariance, (21, 2, 3, 3)), sent.lag_covariance[0, :, 2:].astype(np.float32))
    back = poses_from_proto(pb.FramePoses.FromString(message.SerializeToString()), hands)
    assert back.lag_covariance.shape == (2, 21, 4, 3, 3)
    np.testing.assert_array_equal(back.lag_covariance, sent.lag_covariance.astype(np.float32))  # float32, NaN kept
    assert [len(p.further_lag_covariance) for p in poses_to_proto(frame_with_lags(hands), 3).hands] == [0, 0]
    assert Poses.from_frames([back, back], hands).lag_covariance.shape == (2, 2, 21, 4, 3, 3)


def test_further_lags_are_compatible_with_the_schema_before_them(hands):
    """A peer that ignores field 11 reads a 4-lag HandPose's lags 1 and 2 (field 9, unchanged);
    a HandPose an older server wrote (field 9 only) reads as 2 lags."""
    OldHandPose = schema_without("further_lag_covariance")
    sent_frame = frame_with_lags(hands, count=4)
    sent = poses_to_proto(sent_frame, 3)
    old = OldHandPose.FromString(sent.hands[0].SerializeToString())
    assert not hasattr(old, "further_lag_covariance")
    np.testing.assert_array_equal(np.reshape(old.lag_covariance, (21, 2, 3, 3)), sent_frame.lag_covariance[0, :, :2].astype(np.float32))

    back = poses_from_proto(as_an_older_server_sends(sent, OldHandPose), hands)
    assert back.lag_covariance.shape == (2, 21, 2, 3, 3)
    np.testing.assert_array_equal(back.lag_covariance, sent_frame.lag_covariance[:, :, :2].astype(np.float32))
    np.testing.assert_array_equal(back.covariance, poses_from_proto(sent, hands).covariance)


def _refused_field(message, hands) -> tuple[list[str], str]:
    """The fields poses_from_proto names refusing ``message``, and its message."""
    with pytest.raises(InvalidFields) as refused:
        poses_from_proto(message, hands)
    return [v.field for v in refused.value.violations], str(refused.value)


def test_further_lags_of_the_wrong_size_or_alone_are_named(hands):
    message = poses_to_proto(frame_with_lags(hands, count=4), 3)
    del message.hands[1].further_lag_covariance[-9:]  # not whole lags
    fields, text = _refused_field(message, hands)
    assert fields == ["hands[1].further_lag_covariance"] and "multiple of 189 values" in text and "got 369" in text
    message = poses_to_proto(frame_with_lags(hands, count=9), 3)  # 7 further lags: one too many
    fields, text = _refused_field(message, hands)
    assert fields == ["hands[0].further_lag_covariance"] and "at most 1134" in text and "got 1323" in text
    assert poses_from_proto(poses_to_proto(frame_with_lags(hands, count=8), 3), hands).lag_covariance.shape[2] == 8
    message = poses_to_proto(frame_with_lags(hands, count=4), 3)
    del message.hands[0].lag_covariance[:]  # field 11 without field 9
    fields, text = _refused_field(message, hands)
    assert fields == ["hands[0].further_lag_covariance"] and "must come with lag_covariance" in text
    message = poses_to_proto(frame_with_lags(hands, count=4), 3)
    del message.hands[1].further_lag_covariance[:]  # the second hand of 2 lags, the first of 4
    fields, text = _refused_field(message, hands)
    assert fields == ["hands[1].further_lag_covariance"] and "4 in all" in text and "got 2" in text


def frame_with_bias(hands) -> FramePoses:
    """frame_with_lags with a smoothing bias of a few millimetres, NaN on the second hand's
    invalid joints."""
    sent = frame_with_lags(hands)
    sent.valid[1, 15:] = False
    bias = np.random.default_rng(4).normal(0, 3e-3, size=(2, 21, 3))
    bias[1, 15:] = np.nan
    return dataclasses.replace(sent, smoothing_bias=bias)


def test_poses_carry_their_smoothing_bias(hands):
    sent = frame_with_bias(hands)
    message = poses_to_proto(sent, 3)
    assert [len(p.smoothing_bias) for p in message.hands] == [21 * 3] * 2
    back = poses_from_proto(pb.FramePoses.FromString(message.SerializeToString()), hands)
    np.testing.assert_array_equal(back.smoothing_bias, sent.smoothing_bias.astype(np.float32))  # float32, NaN kept
    np.testing.assert_array_equal(back.lag_covariance, sent.lag_covariance.astype(np.float32))
    # Every other covariance kind and method has none: none is sent, and it reads as None.
    plain = poses_to_proto(dataclasses.replace(sent, smoothing_bias=None), 3)
    assert [len(p.smoothing_bias) for p in plain.hands] == [0, 0]
    assert poses_from_proto(plain, hands).smoothing_bias is None


def test_the_smoothing_bias_is_compatible_with_the_schema_before_it(hands):
    """An older client reads a HandPose with a smoothing bias as before (field 10 is unknown to
    it); a HandPose an older server wrote reads as poses without one, lag covariances kept."""
    OldHandPose = schema_without("smoothing_bias")
    sent = poses_to_proto(frame_with_bias(hands), 3)
    old = OldHandPose.FromString(sent.hands[0].SerializeToString())
    assert list(old.joints) == list(sent.hands[0].joints) and not hasattr(old, "smoothing_bias")
    np.testing.assert_array_equal(old.lag_covariance, sent.hands[0].lag_covariance)  # NaN where undefined

    back = poses_from_proto(as_an_older_server_sends(sent, OldHandPose), hands)
    assert back.smoothing_bias is None
    np.testing.assert_array_equal(back.lag_covariance, poses_from_proto(sent, hands).lag_covariance)


def test_a_smoothing_bias_of_the_wrong_size_is_named(hands):
    message = poses_to_proto(frame_with_bias(hands), 3)
    del message.hands[1].smoothing_bias[-3:]
    with pytest.raises(InvalidFields) as refused:
        poses_from_proto(message, hands)
    assert [v.field for v in refused.value.violations] == ["hands[1].smoothing_bias"]
    assert "must have 63 values ([21, 3]), got 60" in str(refused.value)


def test_a_sequence_keeps_its_smoothing_bias_frame_by_frame(hands):
    frames = [dataclasses.replace(frame_with_bias(hands), frame=t, time=t / 30) for t in range(3)]
    poses = Poses.from_frames(frames, hands)
    np.testing.assert_array_equal(poses.smoothing_bias, np.stack([f.smoothing_bias for f in frames]))
    np.testing.assert_array_equal(poses.frame(1).smoothing_bias, frames[1].smoothing_bias)


# ---- the server's status for each conversion error -----------------------------------------


def _unpacked(status: grpc.Status, kind):
    from google.rpc import status_pb2

    (packed,) = status_pb2.Status.FromString(dict(status.trailing_metadata)["grpc-status-details-bin"]).details
    message = kind()
    assert packed.Unpack(message)
    return message


def test_conversion_errors_become_the_documented_statuses():
    invalid = from_wire(InvalidFields.of("rig.cameras[1].matrix", "must hold 9 numbers, got 3"))
    status = invalid.to_status()
    assert status.code == grpc.StatusCode.INVALID_ARGUMENT and status.details == "rig.cameras[1].matrix: must hold 9 numbers, got 3"
    bad = _unpacked(status, error_details_pb2.BadRequest)
    assert [(v.field, v.description) for v in bad.field_violations] == [("rig.cameras[1].matrix", "must hold 9 numbers, got 3")]
    assert invalid.reason == "invalid_argument"

    quota = from_wire(OverLimit("cameras_per_rig", "at most 6 cameras per rig, got 7"))
    status = quota.to_status()
    assert status.code == grpc.StatusCode.RESOURCE_EXHAUSTED and status.details == "cameras_per_rig: at most 6 cameras per rig, got 7"
    assert [v.subject for v in _unpacked(status, error_details_pb2.QuotaFailure).violations] == ["cameras_per_rig"]
    assert quota.reason == "quota:cameras_per_rig"

    gap = from_wire(SequenceGap("frame.sequence", "expected sequence number 1, got 3"))
    status = gap.to_status()
    assert status.code == grpc.StatusCode.FAILED_PRECONDITION and status.details == "frame.sequence: expected sequence number 1, got 3"
    (violation,) = _unpacked(status, error_details_pb2.PreconditionFailure).violations
    assert (violation.type, violation.subject, violation.description) == ("SEQUENCE_GAP", "frame.sequence", "expected sequence number 1, got 3")
    assert gap.reason == "precondition:SEQUENCE_GAP"
