"""Several people, any number of hands: the association (association.py) in front of the solvers.

Detections without identities (``Detections.assigned`` False: each view lists the hands it saw,
under the detector's side labels) cannot go to a solver as they are, since a solver takes each
hand slot for one hand across views and time. Two ways in:

* a recording: :func:`assign_detections` associates it forward and backward in time
  (:func:`association.associate_recording`) and re-slots it: one hand slot per associated hand
  track, ``HandSlot(side, track, person)``, holding in each frame the 2D hands of the views that
  track was assigned there and NaN elsewhere. Every method then solves it as a recording of
  given identities; a hand absent from a frame gets no variables there, so the factor graph's
  cost per frame follows the hands present, however many come and go.
* a stream: :class:`AssociatingSmoother` runs the streaming associator and gives each hand track
  its own one-hand :class:`IncrementalSmoother`, created when the track is confirmed and dropped
  (its iSAM2 freed) once the track has been unseen for longer than ``max_gap_s``.

A slot's side and person are the ones its track had in most of its frames (a track's side vote
can turn in its first frames; one physical hand has one side), and tracks and people are
numbered 0, 1, ... in the order they first appear.
"""

from __future__ import annotations

import pickle
from collections import Counter
from dataclasses import dataclass
from time import perf_counter
from typing import Callable, Iterable, Sequence

import numpy as np

from .association import AssociatedHand, FrameObservations, HandAssociator, associate_recording, listed_slots
from .camera import Rig
from .config import EstimatorConfig
from .incremental import IncrementalSmoother, StreamNoise
from .results import view_errors
from .skeleton import NUM_JOINTS
from .types import Detections, FrameDetections, FramePoses, HandSlot, Poses

CHECKPOINT_VERSION = 2  # 2: the stream's noise estimates, shared by its hands
# One-hand smoothers started on the same frame would re-root on the same frame; each starts its
# first window this fraction of a window after the previous track's (the golden ratio spreads
# any number of tracks evenly).
_REROOT_SPREAD = 0.618
# Hands followed from the same frame fit their motion noise on the same frames: the fits on up
# to 100 frames (2,100 values; a few ms per hand) end on their frame, as a one-person stream's,
# since a learnt sigma taken up later costs accuracy (spreading the 30- and 90-frame fits too,
# which took them up 3 and 11 frames later, cost L3 0.3% of its 200-frame MPJPE); the 300-frame
# fit (16 ms per hand, six hands 100 ms on one frame) takes one likelihood (0.75 ms) per frame.
_MOTION_FIT_VALUES = 2100
# And each fit of the k-th track followed comes k frames early (k modulo this: the default
# max_people's 8 hands), on the frames it has so far: the six hands of three people followed
# from one frame fitted together on frames 31 and 91 (about 16 and 34 ms more than a frame
# without fits), and delaying fits cost accuracy where fitting early on fewer frames did not
# (docs/benchmarks.md, "A stream's cost per frame").
_MOTION_FIT_STAGGER = 8


# -- a recording ------------------------------------------------------------------------------


def needs_association(detections: Detections, config: EstimatorConfig) -> bool:
    """Whether ``detections`` go through the association before a solver (config.association)."""
    if config.association == "never":
        return False
    return not detections.assigned or config.association == "always"


def config_for_hands(config: EstimatorConfig, hands: int) -> EstimatorConfig:
    """The config a solver of ``hands`` associated hand slots runs with: a hand profile
    (bone_lengths) given for one hand serves every hand, since which slots the association
    will find is not known beforehand."""
    if config.bone_lengths is None:
        return config
    if len(config.bone_lengths) != 1:
        raise ValueError(
            f"config field 'bone_lengths' has {len(config.bone_lengths)} hands; detections without identities "
            "(associated across views) take one hand's 20 lengths, used for every hand"
        )
    return config.replace(bone_lengths=[list(config.bone_lengths[0])] * hands)


def frame_hands(detections: Detections, t: int) -> tuple[FrameObservations, list[np.ndarray]]:
    """Frame ``t`` of ``detections`` as the associator's input (FrameObservations.from_detections:
    the hints ride along), and per view the slot index of each hand it lists."""
    frame = detections.frame(t)
    return FrameObservations.from_detections(frame), listed_slots(frame)


