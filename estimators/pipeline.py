"""One entry point for every estimator: detections in, :class:`Poses` out."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from .batch import BatchSmoother
from .camera import Rig
from .config import EstimatorConfig
from .incremental import IncrementalSmoother
from .initialisation import prepare_observations, triangulate_observations
from .reference import reference_estimate
from .reporting import poses_from_triangulation
from .triangulation import triangulate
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
    started = time.perf_counter()
    if method == "batch":
        return BatchSmoother(rig, config).smooth(detections, progress=progress)
    if method == "reference":
        return reference_estimate(rig, detections, config, progress=progress)
    if method == "incremental":
        smoother = IncrementalSmoother(rig, config, detections.hands)
        if tuple(detections.cameras) != rig.names:
            detections = detections.select_cameras(rig.names)
        frames, latencies = [], []
        for frame in detections:
            tick = time.perf_counter()
            frames.append(smoother.add(frame))
            latencies.append(time.perf_counter() - tick)
            if progress:
                progress(1)
        poses = Poses.from_frames(frames, hands=detections.hands)
        lat_ms = np.array(latencies) * 1000.0
        poses.info.update(
            method="incremental",
            wall_s=time.perf_counter() - started,
            latency_ms_p50=float(np.percentile(lat_ms, 50)) if lat_ms.size else None,
            latency_ms_p99=float(np.percentile(lat_ms, 99)) if lat_ms.size else None,
            reroots=smoother.reroots,
        )
        return poses
    obs = prepare_observations(rig, detections, config)
    if method == "robust-dlt":
        tri = triangulate_observations(rig, obs.pixels, obs.confidence, config)
    else:
        tri = triangulate(
            rig, np.moveaxis(obs.pixels, 1, 0), np.moveaxis(obs.confidence, 1, 0), min_confidence=max(config.min_confidence, 1e-12)
        )
        tri.threshold_px = np.inf  # plain DLT uses, and so counts, every view
    poses = poses_from_triangulation(rig, detections, obs, tri, config, method)
    if progress:
        progress(len(detections))
    poses.info["wall_s"] = time.perf_counter() - started
    return poses
