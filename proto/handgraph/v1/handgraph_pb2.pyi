from google.protobuf import struct_pb2 as _struct_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Camera(_message.Message):
    __slots__ = ("name", "width", "height", "matrix", "distortion", "rotation", "translation")
    NAME_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    MATRIX_FIELD_NUMBER: _ClassVar[int]
    DISTORTION_FIELD_NUMBER: _ClassVar[int]
    ROTATION_FIELD_NUMBER: _ClassVar[int]
    TRANSLATION_FIELD_NUMBER: _ClassVar[int]
    name: str
    width: int
    height: int
    matrix: _containers.RepeatedScalarFieldContainer[float]
    distortion: _containers.RepeatedScalarFieldContainer[float]
    rotation: _containers.RepeatedScalarFieldContainer[float]
    translation: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, name: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., matrix: _Optional[_Iterable[float]] = ..., distortion: _Optional[_Iterable[float]] = ..., rotation: _Optional[_Iterable[float]] = ..., translation: _Optional[_Iterable[float]] = ...) -> None: ...

class Rig(_message.Message):
    __slots__ = ("cameras",)
    CAMERAS_FIELD_NUMBER: _ClassVar[int]
    cameras: _containers.RepeatedCompositeFieldContainer[Camera]
    def __init__(self, cameras: _Optional[_Iterable[_Union[Camera, _Mapping]]] = ...) -> None: ...

