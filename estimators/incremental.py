"""Incremental smoothing with iSAM2: one frame in, that frame's 3D hands out at once.

Plain iSAM2 grows slower as the session grows (DESIGN.md: 6 ms at frame 100, 37 ms at frame
1800), so the smoother keeps a bounded window: after ``incremental_window`` frames it re-roots,
starting a fresh iSAM2 whose only history is a Gaussian prior on the newest frame(s) (mean and
marginal covariance from the old one). The re-root touches 21 joints per hand, so the per-frame
cost stays flat however long the stream runs. Within a window, earlier frames keep being
refined; :meth:`IncrementalSmoother.window_estimates` reads those revisions.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from .camera import Rig
from .config import EstimatorConfig
from .factors import FactorBuilder
from .initialisation import (
    MIN_TRIANGULATED_JOINTS,
    effective_confidence,
    DEFAULT_PIXEL_SIGMA,
    estimate_hand_profiles,
    estimate_pixel_sigma,
    gate_observations,
    place_canonical_hand,
    triangulate_observations,
)
from .reporting import inlier_views, view_errors
from .skeleton import NUM_JOINTS
from .types import FrameDetections, FramePoses, HandSlot


@dataclass(eq=False)
class _FrameRecord:
    """What the smoother keeps of a frame while it is in the window."""

    slot: int
    frame: int
    time: float
    keypoints: np.ndarray  # [C, H, 21, 2] as detected (distorted)
    confidence: np.ndarray  # [C, H, 21] effective
    present: np.ndarray  # [H]
    supported: np.ndarray  # [H, 21] valid by the causal support rule at the time
    graph: gtsam.NonlinearFactorGraph  # the frame's factors, held so freeing them can be spread


class IncrementalSmoother:
    """Streaming estimator: :meth:`add` takes a frame's detections and returns its poses."""

    def __init__(
        self,
        rig: Rig,
        config: EstimatorConfig | None = None,
        hands: tuple[HandSlot, ...] = (HandSlot("left"), HandSlot("right")),
    ):
        self.rig = rig
        self.config = config or EstimatorConfig()
        self.hands = tuple(hands)
        H = len(self.hands)
        self.builder = FactorBuilder(rig, self.config, H, self.config.sigma_px or DEFAULT_PIXEL_SIGMA, incremental=True)
        # Without a configured pixel noise, the first frames estimate it (running median).
        self._sigma_samples: list[float] | None = None if self.config.sigma_px else []
        self._slot = -1
        self._window: deque[_FrameRecord] = deque()
        self._last_slot = np.full(H, -1)  # newest slot in which each hand was present
        self._prev_slot = np.full(H, -1)  # the one before it, when time-linked (constant velocity)
        self._last_time = np.full(H, -np.inf)
        self._prev_time = np.full(H, -np.inf)
        self._last_estimate = [None] * H
        self._frames_since_anchor = np.full((H, NUM_JOINTS), np.inf)
        self._bones: list[np.ndarray | None] = [None] * H
        self._palms: list[np.ndarray | None] = [None] * H
        self._warmup: list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = [[] for _ in range(H)]
        if self.config.bone_lengths is not None:
            profiles, palms = estimate_hand_profiles(
                np.zeros((0, H, NUM_JOINTS, 3)), np.zeros((0, H, NUM_JOINTS), bool), np.zeros((0, H, NUM_JOINTS)), self.hands, self.config
            )
            self._bones, self._palms = list(profiles), list(palms)
        self._isam = self._new_isam()
        self._retired_isam: gtsam.ISAM2 | None = None
        self._retired_graphs: deque[gtsam.NonlinearFactorGraph] = deque()
        self.reroots = 0

    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = 1
        return gtsam.ISAM2(params)

    # -- the public interface ----------------------------------------------------------------

    def add(self, frame: FrameDetections) -> FramePoses:
        """Add one frame (cameras in rig order, hands as given at construction); return its
        estimate, available before any later frame arrives."""
        cfg, H = self.config, len(self.hands)
        if tuple(frame.cameras) != self.rig.names:
            raise ValueError(f"frame cameras {list(frame.cameras)} differ from the rig's {list(self.rig.names)}")
        if tuple(frame.hands) != self.hands:
            raise ValueError(f"frame hands {frame.hands} differ from the smoother's {self.hands}")
        if self._window and frame.time <= self._window[-1].time:
            raise ValueError(f"frame time {frame.time} is not after the previous frame's {self._window[-1].time}")
        self._release_retired()
        self._slot += 1
        slot = self._slot
        pixels = self.rig.undistort(frame.keypoints, camera_axis=0)
        confidence = effective_confidence(frame.confidence, pixels, cfg)
        pixels = np.where((confidence > 0)[..., None], pixels, np.nan)
        tri = triangulate_observations(self.rig, pixels, confidence, cfg)
        self._update_pixel_sigma(tri, confidence)
        confidence = gate_observations(confidence, tri, cfg)
        present = tri.valid.sum(axis=-1) >= MIN_TRIANGULATED_JOINTS

        if len(self._window) >= cfg.incremental_window:
            graph, values = self._reroot()
        else:
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        linked = present & (self._last_slot >= 0) & (frame.time - self._last_time <= cfg.max_gap_s)
        for h in np.flatnonzero(present):
            self._add_hand(graph, values, slot, h, tri, frame.time, bool(linked[h]))
        self.builder.add_projections(graph, slot, pixels, confidence, present)
        if values.size() or graph.size():
            self._isam.update(graph, values)

        joints = self._read_slot(slot, present)
        for h in np.flatnonzero(present):
            self._last_estimate[h] = joints[h].copy()
            self._warm_up_profile(h, tri.points[h], tri.valid[h], tri.views[h])
        for h in np.flatnonzero(~present):
            if frame.time - self._last_time[h] > cfg.max_gap_s:
                self._last_slot[h] = -1  # the hand's segment has ended
        poses, supported = self._frame_poses(frame, joints, confidence, present, tri.threshold_px, linked)
        self._window.append(_FrameRecord(slot, frame.frame, frame.time, frame.keypoints, confidence, present, supported, graph))
        return poses

    def refine(self, iterations: int = 3) -> None:
        """Extra iSAM2 iterations over the current window (relinearisation without new data)."""
        for _ in range(iterations):
            self._isam.update()

    def window_estimates(self) -> list[FramePoses]:
        """The current (revised) estimates of every frame still in the window, oldest first."""
        out = []
        threshold = self._threshold
        for record in self._window:
            joints = self._read_slot(record.slot, record.present)
            errors = view_errors(self.rig, joints[None], record.keypoints[None])[0]
            out.append(self._assemble(record.frame, record.time, joints, errors, record.confidence, record.present, record.supported, threshold))
        return out

    # -- internals ---------------------------------------------------------------------------

    _threshold: float = 20.0

    def _add_hand(self, graph, values, slot: int, h: int, tri, time: float, linked: bool) -> None:
        cfg, builder = self.config, self.builder
        points, valid = tri.points[h], tri.valid[h]
        init = points.copy()
        missing = ~valid
        if np.any(missing):
            if linked and self._last_estimate[h] is not None:
                init[missing] = self._last_estimate[h][missing]
            else:
                template = place_canonical_hand(points, valid, self.hands[h].side, self._bones[h])
                init[missing] = template[missing]
        for j in range(NUM_JOINTS):
            values.insert(builder.key(slot, h, j), init[j])
            if missing[j]:
                builder.add_fallback_prior(graph, slot, h, j, init[j])
        if self._bones[h] is not None:
            builder.add_skeleton(graph, slot, h, self._bones[h], self._palms[h])
        if linked:
            dt = time - self._last_time[h]
            if cfg.motion_model == "constant_position":
                builder.add_constant_position(graph, int(self._last_slot[h]), slot, h, dt)
            elif cfg.motion_model == "constant_velocity" and self._prev_slot[h] >= 0:
                dt0 = self._last_time[h] - self._prev_time[h]
                builder.add_constant_velocity(graph, (int(self._prev_slot[h]), int(self._last_slot[h]), slot), h, (dt0, dt))
            self._prev_slot[h], self._prev_time[h] = self._last_slot[h], self._last_time[h]
        else:
            self._prev_slot[h], self._prev_time[h] = -1, -np.inf
            self._frames_since_anchor[h] = np.inf
        self._last_slot[h], self._last_time[h] = slot, time

    def _update_pixel_sigma(self, tri, confidence) -> None:
        if self._sigma_samples is None:
            return
        sigma = estimate_pixel_sigma(tri, confidence)
        if sigma is not None:
            self._sigma_samples.append(sigma)
            self.builder.set_pixel_sigma(float(np.median(self._sigma_samples)))
        if len(self._sigma_samples) >= self.config.bone_warmup_frames:
            self._sigma_samples = None  # frozen from here on

    def _warm_up_profile(self, h: int, points, valid, views) -> None:
        """Without a hand profile, bone lengths come from the first frames' triangulations."""
        if self._bones[h] is not None:
            return
        self._warmup[h].append((points, valid, views))
        if len(self._warmup[h]) >= self.config.bone_warmup_frames:
            p, v, n = (np.stack([w[i] for w in self._warmup[h]])[:, None] for i in range(3))
            bones, palms = estimate_hand_profiles(p, v, n, (self.hands[h],), self.config.replace(bone_lengths=None))
            self._bones[h], self._palms[h] = bones[0], palms[0]
            self._warmup[h] = []

    def _read_slot(self, slot: int, present: np.ndarray) -> np.ndarray:
        joints = np.full((len(self.hands), NUM_JOINTS, 3), np.nan)
        for h in np.flatnonzero(present):
            for j in range(NUM_JOINTS):
                joints[h, j] = self._isam.calculateEstimatePoint3(self.builder.key(slot, h, j))
        return joints

    def _reroot(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """Start a fresh iSAM2 whose history is the joint marginal of the newest frame(s).

        The marginal comes from iSAM2's Bayes tree as a Gaussian Bayes net over the kept keys
        (exact, cross-joint correlations included, about 6 ms for 2 frames x 2 hands); each of
        its conditionals enters the new graph as a linear factor at the old linearisation point.
        Releasing the old tree costs about 0.4 ms per frame it held, so that is deferred and
        spread over the following frames (see :meth:`_release_retired`).
        """
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        slots = [self._last_slot] + ([self._prev_slot] if self.config.motion_model == "constant_velocity" else [])
        keys = [
            self.builder.key(int(slot[h]), h, j)
            for slot in slots
            for h in range(len(self.hands))
            if slot[h] >= 0
            for j in range(NUM_JOINTS)
        ]
        keys = [k for k in dict.fromkeys(keys) if self._isam.valueExists(k)]
        if keys:
            marginal = self._isam.jointBayesNet(keys)
            linearisation_point = self._isam.getLinearizationPoint()
            for i in range(marginal.size()):
                graph.add(gtsam.LinearContainerFactor(marginal.at(i), linearisation_point))
            for k in keys:
                values.insert(k, self._isam.calculateEstimatePoint3(k))
        # Frames behind the prior are final now: they leave the window.
        self._retired_graphs.extend(record.graph for record in self._window)
        self._window.clear()
        self._retired_isam = self._isam
        self._isam = self._new_isam()
        self.reroots += 1
        return graph, values

    def _release_retired(self) -> None:
        """Free what the last re-root retired, a piece per frame: the old tree on the frame
        after the re-root, then one frame's factor graph at a time."""
        if self._retired_isam is not None:
            self._retired_isam = None
        elif self._retired_graphs:
            self._retired_graphs.popleft()

    def _frame_poses(self, frame, joints, confidence, present, threshold, linked):
        if threshold is not None:
            self._threshold = threshold
        errors = view_errors(self.rig, joints[None], frame.keypoints[None])[0]
        inliers = inlier_views(errors, confidence, self._threshold)
        anchored = inliers.sum(axis=0) >= 2
        self._frames_since_anchor = np.where(
            present[:, None], np.where(anchored, 0.0, self._frames_since_anchor + 1.0), np.inf
        )
        supported = self._frames_since_anchor <= self.config.interpolate_frames
        poses = self._assemble(frame.frame, frame.time, joints, errors, confidence, present, supported, self._threshold)
        return poses, supported

    def _assemble(self, frame, time, joints, errors, confidence, present, supported, threshold) -> FramePoses:
        inliers = inlier_views(errors, confidence, threshold)
        views = inliers.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            reprojection = np.where(views > 0, np.where(inliers, errors, 0.0).sum(axis=0) / views, np.nan)
        valid = present[:, None] & supported & np.all(np.isfinite(joints), axis=-1)
        return FramePoses(
            frame=int(frame),
            time=float(time),
            joints=np.where(valid[..., None], joints, np.nan),
            valid=valid,
            views=np.where(valid, views, 0),
            reprojection_error=np.where(valid, reprojection, np.nan),
            hands=self.hands,
        )


