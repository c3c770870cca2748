"""Wire messages <-> domain objects, validating every field on the way in.

The only module that imports both the generated stubs and the estimators; the server and the
client library both use it, so it lives with the stubs rather than on either side. Each
``*_from_proto`` function either returns a domain object or raises a :class:`WireError`:
:class:`InvalidFields` with every violation it found, each named by its field path
(``rig.cameras[1].matrix``), so a client can fix all of them at once; :class:`OverLimit` for a
count over the caller's limit; :class:`SequenceGap` for a frame that skips ahead. The server
turns them into gRPC statuses (service/errors.py). The reverse functions serve the client.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

import numpy as np
from google.protobuf import struct_pb2
from handgraph.estimators.camera import (
    DISTORTION_LENGTHS,
    FAR_OUTSIDE_IMAGE,
    MAX_IMAGE_SIDE,
    CalibrationError,
    Camera,
    Rig,
    far_outside_image,
)
from handgraph.estimators.association import FrameObservations, ViewHands
from handgraph.estimators.config import ConfigError, EstimatorConfig
from handgraph.estimators.kinematics import Kinematics, KinematicsConfig, MetricRow
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import COVARIANCE_LAGS, MAX_COVARIANCE_LAGS, Detections, FrameDetections, FramePoses, HandSlot

from . import handgraph_pb2 as pb

SESSION_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
SIDES = ("left", "right")
DEFAULT_HANDS = (HandSlot("left"), HandSlot("right"))


# ---- what a message can get wrong -----------------------------------------------------------


@dataclass(frozen=True)
class FieldViolation:
    field: str  # a field path such as "rig.cameras[2].matrix"
    description: str


def describe(violations: list[FieldViolation]) -> str:
    """One line for a list of violations: the first, and how many more there are."""
    if not violations:
        raise ValueError("a refusal needs at least one field violation")
    first = violations[0]
    more = f" (and {len(violations) - 1} more)" if len(violations) > 1 else ""
    return f"{first.field}: {first.description}{more}"


class WireError(Exception):
    """A message the domain objects cannot be made from."""


class InvalidFields(WireError):
    """Malformed fields: every violation found, the first one in the message."""

    def __init__(self, violations: list[FieldViolation]):
        super().__init__(describe(violations))
        self.violations = list(violations)

    @classmethod
    def of(cls, field: str, description: str) -> InvalidFields:
        return cls([FieldViolation(field, description)])


class OverLimit(WireError):
    """More of something (``subject``: cameras_per_rig, hands_per_session) than allowed."""

    def __init__(self, subject: str, description: str):
        super().__init__(f"{subject}: {description}")
        self.subject = subject
        self.description = description


class SequenceGap(WireError):
    """A frame's sequence number is not the one expected next (``field`` names it)."""

    def __init__(self, field: str, description: str):
        super().__init__(f"{field}: {description}")
        self.field = field
        self.description = description


def check_session_id(session_id: str, field: str = "session_id", allow_empty: bool = False) -> str:
    if allow_empty and session_id == "":
        return session_id
    if not SESSION_ID.match(session_id):
        raise InvalidFields.of(field, f"must be 1-64 characters of [A-Za-z0-9._-], got {session_id[:80]!r}")
    return session_id


# ---- rig ------------------------------------------------------------------------------------


