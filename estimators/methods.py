"""Every estimation method, one way through: prepare (prepare.py) -> solve (batch.py,
incremental.py, reference.py, or a DLT) -> assemble the :class:`Poses` (results.py).
:func:`estimate` is the one entry point; :data:`METHODS` names what it accepts.
"""

from __future__ import annotations

from time import perf_counter
from typing import Callable

import numpy as np

from .batch import BatchSmoother
from .camera import Rig
from .config import ConfigError, EstimatorConfig
from .incremental import IncrementalSmoother
from .multiperson import assign_detections, config_for_hands, needs_association, stream_recording
from .prepare import prepare_observations, prepare_recording, time_links, triangulate_every_view, triangulate_observations
from .reference import ReferenceConfig, solve_recording
from .results import poses_from_solution, poses_from_triangulation
from .types import Detections, Poses

METHODS = {
    "batch": "factor graph over the whole sequence, Levenberg-Marquardt (smoothed)",
    "incremental": "factor graph frame by frame with iSAM2 (causal: what a live stream gets)",
    "robust-dlt": "per-frame confidence-weighted DLT with outlier views rejected",
    "dlt": "per-frame confidence-weighted DLT over every view",
    "reference": "the published method: per-frame L-BFGS-B on reprojection + smoothness + Procrustes shape",
}


