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
from handgraph.estimators.config import ConfigError, EstimatorConfig
from handgraph.estimators.skeleton import NUM_JOINTS
from handgraph.estimators.types import FrameDetections, FramePoses, HandSlot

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
    return [pb.HandSlot(side=h.side, track=h.track) for h in hands]


# ---- frames ---------------------------------------------------------------------------------


def frame_from_proto(message: pb.Frame, rig: Rig, hands: tuple[HandSlot, ...], field: str) -> FrameDetections:
    """The detections of one frame: keypoints [C, H, 21, 2], confidence [C, H, 21]."""
    cameras = rig.names
    sizes = [camera.size for camera in rig]
    C, H = len(cameras), len(hands)
    problems: list[FieldViolation] = []
    if message.sequence < 0:
        problems.append(FieldViolation(f"{field}.sequence", f"must be >= 0, got {message.sequence}"))
    if not math.isfinite(message.time):
        problems.append(FieldViolation(f"{field}.time", "must be a finite number of seconds"))
    keypoints = np.full((C, H, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((C, H, NUM_JOINTS))
    seen_cameras: set[int] = set()
    for v, view in enumerate(message.views):
        vpath = f"{field}.views[{v}]"
        if view.camera >= C:
            problems.append(FieldViolation(f"{vpath}.camera", f"must be a camera index below {C}, got {view.camera}"))
            continue
        if view.camera in seen_cameras:
            problems.append(FieldViolation(f"{vpath}.camera", f"camera {view.camera} appears twice in this frame"))
            continue
        seen_cameras.add(view.camera)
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
            if len(hand.keypoints) != 2 * NUM_JOINTS:
                problems.append(FieldViolation(f"{hpath}.keypoints", f"must hold {2 * NUM_JOINTS} numbers (21 x u, v), got {len(hand.keypoints)}"))
                continue
            if len(hand.confidence) != NUM_JOINTS:
                problems.append(FieldViolation(f"{hpath}.confidence", f"must hold {NUM_JOINTS} numbers, got {len(hand.confidence)}"))
                continue
            uv = np.asarray(hand.keypoints, dtype=np.float64).reshape(NUM_JOINTS, 2)
            conf = np.asarray(hand.confidence, dtype=np.float64)
            bad_conf = ~((conf >= 0.0) & (conf <= 1.0))  # NaN fails both
            if bad_conf.any():
                j = int(np.argmax(bad_conf))
                problems.append(FieldViolation(f"{hpath}.confidence[{j}]", f"must be within [0, 1], got {conf[j]}"))
                continue
            if np.isinf(uv).any():
                j = int(np.argmax(np.isinf(uv).any(axis=1)))
                problems.append(FieldViolation(f"{hpath}.keypoints[{2 * j}]", "must be finite or NaN (missing), got infinity"))
                continue
            width, height = sizes[view.camera]
            far = far_outside_image(uv, (width, height))
            if far.any():
                j = int(np.argmax(far))
                problems.append(FieldViolation(f"{hpath}.keypoints[{2 * j}]", f"joint {j} at ({uv[j, 0]:.6g}, {uv[j, 1]:.6g}) is more than {FAR_OUTSIDE_IMAGE} image sizes from the centre of the {width}x{height} image"))
                continue
            unplaced = (conf > 0) & ~np.isfinite(uv).all(axis=1)
            if unplaced.any():
                j = int(np.argmax(unplaced))
                problems.append(FieldViolation(f"{hpath}.keypoints[{2 * j}]", f"joint {j} has confidence {conf[j]} but no position (NaN)"))
                continue
            keypoints[view.camera, hand.hand] = np.where((conf > 0)[:, None], uv, np.nan)
            confidence[view.camera, hand.hand] = conf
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


def next_frame_from_proto(
    message: pb.Frame, expected: int, last_time: float, last_frame: float, rig: Rig, hands: tuple[HandSlot, ...], field: str
) -> FrameDetections:
    """:func:`frame_from_proto` for the frame that must come next in a sequence: sequence number
    ``expected`` (else :class:`SequenceGap`), time and frame number after the previous ones."""
    if message.sequence != expected:
        raise SequenceGap(f"{field}.sequence", f"expected sequence number {expected}, got {message.sequence}")
    frame = frame_from_proto(message, rig, hands, field)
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
    message = pb.FramePoses(
        sequence=sequence, frame=int(poses.frame), time=float(poses.time), solver_failed_hands=list(poses.solver_failed_hands)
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
        )
        if poses.covariance is not None:
            hand.covariance.extend(np.asarray(poses.covariance[h], dtype=np.float64).ravel().tolist())
        message.hands.append(hand)
    return message


def poses_from_proto(message: pb.FramePoses, hands: tuple[HandSlot, ...]) -> FramePoses:
    """A frame's poses from the wire: hands the message leaves out are not valid."""
    H = len(hands)
    joints = np.full((H, NUM_JOINTS, 3), np.nan)
    valid = np.zeros((H, NUM_JOINTS), dtype=bool)
    views = np.zeros((H, NUM_JOINTS), dtype=np.int64)
    reprojection = np.full((H, NUM_JOINTS), np.nan)
    covariance = None
    for hand in message.hands:
        h = hand.hand
        joints[h] = np.asarray(hand.joints, dtype=np.float64).reshape(NUM_JOINTS, 3)
        valid[h] = np.asarray(hand.valid, dtype=bool)
        views[h] = np.asarray(hand.views, dtype=np.int64)
        reprojection[h] = np.asarray(hand.reprojection_error, dtype=np.float64)
        if len(hand.covariance):
            if covariance is None:
                covariance = np.full((H, NUM_JOINTS, 3, 3), np.nan)
            covariance[h] = np.asarray(hand.covariance, dtype=np.float64).reshape(NUM_JOINTS, 3, 3)
    return FramePoses(
        frame=int(message.frame),
        time=float(message.time),
        joints=joints,
        valid=valid,
        views=views,
        reprojection_error=reprojection,
        hands=tuple(hands),
        covariance=covariance,
        solver_failed_hands=tuple(int(h) for h in message.solver_failed_hands),
    )