def rig_from_proto(message: pb.Rig, max_cameras: int, field: str = "rig") -> Rig:
    problems: list[FieldViolation] = []
    if not message.cameras:
        raise InvalidFields.of(f"{field}.cameras", "must hold at least 2 cameras")
    if len(message.cameras) < 2:
        problems.append(FieldViolation(f"{field}.cameras", "must hold at least 2 cameras, got 1"))
    if len(message.cameras) > max_cameras:
        raise OverLimit("cameras_per_rig", f"at most {max_cameras} cameras per rig, got {len(message.cameras)}")
    names: set[str] = set()
    cameras = []
    for i, cam in enumerate(message.cameras):
        path = f"{field}.cameras[{i}]"
        local = []
        if not cam.name or len(cam.name) > 128:
            local.append(FieldViolation(f"{path}.name", "must be 1-128 characters"))
        elif cam.name in names:
            local.append(FieldViolation(f"{path}.name", f"duplicate camera name {cam.name!r}"))
        names.add(cam.name)
        for name, value, limit in (("width", cam.width, MAX_IMAGE_SIDE), ("height", cam.height, MAX_IMAGE_SIDE)):
            if not 0 < value <= limit:
                local.append(FieldViolation(f"{path}.{name}", f"must be within [1, {limit}] pixels, got {value}"))
        for name, values, sizes in (
            ("matrix", cam.matrix, (9,)),
            ("rotation", cam.rotation, (9,)),
            ("translation", cam.translation, (3,)),
            ("distortion", cam.distortion, DISTORTION_LENGTHS),
        ):
            if len(values) not in sizes:
                local.append(FieldViolation(f"{path}.{name}", f"must hold {' or '.join(map(str, sizes))} numbers, got {len(values)}"))
            elif not all(math.isfinite(v) for v in values):
                local.append(FieldViolation(f"{path}.{name}", "must be finite"))
        if not local:
            try:
                cameras.append(
                    Camera(
                        name=cam.name,
                        K=np.reshape(cam.matrix, (3, 3)),
                        dist=np.asarray(cam.distortion, dtype=np.float64),
                        R=np.reshape(cam.rotation, (3, 3)),
                        t=np.asarray(cam.translation, dtype=np.float64),
                        size=(cam.width, cam.height),
                    )
                )
            except CalibrationError as error:
                # The camera's own checks (K's form and ranges, a proper rotation, distances).
                sub = _WIRE_FIELD.get(error.field, error.field)
                local.append(FieldViolation(f"{path}.{sub}" if sub else path, str(error)))
        problems.extend(local)
    if problems:
        raise InvalidFields(problems)
    return Rig(tuple(cameras))


# The calibration file's keys (CalibrationError.field) that the wire spells differently.
_WIRE_FIELD = {"distortions": "distortion"}


def rig_to_proto(rig: Rig) -> pb.Rig:
    return pb.Rig(
        cameras=[
            pb.Camera(
                name=cam.name,
                width=int(cam.size[0]),
                height=int(cam.size[1]),
                matrix=np.asarray(cam.K, dtype=np.float64).ravel().tolist(),
                distortion=np.asarray(cam.dist, dtype=np.float64).ravel().tolist(),
                rotation=np.asarray(cam.R, dtype=np.float64).ravel().tolist(),
                translation=np.asarray(cam.t, dtype=np.float64).ravel().tolist(),
            )
            for cam in rig
        ]
    )


# ---- configuration and hands ----------------------------------------------------------------

_INT_FIELDS = {f.name for f in dataclasses.fields(EstimatorConfig) if str(f.type).startswith("int")}


def config_from_struct(struct: struct_pb2.Struct, field: str = "config") -> EstimatorConfig:
    # Not json_format.MessageToDict: it refuses NaN and infinities, which EstimatorConfig
    # must see to refuse them by name.
    values = {name: _plain(value) for name, value in struct.fields.items()}
    # Struct numbers are doubles: an integral value for an int field is that int.
    for name in _INT_FIELDS & set(values):
        value = values[name]
        if isinstance(value, float) and value.is_integer():
            values[name] = int(value)
    try:
        return EstimatorConfig.from_dict(values)
    except ConfigError as error:
        path = f"{field}.{error.field}" if error.field else field
        raise InvalidFields.of(path, str(error)) from None


def _plain(value: struct_pb2.Value):
    """A Struct value as Python: None, bool, float, str, list or dict."""
    kind = value.WhichOneof("kind")
    if kind == "list_value":
        return [_plain(v) for v in value.list_value.values]
    if kind == "struct_value":
        return {k: _plain(v) for k, v in value.struct_value.fields.items()}
    return None if kind in (None, "null_value") else getattr(value, kind)


def config_to_struct(config: EstimatorConfig | None) -> struct_pb2.Struct:
    """Only the fields that differ from the defaults travel: the server's defaults fill the rest."""
    struct = struct_pb2.Struct()
    if config is None:
        return struct
    defaults = EstimatorConfig().to_dict()
    changed = {k: v for k, v in config.to_dict().items() if v != defaults[k]}
    struct.update(json_safe(changed))
    return struct


