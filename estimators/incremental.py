"""Incremental smoothing with iSAM2: one frame in, that frame's 3D hands out at once.

Each hand slot has its own iSAM2: the model has no factor between hands, and two small Bayes
trees are cheaper to update than one whose root clique holds both hands' new joints.

Plain iSAM2 grows slower as the session grows (measured with 12 cameras x 2 hands: 6 ms at
frame 100, 37 ms at frame 1800), so each hand keeps a bounded window: after
``incremental_window`` frames it re-roots, starting a fresh iSAM2 whose only history is the
exact joint marginal of its newest frame(s) (one frame for the constant-position model, two for
constant velocity), read off the old Bayes tree. The per-frame cost therefore stays flat
however long the stream runs. The hands re-root on different frames, so no frame pays for both.
Within a window, earlier frames keep being refined;
:meth:`IncrementalSmoother.window_estimates` reads those revisions.

With ``compute_covariance``, each frame's estimate as :meth:`IncrementalSmoother.add` returns it
(the filtered one, which ``estimate(method="incremental")`` and a live session keep) carries its
joints' covariances and lag covariances, read off the track's iSAM2 right after the frame's
update (stream_covariance.py); the revisions of :meth:`IncrementalSmoother.window_estimates`
carry none.

A numerical failure of GTSAM on one hand's factors (an ill-posed system: weights that overflow
or vanish) never escapes :meth:`IncrementalSmoother.add`: that hand gets no estimate for the
frame, its track starts afresh as after a gap longer than ``max_gap_s``, and the frame's
``FramePoses.solver_failed_hands`` names it. The handling is deterministic, so a replay of the
same frames (a restart, a restored checkpoint) fails on the same frames and goes on the same way.
"""

from __future__ import annotations

import copy
import pickle
import weakref
from collections import deque
from dataclasses import dataclass, field

import gtsam
import numpy as np

from .camera import Rig
from .config import EstimatorConfig
from .factors import FactorBuilder
from .initialisation import place_canonical_hand
from .motion_noise import DEFAULT_SIGMA, SIGMA_FIELD, MotionSigmaSearch, configured_sigma, joints_per_segment, motion_series, sigma_bounds
from .prepare import (
    DEFAULT_OUTLIER_THRESHOLD_PX, DEFAULT_PIXEL_SIGMA, HandProfileWarmup, PreparedFrame, estimate_hand_profiles, prepare_frame,
)  # fmt: skip
from .results import MIN_ANCHOR_VIEWS, inlier_views, view_errors, view_figures
from .skeleton import NUM_JOINTS
from .stream_covariance import ReRootBridge, frame_covariances
from .types import COVARIANCE_LAGS, FrameDetections, FramePoses, HandSlot

# A stream fits its motion noise after these multiples of bone_warmup_frames frames (30, 90 and
# 300 by default), each time on every frame so far, then freezes it: fitted on 30 frames of the
# simulator's band-limited motion the sigma came out about half what 300 frames give
# (L0: 0.016 and 0.025 m/s against 0.032 and 0.037; L1 at half speed 0.069 and 0.080 against
# 0.10 and 0.12), and with the 30-frame fit alone the stream's MPJPE came out up to 22% above
# the best fixed sigma's (bench/bench_motion_noise.py). Each fit takes the upper end of its
# likelihood interval, which is wide on the early fits (MotionSigmaSearch.result).
MOTION_REFITS = (1, 3, 10)
# Frames of a hand before its bone lengths are first estimated from the data (when no hand
# profile is given); five medians are already steadier than any single frame.
MIN_WARMUP_FRAMES = 5


class _WarmupEstimate:
    """A quantity the data must tell a stream: the running median of its per-frame samples,
    frozen after ``frames`` samples. A configured value is fixed from the start."""

    def __init__(self, configured: float | None, default: float, frames: int):
        self.value = configured if configured is not None else default
        self.frozen = configured is not None
        self._frames = frames
        self._samples: list[float] = []

    def update(self, sample: float | None) -> bool:
        """Add a sample (None: this frame says nothing); True if the value changed."""
        if self.frozen or sample is None:
            return False
        self._samples.append(sample)
        self.value = float(np.median(self._samples))
        if len(self._samples) >= self._frames:
            self.frozen, self._samples = True, []
        return True


