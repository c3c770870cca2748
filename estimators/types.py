"""Domain types shared by every estimator: multi-view 2D detections in, 3D hand poses out.

Shapes use T frames, C cameras (in rig order), H hand slots and J = 21 joints. NaN marks a
missing observation or estimate; a missing observation has confidence 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from .skeleton import NUM_JOINTS

HAND_SIDES = ("left", "right")
# The lags (rows back) of Poses.lag_covariance's cross-covariances that every producer gives at
# least (incremental and the posterior give just these); a lag covariance may carry more.
COVARIANCE_LAGS = (1, 2)
# The most lags a lag covariance carries (lags 1..L, 2 <= L <= 8, L its shape[-3]): batch's sampling and debiased
# kinds give 4, as a Markov chain of order 2 understates their errors' time averages.
MAX_COVARIANCE_LAGS = 8


def lag_shape_error(shape: tuple, leading: tuple) -> str | None:
    """None if ``shape`` is a lag covariance's, leading + (L, 3, 3) with 2 <= L <= MAX_COVARIANCE_LAGS
    (leading: (T, H, 21), (H, 21) or (21,)); else the shape it should have, for an error message
    ("shape [T, H, 21, 2, 3, 3] = (...), got (...) (L lags, 2 <= L <= 8)")."""
    shape, leading = tuple(shape), tuple(leading)
    lo, hi = len(COVARIANCE_LAGS), MAX_COVARIANCE_LAGS
    names = ", ".join(("T", "H", "21")[-len(leading) :])
    if len(shape) == len(leading) + 3 and shape[: len(leading)] == leading and shape[-2:] == (3, 3):
        if lo <= shape[-3] <= hi:
            return None
        return f"{lo} to {hi} lags: shape [{names}, L, 3, 3] with {lo} <= L <= {hi}, got {shape}"
    L = shape[-3] if len(shape) == len(leading) + 3 and lo <= shape[-3] <= hi else lo
    return f"shape [{names}, {L}, 3, 3] = {leading + (L, 3, 3)}, got {shape} (L lags, {lo} <= L <= {hi})"


@dataclass(frozen=True, order=True)
class HandSlot:
    """One hand followed through a sequence: the subject's side, a track id and, where several
    people are followed, the person the hand belongs to (a stable integer for the recording;
    None in single-person data). A (side, track) names one hand; its person never changes."""

    side: str
    track: int = 0
    person: int | None = None

    def __post_init__(self):
        if self.side not in HAND_SIDES:
            raise ValueError(f"hand side must be one of {HAND_SIDES}, got {self.side!r}")
        if self.person is not None and self.person < 0:
            raise ValueError(f"person must be a non-negative integer or None, got {self.person!r}")

    @property
    def label(self) -> str:
        return self.side if self.track == 0 else f"{self.side}#{self.track}"


def hand_labels(hands: Sequence[HandSlot]) -> list[str]:
    """Each hand's label among its person's hands: the side, and "#k" for the person's k-th
    further track of that side (k = 1, 2, ... in track order), so that an associated track reads
    "left" rather than "left#5". Hands without a person keep HandSlot.label (its track id)."""
    labels = []
    for slot in hands:
        if slot.person is None:
            labels.append(slot.label)
            continue
        tracks = sorted({s.track for s in hands if s.person == slot.person and s.side == slot.side})
        rank = tracks.index(slot.track)
        labels.append(slot.side if rank == 0 else f"{slot.side}#{rank}")
    return labels


def hand_names(hands: Sequence[HandSlot]) -> list[str]:
    """How people read each hand: its label (:func:`hand_labels`), after "person P " where the
    hand has a person ("person 0 left")."""
    return [label if slot.person is None else f"person {slot.person} {label}" for slot, label in zip(hands, hand_labels(hands))]


@dataclass(frozen=True, eq=False)
class FrameDetections:
    """All views' 2D hand keypoints of one frame.

    keypoints: [C, H, 21, 2] distorted pixels, NaN = missing. confidence: [C, H, 21] in [0, 1].
    assigned, view_track: [C, H] and body: [C, H] (-1 = none; or None): this frame's share of
    the :class:`Detections` hints of the same names.
    """

    frame: int
    time: float
    keypoints: np.ndarray
    confidence: np.ndarray
    cameras: tuple[str, ...]
    hands: tuple[HandSlot, ...]
    assigned: bool = True
    view_track: np.ndarray | None = None
    body: np.ndarray | None = None


@dataclass(eq=False)
class Detections:
    """2D hand keypoints of a whole sequence, all views.

    keypoints: [T, C, H, 21, 2] distorted pixels as detected, NaN = missing.
    confidence: [T, C, H, 21] in [0, 1], 0 where missing.
    frames: [T] increasing frame numbers (gaps allowed). times: [T] increasing seconds.
    cameras: [C] camera names, in the order of the rig they were matched with.
    hands: [H] hand slots.
    assigned: True (the usual case) when each slot is one hand followed across views and time
    (the association is given). False for detections without a global identity, as a
    multi-person detector reports them: then slot (side, k) of a view and frame is just the k-th
    hand of that side the view listed, and an association must find which 3D hand it is.
    view_track: [T, C, H] a per-camera temporal id from a 2D tracker, -1 = none; or None.
    body: [T, C, H] a per-camera, per-frame person label (hands of one view and frame with the
    same label belong to one person), -1 = none; or None.
    """

    keypoints: np.ndarray
    confidence: np.ndarray
    frames: np.ndarray
    times: np.ndarray
    cameras: tuple[str, ...]
    hands: tuple[HandSlot, ...]
    assigned: bool = True
    view_track: np.ndarray | None = None
    body: np.ndarray | None = None

    def __post_init__(self):
        # Copies: the missing-value convention below must not write into the caller's arrays.
        self.keypoints = np.array(self.keypoints, dtype=np.float64)
        self.confidence = np.array(self.confidence, dtype=np.float64)
        self.frames = np.asarray(self.frames, dtype=np.int64).reshape(-1)
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        self.cameras = tuple(self.cameras)
        self.hands = tuple(self.hands)
        T, C, H = len(self.frames), len(self.cameras), len(self.hands)
        expected = (T, C, H, NUM_JOINTS, 2)
        if self.keypoints.shape != expected:
            raise ValueError(f"keypoints must have shape [T, C, H, 21, 2] = {expected}, got {self.keypoints.shape}")
        if self.confidence.shape != expected[:-1]:
            raise ValueError(f"confidence must have shape [T, C, H, 21] = {expected[:-1]}, got {self.confidence.shape}")
        if self.times.shape != (T,):
            raise ValueError(f"times must have shape [T] = ({T},), got {self.times.shape}")
        if T > 1 and (np.any(np.diff(self.frames) <= 0) or np.any(np.diff(self.times) <= 0)):
            raise ValueError("frames and times must be strictly increasing")
        for name in ("view_track", "body"):
            hint = getattr(self, name)
            if hint is not None:
                hint = np.array(hint, dtype=np.int64)
                if hint.shape != expected[:3]:
                    raise ValueError(f"{name} must have shape [T, C, H] = {expected[:3]}, got {hint.shape}")
                setattr(self, name, hint)
        missing = ~np.all(np.isfinite(self.keypoints), axis=-1)
        # One convention for "missing": NaN pixels and zero confidence, whichever way it came in.
        self.keypoints[missing] = np.nan
        self.confidence = np.where(missing, 0.0, np.clip(np.nan_to_num(self.confidence), 0.0, 1.0))

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, index: int) -> FrameDetections:
        return FrameDetections(
            int(self.frames[index]),
            float(self.times[index]),
            self.keypoints[index],
            self.confidence[index],
            self.cameras,
            self.hands,
            **self._hints(index),
        )

    def __iter__(self):
        return (self.frame(i) for i in range(len(self)))

    def _hints(self, index) -> dict:
        """assigned, view_track and body for the detections' arrays indexed by ``index``."""
        return dict(
            assigned=self.assigned,
            view_track=None if self.view_track is None else self.view_track[index],
            body=None if self.body is None else self.body[index],
        )

    def slice(self, start: int, stop: int) -> "Detections":
        return Detections(
            self.keypoints[start:stop].copy(),
            self.confidence[start:stop].copy(),
            self.frames[start:stop],
            self.times[start:stop],
            self.cameras,
            self.hands,
            **self._hints(np.s_[start:stop]),
        )

    def select_cameras(self, names: Sequence[str]) -> "Detections":
        """The same detections with cameras reordered or subset to ``names``."""
        lookup = {n: i for i, n in enumerate(self.cameras)}
        unknown = [n for n in names if n not in lookup]
        if unknown:
            raise KeyError(f"cameras {unknown} are not in the detections (have {list(self.cameras)})")
        idx = [lookup[n] for n in names]
        return Detections(
            self.keypoints[:, idx],
            self.confidence[:, idx],
            self.frames,
            self.times,
            tuple(names),
            self.hands,
            **self._hints(np.s_[:, idx]),
        )

    @classmethod
    def from_frames(cls, frames: Iterable[FrameDetections]) -> "Detections":
        """The frames as one sequence; a hint some frames lack is -1 (none) there."""
        frames = list(frames)
        if not frames:
            raise ValueError("no frames")
        if len({f.assigned for f in frames}) > 1:
            raise ValueError("frames mix assigned and unassigned detections")
        hints = {}
        for name in ("view_track", "body"):
            values = [getattr(f, name) for f in frames]
            if any(v is not None for v in values):
                none = np.full(frames[0].confidence.shape[:2], -1)  # [C, H]
                hints[name] = np.stack([none if v is None else v for v in values])
        return cls(
            np.stack([f.keypoints for f in frames]),
            np.stack([f.confidence for f in frames]),
            np.array([f.frame for f in frames]),
            np.array([f.time for f in frames]),
            frames[0].cameras,
            frames[0].hands,
            assigned=frames[0].assigned,
            **hints,
        )