def json_safe(value):
    """Tuples to lists and numpy scalars to Python numbers, as Struct accepts."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def hands_from_proto(hands, max_hands: int, field: str = "hands") -> tuple[HandSlot, ...]:
    if not hands:
        return DEFAULT_HANDS
    if len(hands) > max_hands:
        raise OverLimit("hands_per_session", f"at most {max_hands} hand slots, got {len(hands)}")
    problems, slots = [], []
    for i, hand in enumerate(hands):
        if hand.side not in SIDES:
            problems.append(FieldViolation(f"{field}[{i}].side", f"must be 'left' or 'right', got {hand.side[:40]!r}"))
        else:
            slots.append(HandSlot(hand.side, int(hand.track)))
    if len(set(slots)) != len(slots):
        problems.append(FieldViolation(field, "hand slots (side, track) must be distinct"))
    if problems:
        raise InvalidFields(problems)
    return tuple(slots)


def hands_to_proto(hands) -> list[pb.HandSlot]:
    return [slot_to_proto(h) for h in hands]


def slot_to_proto(slot: HandSlot) -> pb.HandSlot:
    message = pb.HandSlot(side=slot.side, track=slot.track)
    if slot.person is not None:
        message.person = slot.person
    return message


def slot_from_proto(message: pb.HandSlot) -> HandSlot:
    """A slot the server sent (poses): trusted, as the client trusts its answers."""
    return HandSlot(message.side, int(message.track), int(message.person) if message.HasField("person") else None)


def association_hands(config: EstimatorConfig) -> int:
    """The most 2D hands one camera view may list per frame in an association session: every
    person's two hands, and room for a duplicate detection or a bystander's hand."""
    return 2 * config.max_people + 2


# ---- frames ---------------------------------------------------------------------------------


def frame_from_proto(message: pb.Frame, rig: Rig, hands: tuple[HandSlot, ...], field: str) -> FrameDetections:
    """The detections of one frame: keypoints [C, H, 21, 2], confidence [C, H, 21]."""
    cameras = rig.names
    sizes = [camera.size for camera in rig]
    C, H = len(cameras), len(hands)
    problems = _frame_problems(message, field)
    keypoints = np.full((C, H, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((C, H, NUM_JOINTS))
    seen_cameras: set[int] = set()
    for v, view in enumerate(message.views):
        vpath = f"{field}.views[{v}]"
        problem = _camera_problem(view, C, seen_cameras, vpath)
        if problem is not None:
            problems.append(problem)
            continue
        seen_hands: set[int] = set()
        for k, hand in enumerate(view.hands):
            hpath = f"{vpath}.hands[{k}]"
            if hand.hand >= H:
                problems.append(FieldViolation(f"{hpath}.hand", f"must be a hand slot index below {H}, got {hand.hand}"))
                continue
            if hand.hand in seen_hands:
                problems.append(FieldViolation(f"{hpath}.hand", f"hand {hand.hand} appears twice in this view"))
                continue
            seen_hands.add(hand.hand)
            hints = [name for name in ("side", "view_track", "body") if _given(hand, name)]
            if hints:
                problems.append(FieldViolation(f"{hpath}.{hints[0]}", "is for association sessions only; this session's hands have slots (hand)"))
                continue
            observed = _hand_keypoints(hand, sizes[view.camera], hpath, problems)
            if observed is None:
                continue
            keypoints[view.camera, hand.hand], confidence[view.camera, hand.hand] = observed
    if problems:
        raise InvalidFields(problems)
    return FrameDetections(
        frame=int(message.frame),
        time=float(message.time),
        keypoints=keypoints,
        confidence=confidence,
        cameras=tuple(cameras),
        hands=tuple(hands),
    )


def _given(hand: pb.HandKeypoints, name: str) -> bool:
    return bool(hand.side) if name == "side" else hand.HasField(name)


def _hand_keypoints(hand: pb.HandKeypoints, size, hpath: str, problems: list[FieldViolation]):
    """One hand's keypoints [21, 2] (NaN where the confidence is 0) and confidence [21],
    checked against the camera's image ``size``; None (the violation added) when malformed."""
    if len(hand.keypoints) != 2 * NUM_JOINTS:
        problems.append(FieldViolation(f"{hpath}.keypoints", f"must hold {2 * NUM_JOINTS} numbers (21 x u, v), got {len(hand.keypoints)}"))
        return None
    if len(hand.confidence) != NUM_JOINTS:
        problems.append(FieldViolation(f"{hpath}.confidence", f"must hold {NUM_JOINTS} numbers, got {len(hand.confidence)}"))
        return None
    uv = np.asarray(hand.keypoints, dtype=np.float64).reshape(NUM_JOINTS, 2)
    conf = np.asarray(hand.confidence, dtype=np.float64)
    bad_conf = ~((conf >= 0.0) & (conf <= 1.0))  # NaN fails both
    if bad_conf.any():
        j = int(np.argmax(bad_conf))
        problems.append(FieldViolation(f"{hpath}.confidence[{j}]", f"must be within [0, 1], got {conf[j]}"))
        return None
    if np.isinf(uv).any():
        j = int(np.argmax(np.isinf(uv).any(axis=1)))
        problems.append(FieldViolation(f"{hpath}.keypoints[{2 * j}]", "must be finite or NaN (missing), got infinity"))
        return None
    width, height = size
    far = far_outside_image(uv, (width, height))
    if far.any():
        j = int(np.argmax(far))
        problems.append(FieldViolation(f"{hpath}.keypoints[{2 * j}]", f"joint {j} at ({uv[j, 0]:.6g}, {uv[j, 1]:.6g}) is more than {FAR_OUTSIDE_IMAGE} image sizes from the centre of the {width}x{height} image"))
        return None
    unplaced = (conf > 0) & ~np.isfinite(uv).all(axis=1)
    if unplaced.any():
        j = int(np.argmax(unplaced))
        problems.append(FieldViolation(f"{hpath}.keypoints[{2 * j}]", f"joint {j} has confidence {conf[j]} but no position (NaN)"))
        return None
    return np.where((conf > 0)[:, None], uv, np.nan), conf