class StreamNoise:
    """What a stream learns of its detector from its first frames, frozen afterwards (which
    also spares later frames the threshold estimate): the pixel noise and the outlier
    threshold, each fixed from the start where configured. One per stream: an
    AssociatingSmoother's one-hand smoothers share their stream's."""

    def __init__(self, config: EstimatorConfig):
        warmup = config.bone_warmup_frames
        self.sigma = _WarmupEstimate(config.sigma_px, DEFAULT_PIXEL_SIGMA, warmup)
        self.threshold = _WarmupEstimate(config.outlier_threshold_px, DEFAULT_OUTLIER_THRESHOLD_PX, warmup)

    def prepare(self, rig: Rig, frame: FrameDetections, config: EstimatorConfig) -> PreparedFrame:
        """``frame`` through prepare_frame (every hand at once), learning from it."""
        prepared = prepare_frame(rig, frame, config, self.threshold.value if self.threshold.frozen else None)
        self.sigma.update(prepared.pixel_sigma)
        self.threshold.update(prepared.outlier_threshold_px)
        return prepared


@dataclass(eq=False)
class _FrameRecord:
    """What the smoother keeps of a frame while some hand may still revise it."""

    slot: int
    frame: int
    time: float
    keypoints: np.ndarray  # [C, H, 21, 2] as detected (distorted)
    confidence: np.ndarray  # [C, H, 21] effective
    present: np.ndarray  # [H]
    supported: np.ndarray  # [H, 21] valid by the causal support rule at the time
    joints: np.ndarray  # [H, 21, 3] the latest estimate read
    solver_failed_hands: tuple[int, ...] = ()  # hands whose factors the solver could not take


# The Python state of a track that its iSAM2's history depends on (a checkpoint stores it as it
# was when the current iSAM2 started, and replays that iSAM2's inputs from there).
_TRACK_STATE = (
    "window_size", "last_slot", "prev_slot", "last_time", "prev_time", "last_estimate",
    "frames_since_anchor", "bones", "palms", "warmup", "reroots", "motion_sigma", "motion_warmup", "motion_search",
)
# Version 2: the projections are linearised factors (FactorBuilder.add_linearised_projections)
# and a refinement relinearises them, so version 1's replays would not give its numbers.
# Version 3: a track's warm-up hand profile is a prepare.HandProfileWarmup (was a list of frames).
# Version 4: a track's motion-noise fit is a resumable search (motion_search), which may span frames.
# Version 5: a smoother's motion_fit_lead (when its motion-noise fits run).
# Version 6: a motion-noise fit ends with a probe above its maximum and takes the upper end of the
# likelihood interval (MotionSigmaSearch.probe), so version 5's fits under way would not give its sigmas.
CHECKPOINT_VERSION = 6
# An entry of _TrackOrigin.inputs for a refine (with the pixel noise it used), not a frame.
_REFINE = "refine"


@dataclass(eq=False)
class _WindowFrame:
    """A frame of a track's window: its factors and what its projections were built from.

    pixels: [C, 21, 2] this hand's undistorted pixels; confidence: [C, 21] gated; projections:
    the iSAM2 indices of its linearised projection factors (refine replaces them)."""

    slot: int
    graph: gtsam.NonlinearFactorGraph
    pixels: np.ndarray
    confidence: np.ndarray
    projections: list[int]


@dataclass(eq=False)
class _TrackOrigin:
    """How a track's current iSAM2 began, and every frame it has taken since: enough to build
    the same iSAM2 again (a window's worth of updates, however long the stream has run)."""

    state: dict  # the track's _TRACK_STATE when this iSAM2 started
    prior: gtsam.NonlinearFactorGraph | None = None  # the re-root's marginal, if it began at one
    prior_values: gtsam.Values | None = None
    # (slot, time, pixels, confidence, points, valid, views, pixel sigma) of each add since,
    # and (_REFINE, pixel sigma) of each refine
    inputs: list = field(default_factory=list)