def estimate(
    rig: Rig,
    detections: Detections,
    method: str = "batch",
    config: EstimatorConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> Poses:
    """3D hands for every frame of ``detections`` with the named method (see METHODS).

    progress, if given, is called with the number of frames newly finished.
    """
    config = config or EstimatorConfig()
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    if method == "incremental" and config.compute_covariance and config.covariance_kind != "posterior":
        # A filter's estimates come from a different system at each frame: no one information to
        # re-draw the keypoints through. (A live session's stream computes its posterior whatever
        # the field says: the same session's Smooth may want the batch's sampling ones.)
        raise ConfigError(
            f"config field 'covariance_kind' must be 'posterior' for the incremental method, got {config.covariance_kind!r}",
            field="covariance_kind",
        )
    if needs_association(detections, config):
        return _associated(rig, detections, method, config, progress)
    if method == "batch":
        return _batch(rig, detections, config, progress)
    if method == "incremental":
        return _incremental(rig, detections, config, progress)
    if method == "reference":
        return reference_estimate(rig, detections, config, progress=progress)
    return _dlt(rig, detections, config, method, progress)


def _associated(rig: Rig, detections: Detections, method: str, config: EstimatorConfig, progress) -> Poses:
    """Detections without identities: associated first (multiperson.py), then solved. The
    incremental method associates as a live stream does, frame by frame; the others use the
    whole recording (forward and backward in time)."""
    started = perf_counter()
    if method == "incremental":
        poses, smoother, seconds = stream_recording(rig, detections, config, progress)
        poses.info.update(_stream_figures(smoother, seconds, started))
    else:
        assigned = assign_detections(rig, detections, config)
        associated = perf_counter()
        solver_config = config_for_hands(config, len(assigned.hands)).replace(association="auto")
        poses = estimate(rig, assigned, method, solver_config, progress)
        poses.info["association_s"] = associated - started
        poses.info["wall_s"] = perf_counter() - started
    poses.info["associated"] = True
    poses.info["people"] = len({slot.person for slot in poses.hands if slot.person is not None})
    return poses


def _batch(rig: Rig, detections: Detections, config: EstimatorConfig, progress) -> Poses:
    started = perf_counter()
    prepared = prepare_recording(rig, detections, config)
    prepare_s = perf_counter() - started
    joints, uncertainty, figures = BatchSmoother(rig, config).solve(prepared, progress)
    solved = perf_counter()
    observations = prepared.observations
    poses = poses_from_solution(
        rig, observations.detections, prepared.gated_confidence, joints, prepared.present, prepared.links,
        prepared.triangulation.threshold_px, config.interpolate_frames, bidirectional=True,
        single_view=prepared.single_view, **(vars(uncertainty) if uncertainty is not None else {}),  # its fields are Poses'
    )  # fmt: skip
    poses.info.update(
        method="batch",
        windows=figures["windows"],
        factors=figures["factors"],
        iterations=figures["iterations"],
        prepare_s=prepare_s,
        build_s=figures["build_s"],
        solve_s=figures["solve_s"],
        wall_s=perf_counter() - started,
        outlier_threshold_px=prepared.triangulation.threshold_px,
        sigma_px=prepared.sigma_px,
        motion_sigmas=[None if np.isnan(sigma) else sigma for sigma in prepared.motion_sigmas.tolist()],
        bone_lengths=prepared.bone_lengths.tolist(),
        bone_sigmas=prepared.bone_sigmas.tolist(),
        palm_sigmas=prepared.palm_sigmas.tolist(),
        single_view_hand_frames=int(poses.single_view.sum()),
    )
    poses.info["report_s"] = perf_counter() - solved
    return poses


def _incremental(rig: Rig, detections: Detections, config: EstimatorConfig, progress) -> Poses:
    """The stream a live session gets, replayed: the smoother sees one frame at a time and
    prepares and assembles each itself (see IncrementalSmoother.add)."""
    started = perf_counter()
    smoother = IncrementalSmoother(rig, config, detections.hands)
    if tuple(detections.cameras) != rig.names:
        detections = detections.select_cameras(rig.names)
    frames, latencies = [], []
    for frame in detections:
        tick = perf_counter()
        frames.append(smoother.add(frame))
        latencies.append(perf_counter() - tick)
        if progress:
            progress(1)
    poses = Poses.from_frames(frames, hands=detections.hands)
    poses.info.update(
        _stream_figures(smoother, np.array(latencies), started),
        motion_sigmas=[None if np.isnan(sigma) else sigma for sigma in smoother.motion_sigmas],
    )
    return poses


def _stream_figures(smoother, seconds: np.ndarray, started: float) -> dict:
    """The figures of a recording streamed frame by frame: ``seconds`` each frame took."""
    lat_ms = seconds * 1000.0
    return dict(
        method="incremental",
        wall_s=perf_counter() - started,
        latency_ms_p50=float(np.percentile(lat_ms, 50)) if lat_ms.size else None,
        latency_ms_p99=float(np.percentile(lat_ms, 99)) if lat_ms.size else None,
        reroots=smoother.reroots,
        solver_failures=smoother.solver_failures,
    )


def _dlt(rig: Rig, detections: Detections, config: EstimatorConfig, method: str, progress) -> Poses:
    started = perf_counter()
    observations = prepare_observations(rig, detections, config)
    triangulate = triangulate_observations if method == "robust-dlt" else triangulate_every_view
    tri = triangulate(rig, observations.pixels, observations.confidence, config)
    poses = poses_from_triangulation(rig, observations.detections, observations.confidence, tri, method)
    if progress:
        progress(len(detections))
    poses.info["wall_s"] = perf_counter() - started
    return poses


def reference_estimate(
    rig: Rig,
    detections: Detections,
    config: EstimatorConfig | None = None,
    reference: ReferenceConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> Poses:
    """The published method on ``detections``: :class:`Poses` with the same figures as every
    other method, and solver figures in ``poses.info`` (``method`` = "reference").

    config: its min_confidence, max_gap_s, outlier_threshold_px and interpolate_frames are used;
    the wrist's confidence is always 1.0, as the published method sets it. reference: the
    method's weights, windows and solver settings (default: the published ones).
    progress, if given, is called with the number of frames newly finished after each window.
    """
    started = perf_counter()
    config = (config or EstimatorConfig()).replace(wrist_confidence=1.0)
    reference = reference or ReferenceConfig()
    observations = prepare_observations(rig, detections, config)
    tri = triangulate_observations(rig, observations.pixels, observations.confidence, config)
    prepared = perf_counter()
    joints, present, figures = solve_recording(rig, observations, tri, reference, config.max_gap_s, progress)
    solved = perf_counter()
    links = time_links(observations.detections.times, present, config.max_gap_s)
    poses = poses_from_solution(
        rig, observations.detections, observations.confidence, joints, present, links, tri.threshold_px,
        config.interpolate_frames, bidirectional=True,
    )  # fmt: skip
    poses.info.update(
        method="reference",
        **figures,
        prepare_s=prepared - started,
        solve_s=solved - prepared,
        wall_s=perf_counter() - started,
        outlier_threshold_px=tri.threshold_px,
        reference=reference.to_dict(),
    )
    return poses