def _frame_problems(message: pb.Frame, field: str) -> list[FieldViolation]:
    """The frame's own fields (not its views)."""
    problems = []
    if message.sequence < 0:
        problems.append(FieldViolation(f"{field}.sequence", f"must be >= 0, got {message.sequence}"))
    if not math.isfinite(message.time):
        problems.append(FieldViolation(f"{field}.time", "must be a finite number of seconds"))
    return problems


def _camera_problem(view: pb.CameraView, cameras: int, seen: set[int], vpath: str) -> FieldViolation | None:
    """What is wrong with the view's camera index (out of range, or seen twice), if anything."""
    if view.camera >= cameras:
        return FieldViolation(f"{vpath}.camera", f"must be a camera index below {cameras}, got {view.camera}")
    if view.camera in seen:
        return FieldViolation(f"{vpath}.camera", f"camera {view.camera} appears twice in this frame")
    seen.add(view.camera)
    return None


def observations_from_proto(message: pb.Frame, rig: Rig, max_hands: int, field: str, need_sides: bool = False) -> FrameObservations:
    """The frame of an association session: each view's 2D hands as listed, with their side
    labels (None where empty) and hints (-1 where not given), at most ``max_hands`` per view
    (see :func:`association_hands`). ``need_sides``: every hand must give its side (batch
    smoothing files each hand under its side)."""
    C = len(rig)
    sizes = [camera.size for camera in rig]
    problems = _frame_problems(message, field)
    lists = [[] for _ in range(C)]  # per camera: (keypoints, confidence, side, view_track, body)
    seen_cameras: set[int] = set()
    for v, view in enumerate(message.views):
        vpath = f"{field}.views[{v}]"
        problem = _camera_problem(view, C, seen_cameras, vpath)
        if problem is not None:
            problems.append(problem)
            continue
        if len(view.hands) > max_hands:
            problems.append(FieldViolation(f"{vpath}.hands", f"must hold at most {max_hands} hands (2 x config.max_people + 2), got {len(view.hands)}"))
            continue
        for k, hand in enumerate(view.hands):
            hpath = f"{vpath}.hands[{k}]"
            local = []
            if hand.hand != 0:
                local.append(FieldViolation(f"{hpath}.hand", "is not used in an association session (its hands have no slots): give side and hints"))
            if hand.side not in SIDES and (hand.side or need_sides):
                expected = "'left' or 'right'" if need_sides else "'left', 'right' or empty (unknown)"
                local.append(FieldViolation(f"{hpath}.side", f"must be {expected}, got {hand.side[:40]!r}"))
            for name in ("view_track", "body"):
                if hand.HasField(name) and getattr(hand, name) < 0:
                    local.append(FieldViolation(f"{hpath}.{name}", f"must be >= 0 when given, got {getattr(hand, name)}"))
            observed = _hand_keypoints(hand, sizes[view.camera], hpath, local)
            problems.extend(local)
            if local:
                continue
            track = hand.view_track if hand.HasField("view_track") else -1
            body = hand.body if hand.HasField("body") else -1
            lists[view.camera].append((*observed, hand.side or None, track, body))
    if problems:
        raise InvalidFields(problems)
    views = []
    for hands in lists:
        keypoints, confidence, sides, tracks, bodies = zip(*hands) if hands else ((), (), (), (), ())
        views.append(
            ViewHands(
                np.reshape(np.array(keypoints, dtype=np.float64), (-1, NUM_JOINTS, 2)),
                np.reshape(np.array(confidence, dtype=np.float64), (-1, NUM_JOINTS)),
                tuple(sides), np.array(tracks, dtype=np.int64), np.array(bodies, dtype=np.int64),
            )
        )
    return FrameObservations(int(message.frame), float(message.time), tuple(views))