@dataclass(eq=False)
class FramePoses:
    """3D hands of one frame.

    joints: [H, 21, 3] metres in the rig frame, NaN where not valid. valid: [H, 21] bool.
    views: [H, 21] number of views whose observation was used. reprojection_error: [H, 21] mean
    pixel distance between the estimate's projection and the used detections (NaN if none).
    covariance: [H, 21, 3, 3] marginal covariance in m^2, or None when not computed.
    solver_failed_hands: indices into ``hands`` of the hands the solver could not estimate in
    this frame (a numerical failure, not a missing hand): not valid, and their track restarts.
    single_view: [H] bool, the hands of validity class single_view (see :class:`Poses`); None
    reads as none.
    lag_covariance: [H, 21, L, 3, 3] this frame's row of :attr:`Poses.lag_covariance` (m^2), or
    None: L lags (2 to 8), lag l at index l - 1: each joint's cross-covariance with itself 1 to L
    rows earlier in the sequence the frame belongs to, so it means something only beside those rows (a batch result sent frame by
    frame, as the service's Smooth does, or a stream's frames in the order they were added).
    smoothing_bias: [H, 21, 3] this frame's row of :attr:`Poses.smoothing_bias` (m), or None.
    """

    frame: int
    time: float
    joints: np.ndarray
    valid: np.ndarray
    views: np.ndarray
    reprojection_error: np.ndarray
    hands: tuple[HandSlot, ...]
    covariance: np.ndarray | None = None
    solver_failed_hands: tuple[int, ...] = ()
    single_view: np.ndarray | None = None
    lag_covariance: np.ndarray | None = None
    smoothing_bias: np.ndarray | None = None