class _HandTrack:
    """One hand slot's iSAM2, its time links and its bounded window."""

    def __init__(self, smoother: "IncrementalSmoother", hand: int, first_window: int):
        # A proxy: a plain reference would make the smoother and its tracks a cycle, which keeps
        # their iSAM2s (C++ memory the garbage collector does not count) alive after the
        # smoother is dropped, until a full collection happens to run.
        self.smoother = weakref.proxy(smoother)
        self.hand = hand
        self.window_size = first_window  # then the configured size, from the first re-root on
        self.isam = smoother._new_isam()
        self.window: deque[_WindowFrame] = deque()
        self.last_slot = self.prev_slot = -1
        self.last_time = self.prev_time = -np.inf
        self.last_estimate: np.ndarray | None = None
        self.frames_since_anchor = np.full(NUM_JOINTS, np.inf)
        self.bones: np.ndarray | None = None
        self.palms: np.ndarray | None = None
        config = smoother.config
        frames = max(config.bone_warmup_frames, MIN_WARMUP_FRAMES)
        self.warmup: HandProfileWarmup | None = HandProfileWarmup(smoother.hands[hand].side, frames, config.min_bone_samples)
        # The motion prior's sigma: configured, else the default until the first frames tell.
        model = smoother.motion_model
        configured = configured_sigma(smoother.config, model)
        self.motion_sigma = configured if configured is not None else DEFAULT_SIGMA.get(model, np.nan)
        # (time, points, valid, linked) of this hand's first frames, while the sigma is learnt
        self.motion_warmup: list[tuple[float, np.ndarray, np.ndarray, bool]] | None = (
            [] if configured is None and model in SIGMA_FIELD else None
        )
        self.motion_search: MotionSigmaSearch | None = None  # a fit under way
        self._motion_series = None  # the running fit's series, rebuilt from motion_warmup when missing
        self.retired_isam: gtsam.ISAM2 | None = None
        self.retired_graphs: deque[gtsam.NonlinearFactorGraph] = deque()
        # The old tree's link to the frame before the current tree's start (compute_covariance
        # only): needed on the frame right after a re-root, which also makes it, so a
        # checkpoint need not keep it.
        self.bridge: ReRootBridge | None = None
        self.reroots = 0
        self.origin = _TrackOrigin(self.state())
        self.pending_prior: tuple[gtsam.NonlinearFactorGraph, gtsam.Values] | None = None  # on restore

    def state(self) -> dict:
        """A snapshot of the track's _TRACK_STATE. The motion warm-up (up to 300 frames of
        points while the sigma is learnt) is a new list of the same entries, which nothing
        changes in place: deep-copying it on every re-root took up to 4 ms of a frame."""
        snapshot = copy.deepcopy({name: getattr(self, name) for name in _TRACK_STATE if name != "motion_warmup"})
        snapshot["motion_warmup"] = None if self.motion_warmup is None else list(self.motion_warmup)
        return snapshot

    def linked(self, time: float) -> bool:
        return self.last_slot >= 0 and time - self.last_time <= self.smoother.config.max_gap_s

    def initial_point(self, time: float, points, valid) -> np.ndarray:
        """Where this hand's joints [21, 3] start in a frame at ``time`` with this triangulation
        (points [21, 3], valid [21]): the triangulated points, the missing ones from the last
        estimate (or a canonical hand placed on the rest, after a gap)."""
        init = points.copy()
        missing = ~valid
        if np.any(missing):
            if self.linked(time) and self.last_estimate is not None:
                init[missing] = self.last_estimate[missing]
            else:
                template = place_canonical_hand(points, valid, self.smoother.hands[self.hand].side, self.bones)
                init[missing] = template[missing]
        return init

    def add(self, slot: int, time: float, pixels, confidence, points, valid, views, rows=None) -> np.ndarray:
        """Add this hand's factors for a frame in which it is present (points, valid and views:
        this hand's triangulation); return its [21, 3]. rows: the projection rows
        (FactorBuilder.projection_rows) at :meth:`initial_point`, where computed with other
        hands' (the same numbers), else computed here."""
        builder, h = self.smoother.builder, self.hand
        self.release_retired()
        init = self.initial_point(time, points, valid)
        linked = self.linked(time)
        if self.pending_prior is not None:  # the first frame replayed from a checkpoint
            (graph, values), self.pending_prior = self.pending_prior, None
        elif len(self.window) >= self.window_size:
            graph, values = self.reroot()
            # Kept apart: graph and values take this frame's factors next.
            prior, prior_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            prior.push_back(graph)
            prior_values.insert(values)
            self.origin = _TrackOrigin(self.state(), prior, prior_values)
        else:
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        self.origin.inputs.append((slot, time, pixels, confidence, points, valid, views, builder.sigma_px))
        missing = ~valid
        for j in range(NUM_JOINTS):
            values.insert(builder.key(slot, h, j), init[j])
            if missing[j]:
                builder.add_fallback_prior(graph, slot, h, j, init[j])
        if self.bones is not None:
            builder.add_skeleton(graph, slot, h, self.bones, self.palms)
        if linked:
            dt = time - self.last_time
            if self.smoother.motion_model == "constant_position":
                builder.add_constant_position(graph, self.last_slot, slot, h, dt, self.motion_sigma)
            elif self.smoother.motion_model == "constant_velocity" and self.prev_slot >= 0:
                dt0 = self.last_time - self.prev_time
                builder.add_constant_velocity(graph, (self.prev_slot, self.last_slot, slot), h, (dt0, dt), self.motion_sigma)
            self.prev_slot, self.prev_time = self.last_slot, self.last_time
        else:
            self.prev_slot, self.prev_time = -1, -np.inf
            self.frames_since_anchor[:] = np.inf
        self.last_slot, self.last_time = slot, time
        first_projection = graph.size()
        builder.add_linearised_projections(graph, slot, h, pixels[:, h], confidence[:, h], init, values, rows)
        added = self.isam.update(graph, values).getNewFactorsIndices()
        self.window.append(_WindowFrame(slot, graph, pixels[:, h], confidence[:, h], list(added[first_projection:])))
        joints = self.read(slot)
        self.last_estimate = joints
        self.warm_up_profile(points, valid, views)
        self.warm_up_motion(time, points, valid, linked)
        return joints

    def refine(self) -> None:
        """One more iSAM2 iteration over the window, with every frame's projections
        relinearised at the current estimate (their Jacobians and robust kernel weights), as
        Gauss-Newton on the projection factors themselves would do."""
        builder, graph, removed, owners = self.smoother.builder, gtsam.NonlinearFactorGraph(), [], []
        for frame in self.window:
            current = self.read(frame.slot)
            origin = gtsam.Values()
            for j in range(NUM_JOINTS):
                origin.insert(builder.key(frame.slot, self.hand, j), current[j])
            first = graph.size()
            builder.add_linearised_projections(graph, frame.slot, self.hand, frame.pixels, frame.confidence, current, origin)
            removed += frame.projections
            owners.append((frame, first, graph.size()))
        added = self.isam.update(graph, gtsam.Values(), removed).getNewFactorsIndices()
        for frame, first, end in owners:
            frame.projections = list(added[first:end])

    def read(self, slot: int) -> np.ndarray:
        key = self.smoother.builder.key
        return np.array([self.isam.calculateEstimatePoint3(key(slot, self.hand, j)) for j in range(NUM_JOINTS)])

    def holds(self, slot: int) -> bool:
        return slot >= 0 and self.isam.valueExists(self.smoother.builder.key(slot, self.hand, 0))

    def frame_keys(self, slot: int) -> list[int]:
        key = self.smoother.builder.key
        return [key(slot, self.hand, j) for j in range(NUM_JOINTS)]

    def covariances(self, slot: int, lags: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The covariances [21, 3, 3] and lag covariances [21, 2, 3, 3] of frame ``slot``'s
        estimate, just added (stream_covariance.frame_covariances); lags: those l whose frame
        slot - l has an estimate of this hand (the others are NaN)."""
        earlier = {lag: slot - lag if self.holds(slot - lag) else None for lag in lags}
        return frame_covariances(self.isam, self.frame_keys, slot, earlier, self.bridge)

    def end_segment_if_gone(self, time: float) -> bool:
        """End the hand's segment once it has been gone longer than max_gap_s; True if it ends now."""
        if self.last_slot >= 0 and time - self.last_time > self.smoother.config.max_gap_s:
            self.last_slot = -1
            return True
        return False

    def retire_window(self) -> None:
        """Retire an ended segment's iSAM2: nothing will link to its frames any more, so they
        are final, and the next segment starts in a fresh one. Otherwise a hand that leaves
        before its window fills would hold its window open, and with it every later frame's
        record, for as long as it stays away."""
        self.retired_graphs.extend(f.graph for f in self.window)
        self.window.clear()
        self.retired_isam = self.isam
        self.isam = self.smoother._new_isam()
        self.bridge = None
        self.origin = _TrackOrigin(self.state())

    def restart(self) -> None:
        """Start afresh after the solver failed on this hand's factors for a frame: nothing more
        is read from the failed iSAM2 (it may be half-updated; its frames keep the estimates last
        read), and the next frame begins a new segment, as after a gap longer than max_gap_s."""
        self.last_slot = self.prev_slot = -1
        self.pending_prior = None
        self.retire_window()

    def warm_up_profile(self, points, valid, views) -> None:
        """Without a hand profile, bone lengths come from this hand's first frames: re-estimated
        on every frame from MIN_WARMUP_FRAMES on (each frame's factors use the estimate of the
        time), frozen after bone_warmup_frames."""
        if self.warmup is None:
            return
        self.warmup.add(points, valid, views)
        if self.warmup.frames < MIN_WARMUP_FRAMES:
            return
        self.bones, self.palms = self.warmup.profile()
        if self.warmup.frames >= self.smoother.config.bone_warmup_frames:
            self.warmup = None  # frozen from here on

    def warm_up_motion(self, time: float, points, valid, linked: bool) -> None:
        """Without a configured motion sigma, learn it from this hand's first frames
        (motion_noise.py): fitted after MOTION_REFITS x bone_warmup_frames frames, each fit on
        every frame so far, then frozen; the frames before the first fit's end use the default.
        A fit takes about 24 likelihoods (at 300 frames about 17 ms in all); the smoother's
        ``motion_fit_values`` spreads a large one over the next adds (motion_noise.MotionSigmaSearch)."""
        if self.motion_warmup is None:
            return
        refits = [max(k * self.smoother.config.bone_warmup_frames - self.smoother.motion_fit_lead, 1) for k in MOTION_REFITS]
        if len(self.motion_warmup) < refits[-1]:
            self.motion_warmup.append((time, points, valid, linked))
            if len(self.motion_warmup) in refits:
                if self.motion_search is not None:  # the previous fit is still under way: end it first
                    self._advance_motion_search(None)
                self._start_motion_search(len(self.motion_warmup))
        if self.motion_search is not None:
            self._advance_motion_search(self.smoother.motion_fit_values)
        if self.motion_search is None and len(self.motion_warmup) == refits[-1]:
            self.motion_warmup = None  # frozen from here on

    def _fit_series(self, frames: int):
        """The series of this hand's first ``frames`` warm-up frames (motion_noise.motion_series)."""
        times, p, v, linked_back = (np.array([w[i] for w in self.motion_warmup[:frames]]) for i in range(4))
        links = np.where(linked_back, np.arange(frames) - 1, -1)
        return motion_series(p, v, times, links, np.ones(frames, bool), self.smoother.motion_model)

    def _start_motion_search(self, frames: int) -> None:
        self._motion_series = self._fit_series(frames)
        if self._motion_series is not None:  # else too few samples: the sigma stays
            self.motion_search = MotionSigmaSearch.start(frames, sigma_bounds(self.smoother.motion_model))

    def _advance_motion_search(self, values: int | None) -> None:
        """Go on with the running fit: to its end if its banded system has at most ``values``
        values (None: any size), else one likelihood; at its end, take its sigma."""
        search = self.motion_search
        if self._motion_series is None:  # restored from a checkpoint mid-fit
            self._motion_series = self._fit_series(search.frames)
        series, order = self._motion_series
        search.step(series, order)
        while not search.done and (values is None or series.observed.size <= values):
            search.step(series, order)
        if search.done:
            learnt = search.result(sigma_bounds(self.smoother.motion_model), joints_per_segment(series))
            if learnt is not None:
                self.motion_sigma = learnt
            self.motion_search = self._motion_series = None

    def reroot(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """Start a fresh iSAM2 whose history is the joint marginal of the newest frame(s).

        The marginal comes from the Bayes tree as a Gaussian Bayes net over the kept keys (exact,
        cross-joint correlations included); each conditional enters the new graph as a linear
        factor at the old linearisation point. Releasing the old tree costs about 0.4 ms per
        frame it held, so that is deferred and spread over the next frames.
        """
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        key = self.smoother.builder.key
        slots = [self.last_slot]
        if self.smoother.motion_model == "constant_velocity":
            slots.append(self.prev_slot)
        kept = [s for s in dict.fromkeys(slots) if s >= 0]
        keys = [key(s, self.hand, j) for s in kept for j in range(NUM_JOINTS)]
        keys = [k for k in keys if self.isam.valueExists(k)]
        self.bridge = None
        if self.smoother.config.compute_covariance and kept == [self.last_slot] and self.holds(self.last_slot) and self.holds(self.last_slot - 1):
            # The next frame's lag 2 reaches the frame before the one kept (stream_covariance.py).
            self.bridge = ReRootBridge.read(self.isam, self.frame_keys, self.last_slot)
        if keys:
            marginal = self.isam.jointBayesNet(keys)
            linearisation_point = self.isam.getLinearizationPoint()
            for i in range(marginal.size()):
                graph.add(gtsam.LinearContainerFactor(marginal.at(i), linearisation_point))
            for k in keys:
                values.insert(k, self.isam.calculateEstimatePoint3(k))
        self.retired_graphs.extend(f.graph for f in self.window)
        self.window.clear()
        self.retired_isam = self.isam
        self.isam = self.smoother._new_isam()
        self.window_size = self.smoother.config.incremental_window
        self.reroots += 1
        return graph, values

    def release_retired(self) -> None:
        """Free what the last re-root retired, a piece per frame: the old tree on the first
        frame after it, and one frame's factor graph on every frame, so the backlog is gone
        before the next re-root retires more."""
        self.retired_isam = None
        if self.retired_graphs:
            self.retired_graphs.popleft()


class IncrementalSmoother:
    """Streaming estimator: :meth:`add` takes a frame's detections and returns its poses."""

    def __init__(
        self,
        rig: Rig,
        config: EstimatorConfig | None = None,
        hands: tuple[HandSlot, ...] = (HandSlot("left"), HandSlot("right")),
        reroot_offset: int = 0,
        noise: StreamNoise | None = None,
        motion_fit_values: int | None = None,
        motion_fit_lead: int = 0,
    ):
        """reroot_offset: frames added to every hand's first window, so that smoothers started
        together (one per hand track, multiperson.py) do not all re-root on the same frame.
        noise: the stream's noise estimates when its owner shares them with other smoothers
        (and updates them, preparing every hand of a frame at once); by default its own.
        motion_fit_values: a learnt motion sigma's fit whose banded system has more values
        than this (21 per frame fitted on) takes one likelihood per add, so that several hands
        fitting at once spread it over frames; a smaller one, and any with None, ends on the
        frame it starts (the same sigma either way, taken up later when spread).
        motion_fit_lead: frames by which a learnt motion sigma's fits come early (each on the
        frames so far), so that hands followed from the same frame (one smoother each,
        multiperson.py) fit on different frames without taking up their sigma later."""
        self.rig = rig
        self.config = config or EstimatorConfig()
        self.hands = tuple(hands)
        self.motion_model = self.config.streaming_motion_model
        self.motion_fit_values = motion_fit_values
        self.motion_fit_lead = motion_fit_lead
        H = len(self.hands)
        self.noise = noise or StreamNoise(self.config)
        self.builder = FactorBuilder(rig, self.config, H, self.noise.sigma.value, incremental=True)
        # Stagger the hands' re-roots across the window, so no frame pays for two.
        window = self.config.incremental_window
        self._tracks = [_HandTrack(self, h, window + (h * window) // H + reroot_offset) for h in range(H)]
        if self.config.bone_lengths is not None:
            # A given profile needs no data: estimate_hand_profiles checks it and derives the palm.
            no_frames = np.zeros((0, H, NUM_JOINTS))
            bones, palms = estimate_hand_profiles(
                np.zeros((0, H, NUM_JOINTS, 3)), no_frames.astype(bool), no_frames, self.hands, self.config
            )
            for track, b, p in zip(self._tracks, bones, palms):
                track.bones, track.palms, track.warmup = b, p, None
        self._slot = -1
        self._records: deque[_FrameRecord] = deque()
        # [H] per recent frame, newest last: the hands estimated in it (present, not failed), for
        # the lag covariances' NaN where the hand lacks an estimate l frames before
        self._estimated: deque[np.ndarray] = deque(maxlen=max(COVARIANCE_LAGS))
        self.solver_failures = 0  # (frame, hand) pairs whose factors the solver could not take

    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = 1
        return gtsam.ISAM2(params)

    @property
    def reroots(self) -> int:
        return sum(t.reroots for t in self._tracks)

    @property
    def motion_sigmas(self) -> list[float]:
        """Per hand, the motion prior's sigma in use (configured, default or learnt)."""
        return [float(t.motion_sigma) for t in self._tracks]

    # -- the public interface ----------------------------------------------------------------

    def add(self, frame: FrameDetections) -> FramePoses:
        """Add one frame (cameras in rig order, hands as given at construction); return its
        estimate, available before any later frame arrives."""
        if tuple(frame.cameras) != self.rig.names:
            raise ValueError(f"frame cameras {list(frame.cameras)} differ from the rig's {list(self.rig.names)}")
        if tuple(frame.hands) != self.hands:
            raise ValueError(f"frame hands {frame.hands} differ from the smoother's {self.hands}")
        if self._records and frame.time <= self._records[-1].time:
            raise ValueError(f"frame time {frame.time} is not after the previous frame's {self._records[-1].time}")
        prepared = self.noise.prepare(self.rig, frame, self.config)
        joints, failed = self.solve(frame, prepared)
        errors = view_errors(self.rig, joints[None], frame.keypoints[None])[0]
        return self.finish(frame, prepared, joints, failed, errors)

    def initial_joints(self, time: float, prepared: PreparedFrame) -> np.ndarray:
        """Where each hand's joints [H, 21, 3] start in the frame :meth:`solve` is given next
        (_HandTrack.initial_point), for its owner to linearise the projections of several
        smoothers' hands at once (FactorBuilder.projection_rows)."""
        tri = prepared.triangulation
        return np.stack([track.initial_point(time, tri.points[h], tri.valid[h]) for h, track in enumerate(self._tracks)])

    def solve(self, frame: FrameDetections, prepared: PreparedFrame, rows: list | None = None) -> tuple[np.ndarray, list[int]]:
        """The solver's part of :meth:`add`, for a frame :meth:`add` has checked and
        ``self.noise`` prepared (the owner of a shared noise prepares every hand of a frame in
        one call): each present hand's factors into its iSAM2. rows: per hand, its projection
        rows at :meth:`initial_joints` where the owner computed them (None: computed here, the
        present hands' in one call). Returns the
        joints [H, 21, 3] (NaN where absent or failed) and the hands the solver failed on."""
        self._slot += 1
        slot = self._slot
        self.builder.set_pixel_sigma(self.noise.sigma.value)
        pixels, confidence, tri, present = prepared.pixels, prepared.gated_confidence, prepared.triangulation, prepared.present
        joints = np.full((len(self.hands), NUM_JOINTS, 3), np.nan)
        failed = []
        if rows is None:
            rows = self._projection_rows(frame.time, prepared)
        for h, track in enumerate(self._tracks):
            if present[h]:
                try:
                    joints[h] = track.add(slot, frame.time, pixels, confidence, tri.points[h], tri.valid[h], tri.views[h], rows[h])
                except RuntimeError:  # how GTSAM's C++ exceptions arrive (IndeterminantLinearSystem...)
                    track.restart()
                    failed.append(h)
            else:
                track.release_retired()
                if track.end_segment_if_gone(frame.time):
                    self._read_final_estimates(h, track)
                    track.retire_window()
        return joints, failed

    def _projection_rows(self, time: float, prepared: PreparedFrame) -> list:
        """Per hand, the projection rows of the present hands at :meth:`initial_joints`, in one
        call (FactorBuilder.hands_projection_rows); None for an absent hand, and for a hand
        alone, whose rows are computed where its factors are added."""
        rows = [None] * len(self.hands)
        present = np.flatnonzero(prepared.present)
        if len(present) > 1:
            tri = prepared.triangulation
            starts = np.stack([self._tracks[h].initial_point(time, tri.points[h], tri.valid[h]) for h in present])
            together = self.builder.hands_projection_rows(prepared.pixels[:, present], prepared.gated_confidence[:, present], starts)
            for h, hand_rows in zip(present.tolist(), together):
                rows[h] = hand_rows
        return rows

    def finish(self, frame: FrameDetections, prepared: PreparedFrame, joints: np.ndarray, failed: list[int], errors: np.ndarray) -> FramePoses:
        """The rest of :meth:`add` after :meth:`solve`: the frame's figures and its record.
        errors: [C, H, 21] the distorted-pixel distance of the joints' projections to the
        frame's detections (results.view_errors)."""
        # The figures are assembled here, frame by frame, rather than by results.poses_from_solution
        # over the recording: a stream's answer is due before the next frame, and whether a
        # joint is still supported (anchored within interpolate_frames) is state carried
        # from frame to frame (causal: only past anchors count).
        confidence, present = prepared.gated_confidence, prepared.present
        anchored = inlier_views(errors, confidence, self.noise.threshold.value).sum(axis=0) >= MIN_ANCHOR_VIEWS
        supported = np.zeros((len(self.hands), NUM_JOINTS), dtype=bool)
        for h, track in enumerate(self._tracks):
            if present[h]:
                track.frames_since_anchor = np.where(anchored[h], 0.0, track.frames_since_anchor + 1.0)
                supported[h] = track.frames_since_anchor <= self.config.interpolate_frames
        self.solver_failures += len(failed)
        estimated = present.copy()
        estimated[failed] = False
        covariances = self._read_covariances(estimated) if self.config.compute_covariance else (None, None)
        self._estimated.append(estimated)
        self._records.append(
            _FrameRecord(self._slot, frame.frame, frame.time, frame.keypoints, confidence, present, supported, joints, tuple(failed))
        )
        self._forget_final_records()
        return self._assemble(self._records[-1], errors, *covariances)

    def refine(self, iterations: int = 3) -> None:
        """Extra iSAM2 iterations over the current windows (relinearisation without new data)."""
        for _ in range(iterations):
            for track in self._tracks:
                track.refine()
                track.origin.inputs.append((_REFINE, self.builder.sigma_px))  # for checkpoints

    def window_estimates(self) -> list[FramePoses]:
        """The current (revised) estimates of every frame a hand may still revise, oldest first."""
        out = []
        for record in self._records:
            for h, track in enumerate(self._tracks):
                if record.present[h] and track.holds(record.slot):
                    record.joints[h] = track.read(record.slot)
            errors = view_errors(self.rig, record.joints[None], record.keypoints[None])[0]
            out.append(self._assemble(record, errors))
        return out

    def checkpoint(self) -> bytes:
        """The smoother's state as bytes; :meth:`restore` continues from it with exactly the
        numbers this smoother would give. Its size and the cost of restoring it are bounded by
        the window, not by the frames seen: each hand's iSAM2 is stored as how it began (the
        re-root's marginal) and the frames it has taken since, which restoring replays."""
        tracks = []
        for track in self._tracks:
            origin = track.origin
            tracks.append({
                "origin_state": origin.state,
                "prior": None if origin.prior is None else origin.prior.serialize(),
                "prior_values": None if origin.prior_values is None else origin.prior_values.serialize(),
                "inputs": origin.inputs,
                "frames_since_anchor": track.frames_since_anchor,
            })
        state = {
            "version": CHECKPOINT_VERSION,
            "hands": self.hands,
            "cameras": self.rig.names,
            "sigma": self.noise.sigma,
            "threshold": self.noise.threshold,
            "builder_sigma": self.builder.sigma_px,
            "motion_fit_values": self.motion_fit_values,
            "motion_fit_lead": self.motion_fit_lead,
            "slot": self._slot,
            "solver_failures": self.solver_failures,
            "records": list(self._records),
            "estimated": list(self._estimated),
            "tracks": tracks,
        }
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(
        cls, rig: Rig, config: EstimatorConfig | None, hands: tuple[HandSlot, ...], checkpoint: bytes
    ) -> "IncrementalSmoother":
        """A smoother that continues from :meth:`checkpoint`'s bytes (same rig, config, hands).

        The bytes are trusted (pickle): only a checkpoint this process's own kind wrote."""
        state = pickle.loads(checkpoint)
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {state.get('version')}, expected {CHECKPOINT_VERSION}")
        smoother = cls(rig, config, hands, motion_fit_values=state["motion_fit_values"], motion_fit_lead=state["motion_fit_lead"])
        if tuple(state["hands"]) != smoother.hands or tuple(state["cameras"]) != rig.names:
            raise ValueError("the checkpoint is of another rig or other hands")
        smoother.noise.sigma, smoother.noise.threshold = state["sigma"], state["threshold"]
        smoother._slot = state["slot"]
        smoother.solver_failures = state.get("solver_failures", 0)  # absent from older checkpoints
        smoother._records = deque(state["records"])
        smoother._estimated.extend(state.get("estimated", ()))  # absent from older checkpoints: lags NaN on 2 frames
        for track, saved in zip(smoother._tracks, state["tracks"], strict=True):
            for name, value in copy.deepcopy(saved["origin_state"]).items():
                setattr(track, name, value)
            origin = _TrackOrigin(saved["origin_state"])
            if saved["prior"] is not None:
                origin.prior, origin.prior_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
                origin.prior.deserialize(saved["prior"])
                origin.prior_values.deserialize(saved["prior_values"])
                graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
                graph.push_back(origin.prior)
                values.insert(origin.prior_values)
                track.pending_prior = (graph, values)
            track.origin = origin
            for entry in saved["inputs"]:
                *frame_inputs, sigma = entry
                smoother.builder.set_pixel_sigma(sigma)
                if entry[0] == _REFINE:
                    track.refine()
                    origin.inputs.append(entry)
                else:
                    track.add(*frame_inputs)
            track.frames_since_anchor = saved["frames_since_anchor"]
        smoother.builder.set_pixel_sigma(state["builder_sigma"])
        return smoother

    # -- internals ---------------------------------------------------------------------------

    def _read_covariances(self, estimated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The covariances [H, 21, 3, 3] and lag covariances [H, 21, 2, 3, 3] of the frame just
        solved (NaN where a hand has no estimate in it, or none l frames before); estimated: [H]
        the hands estimated in it."""
        H = len(self.hands)
        covariance = np.full((H, NUM_JOINTS, 3, 3), np.nan)
        lagged = np.full((H, NUM_JOINTS, len(COVARIANCE_LAGS), 3, 3), np.nan)
        for h in np.flatnonzero(estimated).tolist():
            lags = [lag for lag in COVARIANCE_LAGS if len(self._estimated) >= lag and self._estimated[-lag][h]]
            covariance[h], lagged[h] = self._tracks[h].covariances(self._slot, lags)
        return covariance, lagged

    def _read_final_estimates(self, hand: int, track: _HandTrack) -> None:
        """Store the last estimates of the frames in ``track``'s window, before it retires."""
        for record in self._records:
            if record.present[hand] and track.holds(record.slot):
                record.joints[hand] = track.read(record.slot)

    def _forget_final_records(self) -> None:
        """Drop frames that no hand can revise any more (older than every hand's window)."""
        oldest = min((t.window[0].slot for t in self._tracks if t.window), default=self._slot)
        while self._records and self._records[0].slot < oldest:
            self._records.popleft()

    def _assemble(self, record: _FrameRecord, errors: np.ndarray, covariance=None, lag_covariance=None) -> FramePoses:
        """The record's FramePoses; covariance [H, 21, 3, 3] and lag_covariance [H, 21, 2, 3, 3]
        where given (a frame's estimate as first emitted)."""
        views, reprojection = view_figures(errors, record.confidence, self.noise.threshold.value, camera_axis=0)
        valid = record.present[:, None] & record.supported & np.all(np.isfinite(record.joints), axis=-1)
        return FramePoses(
            frame=int(record.frame),
            time=float(record.time),
            joints=np.where(valid[..., None], record.joints, np.nan),
            valid=valid,
            views=np.where(valid, views, 0),
            reprojection_error=np.where(valid, reprojection, np.nan),
            hands=self.hands,
            covariance=covariance,
            solver_failed_hands=record.solver_failed_hands,
            lag_covariance=lag_covariance,
        )