def observations_to_proto(frame: FrameObservations, sequence: int) -> pb.Frame:
    """An association session's frame on the wire: every listed hand, in its view's order,
    with its side label and the hints it has; views with no hand are left out."""
    message = pb.Frame(sequence=sequence, frame=int(frame.frame), time=float(frame.time))
    for c, view in enumerate(frame.views):
        if not len(view):
            continue
        hands = []
        for n in range(len(view)):
            conf = view.confidence[n]
            uv = np.where((conf > 0)[:, None], view.keypoints[n], np.nan)
            hand = pb.HandKeypoints(keypoints=uv.ravel().tolist(), confidence=conf.tolist(), side=view.sides[n] or "")
            if view.view_tracks[n] >= 0:
                hand.view_track = int(view.view_tracks[n])
            if view.bodies[n] >= 0:
                hand.body = int(view.bodies[n])
            hands.append(hand)
        message.views.append(pb.CameraView(camera=c, hands=hands))
    return message


def unassigned_detections(frames: list[FrameObservations], cameras: tuple[str, ...]) -> Detections:
    """An association session's upload as Detections without identities (assigned False,
    docs/formats.md "Several people"): per view and frame, the hands of one side fill slots
    (side, 0), (side, 1), ... in listed order; hints go to view_track and body. Every hand must
    have a side (:func:`observations_from_proto` with ``need_sides``)."""
    per_side = {side: 1 for side in SIDES}  # at least one slot of each: the axis is never empty
    for frame in frames:
        for view in frame.views:
            for side in SIDES:
                per_side[side] = max(per_side[side], view.sides.count(side))
    hands = tuple(HandSlot(side, k) for side in SIDES for k in range(per_side[side]))
    slot_of = {hand: h for h, hand in enumerate(hands)}
    T, C, H = len(frames), len(cameras), len(hands)
    keypoints = np.full((T, C, H, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((T, C, H, NUM_JOINTS))
    view_track = np.full((T, C, H), -1, dtype=np.int64)
    body = np.full((T, C, H), -1, dtype=np.int64)
    for t, frame in enumerate(frames):
        for c, view in enumerate(frame.views):
            listed = {side: 0 for side in SIDES}
            for n, side in enumerate(view.sides):
                h = slot_of[HandSlot(side, listed[side])]
                listed[side] += 1
                keypoints[t, c, h], confidence[t, c, h] = view.keypoints[n], view.confidence[n]
                view_track[t, c, h], body[t, c, h] = view.view_tracks[n], view.bodies[n]
    return Detections(
        keypoints, confidence, np.array([f.frame for f in frames]), np.array([f.time for f in frames]), cameras, hands,
        assigned=False, view_track=view_track, body=body,
    )


def next_frame_from_proto(
    message: pb.Frame, expected: int, last_time: float, last_frame: float, rig: Rig, hands: tuple[HandSlot, ...], field: str
) -> FrameDetections:
    """:func:`frame_from_proto` for the frame that must come next in a sequence: sequence number
    ``expected`` (else :class:`SequenceGap`), time and frame number after the previous ones."""
    _check_sequence(message, expected, field)
    return _check_order(frame_from_proto(message, rig, hands, field), last_time, last_frame, field)


def next_observations_from_proto(
    message: pb.Frame, expected: int, last_time: float, last_frame: float, rig: Rig, max_hands: int, field: str,
    need_sides: bool = False,
) -> FrameObservations:
    """:func:`observations_from_proto` for the frame that must come next in a sequence, checked
    as :func:`next_frame_from_proto` checks it."""
    _check_sequence(message, expected, field)
    return _check_order(observations_from_proto(message, rig, max_hands, field, need_sides), last_time, last_frame, field)


def _check_sequence(message: pb.Frame, expected: int, field: str) -> None:
    if message.sequence != expected:
        raise SequenceGap(f"{field}.sequence", f"expected sequence number {expected}, got {message.sequence}")


def _check_order(frame, last_time: float, last_frame: float, field: str):
    if not frame.time > last_time:
        raise InvalidFields.of(f"{field}.time", f"must be after the previous frame's time {last_time}, got {frame.time}")
    if not frame.frame > last_frame:
        raise InvalidFields.of(f"{field}.frame", f"must be after the previous frame's number {int(last_frame)}, got {frame.frame}")
    return frame


def frame_to_proto(frame: FrameDetections, sequence: int) -> pb.Frame:
    """A frame of detections (cameras and hands in the session's order) on the wire; cameras
    and hands with no confident joint are left out."""
    message = pb.Frame(sequence=sequence, frame=int(frame.frame), time=float(frame.time))
    for c in range(len(frame.cameras)):
        hands = []
        for h in range(len(frame.hands)):
            conf = frame.confidence[c, h]
            if not np.any(conf > 0):
                continue
            uv = np.where((conf > 0)[:, None], frame.keypoints[c, h], np.nan)
            hands.append(pb.HandKeypoints(hand=h, keypoints=uv.ravel().tolist(), confidence=conf.tolist()))
        if hands:
            message.views.append(pb.CameraView(camera=c, hands=hands))
    return message


# ---- poses ----------------------------------------------------------------------------------


def poses_to_proto(poses: FramePoses, sequence: int) -> pb.FramePoses:
    """A frame's poses on the wire: the hands with a valid joint, each with its slot."""
    message = pb.FramePoses(
        sequence=sequence, frame=int(poses.frame), time=float(poses.time), solver_failed_hands=list(poses.solver_failed_hands),
        solver_failed_slots=[slot_to_proto(poses.hands[h]) for h in poses.solver_failed_hands],
    )
    for h in range(len(poses.hands)):
        if not np.any(poses.valid[h]):
            continue
        hand = pb.HandPose(
            hand=h,
            joints=np.asarray(poses.joints[h], dtype=np.float64).ravel().tolist(),
            valid=np.asarray(poses.valid[h], dtype=bool).tolist(),
            views=np.asarray(poses.views[h]).astype(np.int64).clip(0).tolist(),
            reprojection_error=np.asarray(poses.reprojection_error[h], dtype=np.float64).ravel().tolist(),
            slot=slot_to_proto(poses.hands[h]),
            single_view=poses.single_view is not None and bool(poses.single_view[h]),
        )
        if poses.covariance is not None:
            hand.covariance.extend(np.asarray(poses.covariance[h], dtype=np.float64).ravel().tolist())
        if poses.lag_covariance is not None:  # lags 1 and 2 in field 9, any further ones in field 11
            lags = np.asarray(poses.lag_covariance[h], dtype=np.float64)
            hand.lag_covariance.extend(lags[:, : len(COVARIANCE_LAGS)].ravel().tolist())
            hand.further_lag_covariance.extend(lags[:, len(COVARIANCE_LAGS) :].ravel().tolist())
        if poses.smoothing_bias is not None:
            hand.smoothing_bias.extend(np.asarray(poses.smoothing_bias[h], dtype=np.float64).ravel().tolist())
        message.hands.append(hand)
    return message


def poses_from_proto(message: pb.FramePoses, hands: tuple[HandSlot, ...] | None) -> FramePoses:
    """A frame's poses from the wire: hands the message leaves out are not valid.

    ``hands``: the session's slots, which HandPose.hand indexes; None for an association
    session, whose hands are the frame's own: the slots of the hands sent, then those of the
    hands the solver failed on (solver_failed_hands then indexes them)."""
    if hands is None:
        hands = tuple(slot_from_proto(hand.slot) for hand in message.hands)
        failed = tuple(slot_from_proto(slot) for slot in message.solver_failed_slots)
        hands += tuple(slot for slot in failed if slot not in hands)
        index = {hand: h for h, hand in enumerate(hands)}
        rows = [index[slot_from_proto(hand.slot)] for hand in message.hands]
        solver_failed = tuple(index[slot] for slot in failed)
    else:
        rows = [hand.hand for hand in message.hands]
        solver_failed = tuple(int(h) for h in message.solver_failed_hands)
    H = len(hands)
    joints = np.full((H, NUM_JOINTS, 3), np.nan)
    valid = np.zeros((H, NUM_JOINTS), dtype=bool)
    views = np.zeros((H, NUM_JOINTS), dtype=np.int64)
    reprojection = np.full((H, NUM_JOINTS), np.nan)
    covariance = lag_covariance = smoothing_bias = None
    single_view = np.zeros(H, dtype=bool)
    for i, (h, hand) in enumerate(zip(rows, message.hands)):
        single_view[h] = hand.single_view
        joints[h] = np.asarray(hand.joints, dtype=np.float64).reshape(NUM_JOINTS, 3)
        valid[h] = np.asarray(hand.valid, dtype=bool)
        views[h] = np.asarray(hand.views, dtype=np.int64)
        reprojection[h] = np.asarray(hand.reprojection_error, dtype=np.float64)
        if len(hand.covariance):
            if covariance is None:
                covariance = np.full((H, NUM_JOINTS, 3, 3), np.nan)
            covariance[h] = np.asarray(hand.covariance, dtype=np.float64).reshape(NUM_JOINTS, 3, 3)
        # A message from before the field (or without lags) has none: None, as a file without them;
        # one from before field 11 (or of 2 lags) has lags 1 and 2 only.
        if len(hand.lag_covariance) or len(hand.further_lag_covariance):
            lags = _lag_covariance(hand, f"hands[{i}]")
            if lag_covariance is None:  # the frame's L: its first hand's
                lag_covariance = np.full((H, NUM_JOINTS, lags.shape[1], 3, 3), np.nan)
            elif lags.shape[1] != lag_covariance.shape[2]:
                raise InvalidFields.of(
                    f"hands[{i}].further_lag_covariance",
                    f"must give the frame's every hand the same lags: {lag_covariance.shape[2]} in all, as its first hand's, got {lags.shape[1]}",
                )
            lag_covariance[h] = lags
        if len(hand.smoothing_bias):  # likewise: absent before field 10, and for every kind but "debiased"
            if smoothing_bias is None:
                smoothing_bias = np.full((H, NUM_JOINTS, 3), np.nan)
            smoothing_bias[h] = _shaped(hand.smoothing_bias, (NUM_JOINTS, 3), f"hands[{i}].smoothing_bias")
    return FramePoses(
        frame=int(message.frame),
        time=float(message.time),
        joints=joints,
        valid=valid,
        views=views,
        reprojection_error=reprojection,
        hands=tuple(hands),
        covariance=covariance,
        solver_failed_hands=solver_failed,
        single_view=single_view,
        lag_covariance=lag_covariance,
        smoothing_bias=smoothing_bias,
    )


# One hand's lag covariances on the wire: [21, 2, 3, 3], the lags of COVARIANCE_LAGS, in field 9;
# the further lags 3..L, [21, L - 2, 3, 3], in field 11 (none where L = 2).
LAG_COVARIANCE_SHAPE = (NUM_JOINTS, len(COVARIANCE_LAGS), 3, 3)
MAX_FURTHER_LAGS = MAX_COVARIANCE_LAGS - len(COVARIANCE_LAGS)


def _lag_covariance(hand: pb.HandPose, field: str) -> np.ndarray:
    """A HandPose's lag covariances [21, L, 3, 3]: field 9's lags 1 and 2, then field 11's
    further lags (L - 2 of 21 3x3 matrices each, at most MAX_FURTHER_LAGS); InvalidFields naming
    the hand's field when field 11 comes without field 9 or has a length that is not lags'."""
    further = hand.further_lag_covariance
    if len(further) and not len(hand.lag_covariance):
        raise InvalidFields.of(f"{field}.further_lag_covariance", "must come with lag_covariance (lags 1 and 2), which is absent")
    first = _shaped(hand.lag_covariance, LAG_COVARIANCE_SHAPE, f"{field}.lag_covariance")
    per_lag = NUM_JOINTS * 9
    count = len(further) // per_lag
    if len(further) % per_lag or count > MAX_FURTHER_LAGS:
        raise InvalidFields.of(
            f"{field}.further_lag_covariance",
            f"must have a multiple of {per_lag} values ([21, L - 2, 3, 3], lags 3 to L, L <= {MAX_COVARIANCE_LAGS}: "
            f"at most {MAX_FURTHER_LAGS * per_lag}), got {len(further)}",
        )
    if not count:
        return first
    return np.concatenate([first, _shaped(further, (NUM_JOINTS, count, 3, 3), f"{field}.further_lag_covariance")], axis=1)


def _shaped(values, shape: tuple[int, ...], field: str) -> np.ndarray:
    """A HandPose's repeated field as an array of ``shape`` (its lag covariances [21, 2, 3, 3],
    its smoothing bias [21, 3]); InvalidFields naming ``field`` when there are not that many
    values."""
    expected = math.prod(shape)
    if len(values) != expected:
        raise InvalidFields.of(field, f"must have {expected} values ({list(shape)}), got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(shape)


# ---- motion metrics -------------------------------------------------------------------------


# Shortest metrics window a request may ask for: the derivatives' smoothing window is 0.5 s, and
# each window adds ~200 rows (two hands), which must fit the responses.
MIN_KINEMATICS_WINDOW_S = 1.0


@dataclass(frozen=True)
class KinematicsSpan:
    """Motion metrics (the Kinematics message) and the frames they come from: how many, and the
    first's and last's time (s; NaN without frames)."""

    metrics: Kinematics
    frames: int
    first_time_s: float
    last_time_s: float


def kinematics_config(
    window_s: float, resamples: int | None, max_resamples: int, default_resamples: int, window_field: str, resamples_field: str
) -> KinematicsConfig:
    """The metrics' parameters from a request: windows of ``window_s`` (0: the default 10 s),
    ``resamples`` noise draws (None: ``default_resamples``), at most ``max_resamples``."""
    problems = []
    if not (math.isfinite(window_s) and (window_s == 0 or window_s >= MIN_KINEMATICS_WINDOW_S)):
        problems.append(
            FieldViolation(window_field, f"must be at least {MIN_KINEMATICS_WINDOW_S:g} s (0: {KinematicsConfig.window_s:g} s), got {window_s!r}")
        )
    resamples = default_resamples if resamples is None else resamples
    if resamples > max_resamples:
        problems.append(FieldViolation(resamples_field, f"at most {max_resamples} noise draws, got {resamples}"))
    if problems:
        raise InvalidFields(problems)
    return KinematicsConfig(window_s=window_s or KinematicsConfig.window_s, resamples=resamples)


def kinematics_to_proto(span: KinematicsSpan) -> pb.Kinematics:
    metrics = span.metrics
    rows = [
        pb.MetricRow(
            person=row.person, hand=row.hand, point=row.point, window_start_s=row.window_start_s, window_end_s=row.window_end_s,
            metric=row.metric, value=row.value, ci_low=row.ci_low, ci_high=row.ci_high, unit=row.unit,
        )  # fmt: skip
        for row in metrics.rows
    ]
    return pb.Kinematics(
        rows=rows, notes=metrics.notes, uncertainty=metrics.uncertainty, frames=span.frames,
        first_time_s=span.first_time_s, last_time_s=span.last_time_s,
    )  # fmt: skip


def kinematics_from_proto(message: pb.Kinematics) -> KinematicsSpan:
    """The metrics as estimators.kinematics gives them (the client's side: no validation)."""
    rows = [
        MetricRow(
            row.person if row.HasField("person") else None, row.hand, row.point, row.window_start_s, row.window_end_s,
            row.metric, row.value, row.ci_low, row.ci_high, row.unit,
        )  # fmt: skip
        for row in message.rows
    ]
    metrics = Kinematics(rows, list(message.notes), message.uncertainty)
    return KinematicsSpan(metrics, int(message.frames), message.first_time_s, message.last_time_s)