@dataclass(eq=False)
class Poses:
    """3D hands of a whole sequence; the per-frame fields of :class:`FramePoses` with a leading T.

    single_view: [T, H] bool, the validity class of a hand-frame: True where the hand was seen
    by fewer than 2 views in that frame and its valid joints were bridged by the temporal and
    skeleton priors from the frames around it (batch only: less certain along the view's rays,
    as their covariance says). None reads as all False: every valid joint of the ordinary class.

    covariance: [T, H, 21, 3, 3] each joint's marginal covariance (m^2) or None.
    lag_covariance: [T, H, 21, L, 3, 3] or None: L lags (2 to 8, L = shape[-3]), lag l at index
    l - 1: [t, h, j, l - 1] = Cov(x_t, x_{t-l}) = E[e_t e_{t-l}^T] of joint j of hand h, e the
    estimate's error, for l = 1, ..., L rows before (the estimator's time steps; m^2), NaN where row t - l lacks the hand or t - l < 0. With
    ``covariance`` it gives each joint's error as a process in time (its correlation from frame
    to frame). Batch computes it with its covariances (``compute_covariance``, from the same
    banded inverse), incremental too (each frame's at its emission, stream_covariance.py); the
    DLT methods do not (None), nor do files without it. Incremental and the posterior give 2 lags
    (COVARIANCE_LAGS), batch's sampling and debiased kinds 4 (posterior.KIND_LAGS).
    :meth:`frame` gives each frame its row and :meth:`from_frames` stacks the rows back when every
    frame has one (as ``covariance``; frames of different L: ValueError): a row refers to the rows before it, so the frames must be
    the whole sequence, in order.

    smoothing_bias: [T, H, 21, 3] or None: batch's estimate of its own smoothing bias, b ~
    E[joints] - truth (m; NaN where a joint is not valid): a smoother's prior pulls its estimate
    towards constant velocity, so it undershoots fast motion, and b = -H^-1 J^T r, the linearised
    window's bias (H its information, r and J the priors' whitened residuals and Jacobian: the
    temporal factors' pull, and the bone ranges'), evaluated at the estimate.
    ``joints - smoothing_bias`` is the debiased estimate, which motion metrics of high
    derivatives (RMS acceleration, jerk) want. Where it is given, ``covariance`` and
    ``lag_covariance`` are the debiased estimate's, not the joints' (``covariance_kind``
    "debiased"; posterior.py). None for every other kind and method.
    """

    frames: np.ndarray
    times: np.ndarray
    joints: np.ndarray
    valid: np.ndarray
    views: np.ndarray
    reprojection_error: np.ndarray
    hands: tuple[HandSlot, ...]
    covariance: np.ndarray | None = None
    info: dict = field(default_factory=dict)  # solver figures: method, iterations, timings
    single_view: np.ndarray | None = None
    lag_covariance: np.ndarray | None = None
    smoothing_bias: np.ndarray | None = None

    def __post_init__(self):
        self.frames = np.asarray(self.frames, dtype=np.int64)
        self.times = np.asarray(self.times, dtype=np.float64)
        self.joints = np.array(self.joints, dtype=np.float64)  # a copy: NaN is written below
        self.valid = np.asarray(self.valid, dtype=bool)
        self.views = np.asarray(self.views, dtype=np.int64)
        self.reprojection_error = np.asarray(self.reprojection_error, dtype=np.float64)
        self.hands = tuple(self.hands)
        T, H = len(self.frames), len(self.hands)
        if self.joints.shape != (T, H, NUM_JOINTS, 3):
            raise ValueError(f"joints must have shape [T, H, 21, 3] = {(T, H, NUM_JOINTS, 3)}, got {self.joints.shape}")
        for name in ("valid", "views", "reprojection_error"):
            if getattr(self, name).shape != (T, H, NUM_JOINTS):
                raise ValueError(f"{name} must have shape [T, H, 21], got {getattr(self, name).shape}")
        self.single_view = np.zeros((T, H), bool) if self.single_view is None else np.asarray(self.single_view, dtype=bool)
        if self.single_view.shape != (T, H):
            raise ValueError(f"single_view must have shape [T, H] = {(T, H)}, got {self.single_view.shape}")
        if self.lag_covariance is not None:
            self.lag_covariance = np.asarray(self.lag_covariance, dtype=np.float64)
            message = lag_shape_error(self.lag_covariance.shape, (T, H, NUM_JOINTS))
            if message:
                raise ValueError(f"lag_covariance must have {message}")
        if self.smoothing_bias is not None:
            self.smoothing_bias = np.array(self.smoothing_bias, dtype=np.float64)  # a copy: NaN is written below
            if self.smoothing_bias.shape != self.joints.shape:
                raise ValueError(f"smoothing_bias must have shape [T, H, 21, 3] = {self.joints.shape}, got {self.smoothing_bias.shape}")
            self.smoothing_bias[~self.valid] = np.nan
        self.joints[~self.valid] = np.nan

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, index: int) -> FramePoses:
        return FramePoses(
            int(self.frames[index]),
            float(self.times[index]),
            self.joints[index],
            self.valid[index],
            self.views[index],
            self.reprojection_error[index],
            self.hands,
            None if self.covariance is None else self.covariance[index],
            single_view=self.single_view[index],
            lag_covariance=None if self.lag_covariance is None else self.lag_covariance[index],
            smoothing_bias=None if self.smoothing_bias is None else self.smoothing_bias[index],
        )

    def __iter__(self):
        return (self.frame(i) for i in range(len(self)))

    @classmethod
    def from_frames(cls, frames: Sequence[FramePoses], hands: Sequence[HandSlot] | None = None, **info) -> "Poses":
        frames = list(frames)
        if not frames and hands is None:
            raise ValueError("no frames and no hands")
        hands = tuple(hands) if hands is not None else frames[0].hands
        H = len(hands)
        covariance = None
        if frames and all(f.covariance is not None for f in frames):
            covariance = np.stack([f.covariance for f in frames])
        lag_covariance = None
        if frames and all(f.lag_covariance is not None for f in frames):
            counts = sorted({np.shape(f.lag_covariance)[-3] for f in frames})
            if len(counts) > 1:
                raise ValueError(f"frames' lag_covariance have different numbers of lags L: {counts}")
            lag_covariance = np.stack([f.lag_covariance for f in frames])
        smoothing_bias = None
        if frames and all(f.smoothing_bias is not None for f in frames):
            smoothing_bias = np.stack([f.smoothing_bias for f in frames])
        return cls(
            frames=np.array([f.frame for f in frames], dtype=np.int64),
            times=np.array([f.time for f in frames], dtype=np.float64),
            joints=np.stack([f.joints for f in frames]) if frames else np.zeros((0, H, NUM_JOINTS, 3)),
            valid=np.stack([f.valid for f in frames]) if frames else np.zeros((0, H, NUM_JOINTS), bool),
            views=np.stack([f.views for f in frames]) if frames else np.zeros((0, H, NUM_JOINTS), int),
            reprojection_error=(
                np.stack([f.reprojection_error for f in frames]) if frames else np.zeros((0, H, NUM_JOINTS))
            ),
            hands=hands,
            covariance=covariance,
            info=dict(info),
            single_view=np.stack([np.zeros(H, bool) if f.single_view is None else f.single_view for f in frames]) if frames else None,
            lag_covariance=lag_covariance,
            smoothing_bias=smoothing_bias,
        )