class HandSlot(_message.Message):
    __slots__ = ("side", "track", "person")
    SIDE_FIELD_NUMBER: _ClassVar[int]
    TRACK_FIELD_NUMBER: _ClassVar[int]
    PERSON_FIELD_NUMBER: _ClassVar[int]
    side: str
    track: int
    person: int
    def __init__(self, side: _Optional[str] = ..., track: _Optional[int] = ..., person: _Optional[int] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("session_id", "rig", "config", "hands", "associate")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    RIG_FIELD_NUMBER: _ClassVar[int]
    CONFIG_FIELD_NUMBER: _ClassVar[int]
    HANDS_FIELD_NUMBER: _ClassVar[int]
    ASSOCIATE_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    rig: Rig
    config: _struct_pb2.Struct
    hands: _containers.RepeatedCompositeFieldContainer[HandSlot]
    associate: bool
    def __init__(self, session_id: _Optional[str] = ..., rig: _Optional[_Union[Rig, _Mapping]] = ..., config: _Optional[_Union[_struct_pb2.Struct, _Mapping]] = ..., hands: _Optional[_Iterable[_Union[HandSlot, _Mapping]]] = ..., associate: _Optional[bool] = ...) -> None: ...

class GetSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class CloseSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class Session(_message.Message):
    __slots__ = ("session_id", "state", "cameras", "hands", "committed_sequence", "created_unix_s", "expires_unix_s", "associate")
    class State(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        STATE_UNSPECIFIED: _ClassVar[Session.State]
        OPEN: _ClassVar[Session.State]
        CLOSED: _ClassVar[Session.State]
    STATE_UNSPECIFIED: Session.State
    OPEN: Session.State
    CLOSED: Session.State
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    CAMERAS_FIELD_NUMBER: _ClassVar[int]
    HANDS_FIELD_NUMBER: _ClassVar[int]
    COMMITTED_SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    CREATED_UNIX_S_FIELD_NUMBER: _ClassVar[int]
    EXPIRES_UNIX_S_FIELD_NUMBER: _ClassVar[int]
    ASSOCIATE_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    state: Session.State
    cameras: _containers.RepeatedScalarFieldContainer[str]
    hands: _containers.RepeatedCompositeFieldContainer[HandSlot]
    committed_sequence: int
    created_unix_s: float
    expires_unix_s: float
    associate: bool
    def __init__(self, session_id: _Optional[str] = ..., state: _Optional[_Union[Session.State, str]] = ..., cameras: _Optional[_Iterable[str]] = ..., hands: _Optional[_Iterable[_Union[HandSlot, _Mapping]]] = ..., committed_sequence: _Optional[int] = ..., created_unix_s: _Optional[float] = ..., expires_unix_s: _Optional[float] = ..., associate: _Optional[bool] = ...) -> None: ...

class HandKeypoints(_message.Message):
    __slots__ = ("hand", "keypoints", "confidence", "side", "view_track", "body")
    HAND_FIELD_NUMBER: _ClassVar[int]
    KEYPOINTS_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    SIDE_FIELD_NUMBER: _ClassVar[int]
    VIEW_TRACK_FIELD_NUMBER: _ClassVar[int]
    BODY_FIELD_NUMBER: _ClassVar[int]
    hand: int
    keypoints: _containers.RepeatedScalarFieldContainer[float]
    confidence: _containers.RepeatedScalarFieldContainer[float]
    side: str
    view_track: int
    body: int
    def __init__(self, hand: _Optional[int] = ..., keypoints: _Optional[_Iterable[float]] = ..., confidence: _Optional[_Iterable[float]] = ..., side: _Optional[str] = ..., view_track: _Optional[int] = ..., body: _Optional[int] = ...) -> None: ...

class CameraView(_message.Message):
    __slots__ = ("camera", "hands")
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    HANDS_FIELD_NUMBER: _ClassVar[int]
    camera: int
    hands: _containers.RepeatedCompositeFieldContainer[HandKeypoints]
    def __init__(self, camera: _Optional[int] = ..., hands: _Optional[_Iterable[_Union[HandKeypoints, _Mapping]]] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("sequence", "frame", "time", "views")
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    VIEWS_FIELD_NUMBER: _ClassVar[int]
    sequence: int
    frame: int
    time: float
    views: _containers.RepeatedCompositeFieldContainer[CameraView]
    def __init__(self, sequence: _Optional[int] = ..., frame: _Optional[int] = ..., time: _Optional[float] = ..., views: _Optional[_Iterable[_Union[CameraView, _Mapping]]] = ...) -> None: ...

class HandPose(_message.Message):
    __slots__ = ("hand", "joints", "valid", "views", "reprojection_error", "covariance", "slot", "single_view", "lag_covariance", "smoothing_bias", "further_lag_covariance")
    HAND_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    VALID_FIELD_NUMBER: _ClassVar[int]
    VIEWS_FIELD_NUMBER: _ClassVar[int]
    REPROJECTION_ERROR_FIELD_NUMBER: _ClassVar[int]
    COVARIANCE_FIELD_NUMBER: _ClassVar[int]
    SLOT_FIELD_NUMBER: _ClassVar[int]
    SINGLE_VIEW_FIELD_NUMBER: _ClassVar[int]
    LAG_COVARIANCE_FIELD_NUMBER: _ClassVar[int]
    SMOOTHING_BIAS_FIELD_NUMBER: _ClassVar[int]
    FURTHER_LAG_COVARIANCE_FIELD_NUMBER: _ClassVar[int]
    hand: int
    joints: _containers.RepeatedScalarFieldContainer[float]
    valid: _containers.RepeatedScalarFieldContainer[bool]
    views: _containers.RepeatedScalarFieldContainer[int]
    reprojection_error: _containers.RepeatedScalarFieldContainer[float]
    covariance: _containers.RepeatedScalarFieldContainer[float]
    slot: HandSlot
    single_view: bool
    lag_covariance: _containers.RepeatedScalarFieldContainer[float]
    smoothing_bias: _containers.RepeatedScalarFieldContainer[float]
    further_lag_covariance: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, hand: _Optional[int] = ..., joints: _Optional[_Iterable[float]] = ..., valid: _Optional[_Iterable[bool]] = ..., views: _Optional[_Iterable[int]] = ..., reprojection_error: _Optional[_Iterable[float]] = ..., covariance: _Optional[_Iterable[float]] = ..., slot: _Optional[_Union[HandSlot, _Mapping]] = ..., single_view: _Optional[bool] = ..., lag_covariance: _Optional[_Iterable[float]] = ..., smoothing_bias: _Optional[_Iterable[float]] = ..., further_lag_covariance: _Optional[_Iterable[float]] = ...) -> None: ...

class FramePoses(_message.Message):
    __slots__ = ("sequence", "frame", "time", "hands", "solver_failed_hands", "solver_failed_slots")
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    HANDS_FIELD_NUMBER: _ClassVar[int]
    SOLVER_FAILED_HANDS_FIELD_NUMBER: _ClassVar[int]
    SOLVER_FAILED_SLOTS_FIELD_NUMBER: _ClassVar[int]
    sequence: int
    frame: int
    time: float
    hands: _containers.RepeatedCompositeFieldContainer[HandPose]
    solver_failed_hands: _containers.RepeatedScalarFieldContainer[int]
    solver_failed_slots: _containers.RepeatedCompositeFieldContainer[HandSlot]
    def __init__(self, sequence: _Optional[int] = ..., frame: _Optional[int] = ..., time: _Optional[float] = ..., hands: _Optional[_Iterable[_Union[HandPose, _Mapping]]] = ..., solver_failed_hands: _Optional[_Iterable[int]] = ..., solver_failed_slots: _Optional[_Iterable[_Union[HandSlot, _Mapping]]] = ...) -> None: ...

class StreamOpen(_message.Message):
    __slots__ = ("session_id", "resend_results_from")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    RESEND_RESULTS_FROM_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    resend_results_from: int
    def __init__(self, session_id: _Optional[str] = ..., resend_results_from: _Optional[int] = ...) -> None: ...

class StreamRequest(_message.Message):
    __slots__ = ("open", "frame")
    OPEN_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    open: StreamOpen
    frame: Frame
    def __init__(self, open: _Optional[_Union[StreamOpen, _Mapping]] = ..., frame: _Optional[_Union[Frame, _Mapping]] = ...) -> None: ...

class Opened(_message.Message):
    __slots__ = ("session_id", "committed_sequence")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    COMMITTED_SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    committed_sequence: int
    def __init__(self, session_id: _Optional[str] = ..., committed_sequence: _Optional[int] = ...) -> None: ...

class Ack(_message.Message):
    __slots__ = ("committed_sequence", "lag_frames", "skipped_frames")
    COMMITTED_SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    LAG_FRAMES_FIELD_NUMBER: _ClassVar[int]
    SKIPPED_FRAMES_FIELD_NUMBER: _ClassVar[int]
    committed_sequence: int
    lag_frames: int
    skipped_frames: int
    def __init__(self, committed_sequence: _Optional[int] = ..., lag_frames: _Optional[int] = ..., skipped_frames: _Optional[int] = ...) -> None: ...

class Skipped(_message.Message):
    __slots__ = ("first_sequence", "last_sequence", "lag_s")
    FIRST_SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    LAST_SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    LAG_S_FIELD_NUMBER: _ClassVar[int]
    first_sequence: int
    last_sequence: int
    lag_s: float
    def __init__(self, first_sequence: _Optional[int] = ..., last_sequence: _Optional[int] = ..., lag_s: _Optional[float] = ...) -> None: ...

class StreamResponse(_message.Message):
    __slots__ = ("opened", "ack", "result", "revision", "skipped")
    OPENED_FIELD_NUMBER: _ClassVar[int]
    ACK_FIELD_NUMBER: _ClassVar[int]
    RESULT_FIELD_NUMBER: _ClassVar[int]
    REVISION_FIELD_NUMBER: _ClassVar[int]
    SKIPPED_FIELD_NUMBER: _ClassVar[int]
    opened: Opened
    ack: Ack
    result: FramePoses
    revision: FramePoses
    skipped: Skipped
    def __init__(self, opened: _Optional[_Union[Opened, _Mapping]] = ..., ack: _Optional[_Union[Ack, _Mapping]] = ..., result: _Optional[_Union[FramePoses, _Mapping]] = ..., revision: _Optional[_Union[FramePoses, _Mapping]] = ..., skipped: _Optional[_Union[Skipped, _Mapping]] = ...) -> None: ...

class SmoothHeader(_message.Message):
    __slots__ = ("session_id", "method", "kinematics", "kinematics_window_s", "kinematics_resamples")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    KINEMATICS_FIELD_NUMBER: _ClassVar[int]
    KINEMATICS_WINDOW_S_FIELD_NUMBER: _ClassVar[int]
    KINEMATICS_RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    method: str
    kinematics: bool
    kinematics_window_s: float
    kinematics_resamples: int
    def __init__(self, session_id: _Optional[str] = ..., method: _Optional[str] = ..., kinematics: _Optional[bool] = ..., kinematics_window_s: _Optional[float] = ..., kinematics_resamples: _Optional[int] = ...) -> None: ...

class FrameChunk(_message.Message):
    __slots__ = ("frames",)
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    frames: _containers.RepeatedCompositeFieldContainer[Frame]
    def __init__(self, frames: _Optional[_Iterable[_Union[Frame, _Mapping]]] = ...) -> None: ...

class SmoothRequest(_message.Message):
    __slots__ = ("header", "chunk")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CHUNK_FIELD_NUMBER: _ClassVar[int]
    header: SmoothHeader
    chunk: FrameChunk
    def __init__(self, header: _Optional[_Union[SmoothHeader, _Mapping]] = ..., chunk: _Optional[_Union[FrameChunk, _Mapping]] = ...) -> None: ...

class SmoothProgress(_message.Message):
    __slots__ = ("frames_received", "frames_done", "frames_total")
    FRAMES_RECEIVED_FIELD_NUMBER: _ClassVar[int]
    FRAMES_DONE_FIELD_NUMBER: _ClassVar[int]
    FRAMES_TOTAL_FIELD_NUMBER: _ClassVar[int]
    frames_received: int
    frames_done: int
    frames_total: int
    def __init__(self, frames_received: _Optional[int] = ..., frames_done: _Optional[int] = ..., frames_total: _Optional[int] = ...) -> None: ...

class PoseChunk(_message.Message):
    __slots__ = ("frames",)
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    frames: _containers.RepeatedCompositeFieldContainer[FramePoses]
    def __init__(self, frames: _Optional[_Iterable[_Union[FramePoses, _Mapping]]] = ...) -> None: ...

class SmoothSummary(_message.Message):
    __slots__ = ("frames", "method", "solve_s", "info", "kinematics")
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    SOLVE_S_FIELD_NUMBER: _ClassVar[int]
    INFO_FIELD_NUMBER: _ClassVar[int]
    KINEMATICS_FIELD_NUMBER: _ClassVar[int]
    frames: int
    method: str
    solve_s: float
    info: _struct_pb2.Struct
    kinematics: Kinematics
    def __init__(self, frames: _Optional[int] = ..., method: _Optional[str] = ..., solve_s: _Optional[float] = ..., info: _Optional[_Union[_struct_pb2.Struct, _Mapping]] = ..., kinematics: _Optional[_Union[Kinematics, _Mapping]] = ...) -> None: ...

class SmoothResponse(_message.Message):
    __slots__ = ("progress", "chunk", "summary")
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    CHUNK_FIELD_NUMBER: _ClassVar[int]
    SUMMARY_FIELD_NUMBER: _ClassVar[int]
    progress: SmoothProgress
    chunk: PoseChunk
    summary: SmoothSummary
    def __init__(self, progress: _Optional[_Union[SmoothProgress, _Mapping]] = ..., chunk: _Optional[_Union[PoseChunk, _Mapping]] = ..., summary: _Optional[_Union[SmoothSummary, _Mapping]] = ...) -> None: ...

class MetricRow(_message.Message):
    __slots__ = ("person", "hand", "point", "window_start_s", "window_end_s", "metric", "value", "ci_low", "ci_high", "unit")
    PERSON_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    POINT_FIELD_NUMBER: _ClassVar[int]
    WINDOW_START_S_FIELD_NUMBER: _ClassVar[int]
    WINDOW_END_S_FIELD_NUMBER: _ClassVar[int]
    METRIC_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    CI_LOW_FIELD_NUMBER: _ClassVar[int]
    CI_HIGH_FIELD_NUMBER: _ClassVar[int]
    UNIT_FIELD_NUMBER: _ClassVar[int]
    person: int
    hand: str
    point: str
    window_start_s: float
    window_end_s: float
    metric: str
    value: float
    ci_low: float
    ci_high: float
    unit: str
    def __init__(self, person: _Optional[int] = ..., hand: _Optional[str] = ..., point: _Optional[str] = ..., window_start_s: _Optional[float] = ..., window_end_s: _Optional[float] = ..., metric: _Optional[str] = ..., value: _Optional[float] = ..., ci_low: _Optional[float] = ..., ci_high: _Optional[float] = ..., unit: _Optional[str] = ...) -> None: ...

class Kinematics(_message.Message):
    __slots__ = ("rows", "notes", "uncertainty", "frames", "first_time_s", "last_time_s")
    ROWS_FIELD_NUMBER: _ClassVar[int]
    NOTES_FIELD_NUMBER: _ClassVar[int]
    UNCERTAINTY_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    FIRST_TIME_S_FIELD_NUMBER: _ClassVar[int]
    LAST_TIME_S_FIELD_NUMBER: _ClassVar[int]
    rows: _containers.RepeatedCompositeFieldContainer[MetricRow]
    notes: _containers.RepeatedScalarFieldContainer[str]
    uncertainty: str
    frames: int
    first_time_s: float
    last_time_s: float
    def __init__(self, rows: _Optional[_Iterable[_Union[MetricRow, _Mapping]]] = ..., notes: _Optional[_Iterable[str]] = ..., uncertainty: _Optional[str] = ..., frames: _Optional[int] = ..., first_time_s: _Optional[float] = ..., last_time_s: _Optional[float] = ...) -> None: ...

class GetKinematicsRequest(_message.Message):
    __slots__ = ("session_id", "window_s", "since_s", "resamples")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    WINDOW_S_FIELD_NUMBER: _ClassVar[int]
    SINCE_S_FIELD_NUMBER: _ClassVar[int]
    RESAMPLES_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    window_s: float
    since_s: float
    resamples: int
    def __init__(self, session_id: _Optional[str] = ..., window_s: _Optional[float] = ..., since_s: _Optional[float] = ..., resamples: _Optional[int] = ...) -> None: ...

class GetServerRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ServerInfo(_message.Message):
    __slots__ = ("replica", "open_sessions", "live_streams", "stream_capacity")
    REPLICA_FIELD_NUMBER: _ClassVar[int]
    OPEN_SESSIONS_FIELD_NUMBER: _ClassVar[int]
    LIVE_STREAMS_FIELD_NUMBER: _ClassVar[int]
    STREAM_CAPACITY_FIELD_NUMBER: _ClassVar[int]
    replica: str
    open_sessions: int
    live_streams: int
    stream_capacity: int
    def __init__(self, replica: _Optional[str] = ..., open_sessions: _Optional[int] = ..., live_streams: _Optional[int] = ..., stream_capacity: _Optional[int] = ...) -> None: ...