def assign_detections(rig: Rig, detections: Detections, config: EstimatorConfig | None = None) -> Detections:
    """Detections (any slots; cameras in any order the rig names) -> the same 2D hands with
    identities: one slot per associated hand track (module docstring), cameras in rig order,
    ``assigned`` True. A 2D hand no track took is left out."""
    config = config or EstimatorConfig()
    config_for_hands(config, 1)  # a wrong hand profile is refused before the work
    if tuple(detections.cameras) != rig.names:
        detections = detections.select_cameras(rig.names)
    listed = [frame_hands(detections, t) for t in range(len(detections))]
    associated = associate_recording(rig, [frame for frame, _ in listed], config)
    slots, column = _slots_of((h.track, h.side, h.person) for hands in associated for h in hands)
    T, C = len(detections), len(rig)
    keypoints = np.full((T, C, len(slots), NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((T, C, len(slots), NUM_JOINTS))
    for t, hands in enumerate(associated):
        view_slots = listed[t][1]
        for hand in hands:
            k = column[hand.track]
            for c in np.flatnonzero(hand.assignment >= 0):
                slot = view_slots[c][hand.assignment[c]]
                keypoints[t, c, k] = detections.keypoints[t, c, slot]
                confidence[t, c, k] = detections.confidence[t, c, slot]
    return Detections(keypoints, confidence, detections.frames, detections.times, rig.names, slots)


def _slots_of(seen: Iterable[tuple[int, str, int]]) -> tuple[tuple[HandSlot, ...], dict[int, int]]:
    """The hand slots of a recording's associated hands, given (track, side, person) of every
    hand in every frame, in time order (person -1: none): module docstring (the side and person
    of most frames, tracks and people renumbered by first appearance); and the column of each
    association track id."""
    identities: dict[int, Counter] = {}
    people: dict[int, int] = {}
    for track, side, person in seen:
        identities.setdefault(track, Counter())[(side, person)] += 1
        if person >= 0:
            people.setdefault(person, len(people))
    slots, column = [], {}
    for k, (track, votes) in enumerate(identities.items()):
        sides = Counter()
        persons = Counter()
        for (side, person), n in votes.items():
            sides[side] += n
            persons[person] += n
        person = persons.most_common(1)[0][0]
        slots.append(HandSlot(sides.most_common(1)[0][0], k, people.get(person)))
        column[track] = k
    return tuple(slots), column


# -- a stream ---------------------------------------------------------------------------------


@dataclass(eq=False)
class _Follower:
    """One hand track's smoother. slot: the smoother's own hand slot (the side the track had
    when it started); the reported side and person are the association's of each frame."""

    slot: HandSlot
    smoother: IncrementalSmoother
    last_time: float


class AssociatingSmoother:
    """Streaming estimator of any number of hands without identities: :meth:`add` takes a
    frame's 2D hands of every view and returns the 3D hands associated in it, each with its
    ``HandSlot(side, track, person)`` (track and person stable for the stream)."""

    def __init__(self, rig: Rig, config: EstimatorConfig | None = None):
        self.rig = rig
        self.config = config or EstimatorConfig()
        self._hand_config = config_for_hands(self.config, 1)  # each hand's own smoother
        self._associator = HandAssociator(rig, self.config)
        self._noise = StreamNoise(self._hand_config)  # one pixel noise and threshold for every hand
        self._followers: dict[int, _Follower] = {}
        self._identity: dict[int, HandSlot] = {}  # each followed track's slot as last reported
        self._last_time = -np.inf
        self._started = 0  # tracks followed so far (spreads their re-roots)
        self._retired_reroots = self._retired_failures = 0

    @property
    def hands(self) -> int:
        """Hand tracks followed now."""
        return len(self._followers)

    @property
    def reroots(self) -> int:
        return self._retired_reroots + sum(f.smoother.reroots for f in self._followers.values())

    @property
    def solver_failures(self) -> int:
        return self._retired_failures + sum(f.smoother.solver_failures for f in self._followers.values())

    def add(self, frame: FrameObservations) -> FramePoses:
        """Add one frame (views in rig order, times increasing); return its 3D hands at once."""
        if frame.time <= self._last_time:
            raise ValueError(f"frame time {frame.time} is not after the previous frame's {self._last_time}")
        self._last_time = frame.time
        hands = self._associator.step(frame)
        followers = [self._followers.get(hand.track) or self._follow(hand) for hand in hands]
        frames = [_one_hand_frame(frame, hand, follower.slot, self.rig.names) for hand, follower in zip(hands, followers)]
        estimates = []
        if hands:
            # Every hand prepared in one call, and its projections measured in one: per hand,
            # their numpy calls cost more than the arithmetic.
            keypoints = np.concatenate([f.keypoints for f in frames], axis=1)  # [C, H, 21, 2]
            together = FrameDetections(
                frame.frame, frame.time, keypoints, np.concatenate([f.confidence for f in frames], axis=1),
                self.rig.names, tuple(f.slot for f in followers),
            )  # fmt: skip
            prepared = self._noise.prepare(self.rig, together, self._hand_config)
            parts = [prepared.hand(i) for i in range(len(hands))]
            rows = self._projection_rows(followers, frame.time, prepared, parts)
            solved = [f.smoother.solve(one, part, [r]) for f, one, part, r in zip(followers, frames, parts, rows)]
            errors = view_errors(self.rig, np.concatenate([joints for joints, _ in solved])[None], keypoints[None])[0]
            for i, (hand, follower, one, part, (joints, failed)) in enumerate(zip(hands, followers, frames, parts, solved)):
                hand_poses = follower.smoother.finish(one, part, joints, failed, errors[:, i : i + 1])
                follower.last_time = frame.time
                slot = HandSlot(hand.side, hand.track, hand.person if hand.person >= 0 else None)
                self._identity[hand.track] = slot
                estimates.append((slot, hand_poses))
        self._retire(frame.time)
        return _combine(frame.frame, frame.time, estimates)

    def refine(self, iterations: int = 3) -> None:
        """Extra iSAM2 iterations over every followed hand's window (IncrementalSmoother.refine)."""
        for follower in self._followers.values():
            follower.smoother.refine(iterations)

    def window_estimates(self) -> list[FramePoses]:
        """The current (revised) estimates of every frame some followed hand may still revise,
        oldest first, each with the hands whose smoother holds that frame."""
        by_frame: dict[tuple[int, float], list] = {}
        for track, follower in self._followers.items():
            for hand_poses in follower.smoother.window_estimates():
                by_frame.setdefault((hand_poses.frame, hand_poses.time), []).append((self._identity[track], hand_poses))
        return [_combine(frame, time, hands) for (frame, time), hands in sorted(by_frame.items(), key=lambda kv: kv[0][1])]

    def checkpoint(self) -> bytes:
        """The smoother's state as bytes; :meth:`restore` continues from it with exactly the
        numbers this smoother would give (each hand's smoother stores its bounded window)."""
        state = {
            "version": CHECKPOINT_VERSION,
            "cameras": self.rig.names,
            "associator": self._associator,
            "followers": {t: (f.slot, f.last_time, f.smoother.checkpoint()) for t, f in self._followers.items()},
            "identity": self._identity,
            "noise": self._noise,
            "last_time": self._last_time,
            "started": self._started,
            "retired": (self._retired_reroots, self._retired_failures),
        }
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(cls, rig: Rig, config: EstimatorConfig | None, checkpoint: bytes) -> "AssociatingSmoother":
        """A smoother that continues from :meth:`checkpoint`'s bytes (same rig and config).

        The bytes are trusted (pickle): only a checkpoint this process's own kind wrote."""
        state = pickle.loads(checkpoint)
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {state.get('version')}, expected {CHECKPOINT_VERSION}")
        if tuple(state["cameras"]) != rig.names:
            raise ValueError("the checkpoint is of another rig")
        smoother = cls(rig, config)
        smoother._associator = state["associator"]
        smoother._noise = state["noise"]
        smoother._followers = {
            track: _Follower(slot, IncrementalSmoother.restore(rig, smoother._hand_config, (slot,), saved), last_time)
            for track, (slot, last_time, saved) in state["followers"].items()
        }
        for follower in smoother._followers.values():
            follower.smoother.noise = smoother._noise
        smoother._identity = state["identity"]
        smoother._last_time = state["last_time"]
        smoother._started = state["started"]
        smoother._retired_reroots, smoother._retired_failures = state["retired"]
        return smoother

    # -- internals ---------------------------------------------------------------------------

    def _projection_rows(self, followers: list[_Follower], time: float, prepared, parts) -> list[tuple]:
        """Each followed hand's linearised projection rows (FactorBuilder.projection_rows) at
        where its joints start, computed for every hand in one call: per hand, its numpy calls
        cost more than the arithmetic. prepared: the frame's hands together [C, K, ...];
        parts: each hand's prepared.hand(i)."""
        starts = np.concatenate([f.smoother.initial_joints(time, part) for f, part in zip(followers, parts)])  # [K, 21, 3]
        builder = followers[0].smoother.builder  # every hand's has the same rig and config
        builder.set_pixel_sigma(self._noise.sigma.value)  # as each smoother's solve sets its own
        return builder.hands_projection_rows(prepared.pixels, prepared.gated_confidence, starts)

    def _follow(self, hand: AssociatedHand) -> _Follower:
        slot = HandSlot(hand.side, hand.track)
        window = self.config.incremental_window
        offset = int(self._started * _REROOT_SPREAD * window) % window
        self._started += 1
        smoother = IncrementalSmoother(
            self.rig, self._hand_config, (slot,), reroot_offset=offset, noise=self._noise, motion_fit_values=_MOTION_FIT_VALUES,
            motion_fit_lead=(self._started - 1) % _MOTION_FIT_STAGGER,
        )
        follower = _Follower(slot, smoother, -np.inf)
        self._followers[hand.track] = follower
        return follower

    def _retire(self, time: float) -> None:
        """Drop the smoothers of tracks unseen for longer than max_gap_s: the associator has
        retired those tracks, so nothing will come for them (a returning hand is a new track)."""
        for track in [t for t, f in self._followers.items() if time - f.last_time > self.config.max_gap_s]:
            follower = self._followers.pop(track)
            self._retired_reroots += follower.smoother.reroots
            self._retired_failures += follower.smoother.solver_failures
            del self._identity[track]


def _one_hand_frame(frame: FrameObservations, hand: AssociatedHand, slot: HandSlot, cameras: tuple[str, ...]) -> FrameDetections:
    """The 2D hands the association gave ``hand`` in ``frame``, as a one-slot frame."""
    C = len(frame.views)
    keypoints = np.full((C, 1, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((C, 1, NUM_JOINTS))
    for c in np.flatnonzero(hand.assignment >= 0):
        view = frame.views[c]
        keypoints[c, 0] = view.keypoints[hand.assignment[c]]
        confidence[c, 0] = view.confidence[hand.assignment[c]]
    return FrameDetections(frame.frame, frame.time, keypoints, confidence, cameras, (slot,))


def _combine(frame: int, time: float, hands: Sequence[tuple[HandSlot, FramePoses]]) -> FramePoses:
    """One-hand estimates of one frame -> one FramePoses of all of them, under their slots."""
    if not hands:
        empty = np.zeros((0, NUM_JOINTS))
        return FramePoses(frame, time, np.zeros((0, NUM_JOINTS, 3)), empty.astype(bool), empty.astype(int), empty, ())
    poses = [p for _, p in hands]
    covariance = lag_covariance = smoothing_bias = None
    if all(p.covariance is not None for p in poses):
        covariance = np.concatenate([p.covariance for p in poses])
    if all(p.lag_covariance is not None for p in poses):  # each hand's smoother's own: its lags are its track's
        lag_covariance = np.concatenate(_same_lags([p.lag_covariance for p in poses], f"frame {frame}'s hands"))
    if all(p.smoothing_bias is not None for p in poses):
        smoothing_bias = np.concatenate([p.smoothing_bias for p in poses])
    return FramePoses(
        frame=frame,
        time=time,
        joints=np.concatenate([p.joints for p in poses]),
        valid=np.concatenate([p.valid for p in poses]),
        views=np.concatenate([p.views for p in poses]),
        reprojection_error=np.concatenate([p.reprojection_error for p in poses]),
        hands=tuple(slot for slot, _ in hands),
        covariance=covariance,
        solver_failed_hands=tuple(k for k, p in enumerate(poses) if p.solver_failed_hands),
        lag_covariance=lag_covariance,
        smoothing_bias=smoothing_bias,
    )


def _same_lags(lags: list[np.ndarray], what: str) -> list[np.ndarray]:
    """Lag covariances [.., 21, L, 3, 3] to stack, all of one L (ValueError naming ``what`` and
    their L where they differ)."""
    counts = sorted({np.shape(a)[-3] for a in lags})
    if len(counts) > 1:
        raise ValueError(f"{what} have lag covariances of different numbers of lags L: {counts}")
    return lags


def stream_recording(
    rig: Rig, detections: Detections, config: EstimatorConfig, progress: Callable[[int], None] | None = None
) -> tuple[Poses, AssociatingSmoother, np.ndarray]:
    """A recording through :class:`AssociatingSmoother`, one frame at a time (what a live stream
    gets), as Poses with one slot per hand track (module docstring); also the smoother and the
    seconds each frame took."""
    if tuple(detections.cameras) != rig.names:
        detections = detections.select_cameras(rig.names)
    smoother = AssociatingSmoother(rig, config)
    frames, seconds = [], []
    for t in range(len(detections)):
        observations, _ = frame_hands(detections, t)
        tick = perf_counter()
        frames.append(smoother.add(observations))
        seconds.append(perf_counter() - tick)
        if progress:
            progress(1)
    return poses_by_track(frames), smoother, np.array(seconds)


def poses_by_track(frames: Sequence[FramePoses]) -> Poses:
    """Per-frame poses with varying hands (an :class:`AssociatingSmoother`'s) -> Poses with one
    slot per track (module docstring); with the frames' covariances, lag covariances and smoothing
    biases where every frame with hands has them (NaN in a track's rows where it has no hand: a
    lag refers to the same track's row l frames before)."""
    slots, column = _slots_of((h.track, h.side, -1 if h.person is None else h.person) for f in frames for h in f.hands)
    T, K = len(frames), len(slots)
    joints = np.full((T, K, NUM_JOINTS, 3), np.nan)
    valid = np.zeros((T, K, NUM_JOINTS), dtype=bool)
    views = np.zeros((T, K, NUM_JOINTS), dtype=np.int64)
    reprojection = np.full((T, K, NUM_JOINTS), np.nan)
    with_hands = [f for f in frames if f.hands]
    covariance = lag_covariance = smoothing_bias = None
    if with_hands and all(f.covariance is not None for f in with_hands):
        covariance = np.full((T, K, NUM_JOINTS, 3, 3), np.nan)
        if all(f.lag_covariance is not None for f in with_hands):
            L = _same_lags([f.lag_covariance for f in with_hands], "the frames")[0].shape[-3]
            lag_covariance = np.full((T, K, NUM_JOINTS, L, 3, 3), np.nan)
    if with_hands and all(f.smoothing_bias is not None for f in with_hands):
        smoothing_bias = np.full((T, K, NUM_JOINTS, 3), np.nan)
    for t, f in enumerate(frames):
        for i, hand in enumerate(f.hands):
            k = column[hand.track]
            joints[t, k], valid[t, k], views[t, k], reprojection[t, k] = f.joints[i], f.valid[i], f.views[i], f.reprojection_error[i]
            if covariance is not None:
                covariance[t, k] = f.covariance[i]
            if lag_covariance is not None:
                lag_covariance[t, k] = f.lag_covariance[i]
            if smoothing_bias is not None:
                smoothing_bias[t, k] = f.smoothing_bias[i]
    return Poses(
        frames=np.array([f.frame for f in frames], dtype=np.int64),
        times=np.array([f.time for f in frames]),
        joints=joints,
        valid=valid,
        views=views,
        reprojection_error=reprojection,
        hands=slots,
        covariance=covariance,
        lag_covariance=lag_covariance,
        smoothing_bias=smoothing_bias,
    )
