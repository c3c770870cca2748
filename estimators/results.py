"""The last stage of every method: solved joints -> :class:`Poses`, with the same figures for
every method: views used, reprojection error against the detections (in distorted image
pixels) and validity.
"""

from __future__ import annotations

import numpy as np

from .camera import Rig
from .triangulation import Triangulation
from .types import Detections, Poses

# A joint is anchored in a frame when at least this many views agree with its estimate; a
# joint is valid within the configured reach (interpolate_frames) of an anchored frame.
MIN_ANCHOR_VIEWS = 2


def view_errors(rig: Rig, joints: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """Distorted-pixel distance [T, C, H, 21] between joints [T, H, 21, 3] projected into every
    camera and the detections [T, C, H, 21, 2] (NaN where either is missing)."""
    projected = np.moveaxis(rig.project(joints), 0, 1)  # [T, C, H, 21, 2]
    return np.linalg.norm(projected - keypoints, axis=-1)


def inlier_views(errors: np.ndarray, confidence: np.ndarray, threshold_px: float) -> np.ndarray:
    """[T, C, H, 21] which used observations agree with the estimate within the threshold."""
    return (confidence > 0) & np.isfinite(errors) & (errors <= threshold_px)


def view_figures(errors: np.ndarray, confidence: np.ndarray, threshold_px: float, camera_axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Per joint: the number of agreeing views and their mean error (NaN where none), from
    errors and confidences whose ``camera_axis`` runs over the cameras."""
    inliers = inlier_views(errors, confidence, threshold_px)
    views = inliers.sum(axis=camera_axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        reprojection = np.where(inliers, errors, 0.0).sum(axis=camera_axis) / views
    return views, np.where(views > 0, reprojection, np.nan)


def segment_ids(links: np.ndarray, present: np.ndarray) -> np.ndarray:
    """[T, H] time-linked segment id of each present frame (-1 where absent)."""
    T, H = present.shape
    ids = np.full((T, H), -1)
    counter = 0
    for t in range(T):
        for h in np.flatnonzero(present[t]):
            if links[t, h] >= 0:
                ids[t, h] = ids[links[t, h], h]
            else:
                ids[t, h] = counter
                counter += 1
    return ids


def supported_joints(anchored: np.ndarray, segments: np.ndarray, reach: int, bidirectional: bool) -> np.ndarray:
    """[T, H, 21] joints within ``reach`` frames (same segment) of a frame where they had 2 views.

    anchored: [T, H, 21] joint seen by >= MIN_ANCHOR_VIEWS agreeing views. With bidirectional False only past
    frames count, as for a causal (streaming) estimate.
    """
    T, H, J = anchored.shape
    supported = anchored.copy()
    orders = [range(T)] + ([range(T - 1, -1, -1)] if bidirectional else [])
    for order in orders:
        for h in range(H):
            since = np.full(J, np.inf)
            current = -1
            for t in order:
                if segments[t, h] < 0:
                    current, since = -1, np.full(J, np.inf)
                    continue
                if segments[t, h] != current:
                    current, since = segments[t, h], np.full(J, np.inf)
                since = np.where(anchored[t, h], 0.0, since + 1.0)
                supported[t, h] |= since <= reach
    return supported


def poses_from_solution(
    rig: Rig,
    detections: Detections,
    confidence: np.ndarray,
    joints: np.ndarray,
    present: np.ndarray,
    links: np.ndarray,
    threshold_px: float,
    reach: int,
    covariance: np.ndarray | None = None,
    bidirectional: bool = True,
    single_view: np.ndarray | None = None,
    lag_covariance: np.ndarray | None = None,
    smoothing_bias: np.ndarray | None = None,
) -> Poses:
    """Poses from joints [T, H, 21, 3] solved for the ``present`` [T, H] hands.

    detections: cameras in rig order. confidence: [T, C, H, 21] the confidences the method
    used. links: [T, H] time links (segments). threshold_px: the distance within which a view
    agrees with the estimate. reach: frames a joint stays valid from an anchored frame.
    single_view: [T, H] the present hand-frames bridged from one view, reported as their
    validity class; their joints are valid by the same rule as the others (anchored, or
    within ``reach`` of an anchored frame). covariance, lag_covariance, smoothing_bias: Poses'
    fields.
    """
    joints = np.where(present[..., None, None], joints, np.nan)
    errors = view_errors(rig, joints, detections.keypoints)
    views, reprojection = view_figures(errors, confidence, threshold_px, camera_axis=1)
    segments = segment_ids(links, present)
    supported = supported_joints(views >= MIN_ANCHOR_VIEWS, segments, reach, bidirectional)
    valid = present[..., None] & np.all(np.isfinite(joints), axis=-1) & supported
    return Poses(
        frames=detections.frames,
        times=detections.times,
        joints=joints,
        valid=valid,
        views=np.where(valid, views, 0),
        reprojection_error=np.where(valid, reprojection, np.nan),
        hands=detections.hands,
        covariance=covariance,
        single_view=None if single_view is None else single_view & valid.any(axis=-1),
        lag_covariance=lag_covariance,
        smoothing_bias=smoothing_bias,
    )


def poses_from_triangulation(rig: Rig, detections: Detections, confidence: np.ndarray, tri: Triangulation, method: str) -> Poses:
    """The DLT baselines reported with the same figures as the factor graph (no interpolation:
    a joint is valid exactly where it triangulated)."""
    T, H = tri.valid.shape[:2]
    present = np.ones((T, H), dtype=bool)
    no_links = np.full((T, H), -1)
    poses = poses_from_solution(rig, detections, confidence, tri.points, present, no_links, tri.threshold_px, reach=0)
    poses.valid &= tri.valid
    poses.joints[~poses.valid] = np.nan
    poses.views[~poses.valid] = 0
    poses.reprojection_error[~poses.valid] = np.nan
    poses.info.update(method=method, outlier_threshold_px=tri.threshold_px)
    return poses
