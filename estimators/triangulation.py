"""Confidence-weighted DLT triangulation, vectorised over every joint and frame at once.

All functions take undistorted pixels with the camera axis first, ``[C, N, 2]``, so one call
solves N points (all frames x hands x joints) with no Python loop over points. The linear system
is built in normalised image coordinates (better conditioned than pixels) and each view's rows
are scaled by ``sqrt(conf) * f / depth``, which turns the algebraic DLT error into a
confidence-weighted reprojection error in pixels; the depths come from a first pass.

The robust variant rejects outlier views without enumerating camera subsets: iteratively
reweighted least squares with a Geman-McClure weight whose scale is annealed from wide to narrow
(a graduated non-convexity schedule), then a final solve over the views whose reprojection error
is under the threshold. Its cost is a fixed number of weighted solves, however many cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Rig


@dataclass(eq=False)
class Triangulation:
    """Triangulated points and their figures; N is whatever point shape the input had.

    points: [N..., 3] (NaN where invalid). valid: [N...]. views: [N...] views used.
    used: [C, N...] which views were used. view_errors: [C, N...] undistorted reprojection error
    in px of every observed view (NaN where unobserved). reprojection_error: [N...] mean over
    the used views.
    """

    points: np.ndarray
    valid: np.ndarray
    views: np.ndarray
    used: np.ndarray
    view_errors: np.ndarray
    reprojection_error: np.ndarray
    threshold_px: float | None = None  # the outlier threshold the robust variant used


class _RigGeometry:
    """Per-camera arrays the solver needs: [R | t] [C, 3, 4], K [C, 3, 3], mean focal [C]."""

    def __init__(self, rig: Rig):
        self.Rt = np.stack([np.hstack([c.R, c.t[:, None]]) for c in rig.cameras])
        self.K = np.stack([c.K for c in rig.cameras])
        self.K2_inv_T = np.linalg.inv(self.K[:, :2, :2]).transpose(0, 2, 1)
        self.focal = np.sqrt(self.K[:, 0, 0] * self.K[:, 1, 1])
        # A view's two DLT rows are w (u P2 - P0) and w (v P2 - P1) (P = [R | t], rows P0-P2), so
        # their outer products sum to w^2 ((u^2 + v^2) P2P2' - u (P2P0' + P0P2') - v (P2P1' +
        # P1P2') + P0P0' + P1P1'): the normal equations are one product of these per-view
        # coefficients with these fixed matrices [4C, 16] (:func:`_weighted_solve`).
        P0, P1, P2 = self.Rt[:, 0], self.Rt[:, 1], self.Rt[:, 2]

        def outer(a, b):
            return (a[:, :, None] * b[:, None, :]).reshape(len(a), 16)

        self.normal_blocks = np.concatenate(
            [outer(P2, P2), -(outer(P2, P0) + outer(P0, P2)), -(outer(P2, P1) + outer(P1, P2)), outer(P0, P0) + outer(P1, P1)]
        )

    def normalise(self, pixels: np.ndarray) -> np.ndarray:
        """[C, N, 2] pixels -> [C, N, 2] normalised image coordinates."""
        return (pixels - self.K[:, None, :2, 2]) @ self.K2_inv_T

    def camera_points(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] -> [C, N, 3] camera coordinates."""
        return points @ self.Rt[:, :, :3].transpose(0, 2, 1) + self.Rt[:, None, :, 3]

    def depths(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] -> [C, N] depth in each camera."""
        return (points @ self.Rt[:, 2, :3].T + self.Rt[:, 2, 3]).T

    def project(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] -> [C, N, 2] undistorted pixels (NaN behind a camera)."""
        cam = self.camera_points(points)
        with np.errstate(invalid="ignore", divide="ignore"):
            xy = cam[..., :2] / cam[..., 2:3]
        xy[cam[..., 2] <= 1e-9] = np.nan
        return xy @ self.K[:, :2, :2].transpose(0, 2, 1) + self.K[:, None, :2, 2]


def _weighted_solve(geom: _RigGeometry, normalised: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Least-squares point per column: normalised [C, N, 2] (0 where unobserved), row weights
    [C, N] -> [N, 3]. Rows with zero weight drop out; points with fewer than 2 weighted views
    come back NaN."""
    # The rows' normal equations [N, 4, 4] in one product (_RigGeometry.normal_blocks): half the
    # time of stacking the rows and multiplying them per point, the same points to ~1e-15 m.
    squared = weights**2
    u, v = normalised[..., 0], normalised[..., 1]
    coefficients = np.concatenate([squared * (u * u + v * v), squared * u, squared * v, squared])  # [4C, N]
    augmented = (coefficients.T @ geom.normal_blocks).reshape(-1, 4, 4)
    normal = augmented[:, :3, :3]
    rhs = -augmented[:, :3, 3]
    solvable = (weights > 0).sum(axis=0) >= 2
    # Keep singular systems out of the batched solve: they are discarded below anyway.
    solvable &= np.isfinite(normal).all(axis=(1, 2)) & np.isfinite(rhs).all(axis=1)
    normal[~solvable] = np.eye(3)
    rhs[~solvable] = 0.0
    try:
        points = np.linalg.solve(normal, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        # Degenerate views (absurd pixels, coincident rays) make a system singular; find them
        # only when it happens, so the common case pays nothing, and leave their points NaN.
        singular = np.linalg.svd(normal, compute_uv=False)
        solvable &= singular[:, -1] > 1e-12 * singular[:, 0]
        normal[~solvable] = np.eye(3)
        rhs[~solvable] = 0.0
        points = np.linalg.solve(normal, rhs[..., None])[..., 0]
    points[~solvable] = np.nan
    return points


def triangulate_camera_sets(
    rig: Rig, pixels: np.ndarray, confidence: np.ndarray, sets: np.ndarray, near: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each camera set's own weighted DLT, in one pass: pixels [C, N..., 2] (undistorted) with
    confidences [C, N...] (0 = unused), ``sets`` [S, C] bool -> points [S, N..., 3] (NaN where
    a set has fewer than 2 views) and valid [S, N...].

    The views are weighted as :func:`triangulate`'s last pass, sqrt(conf) * f / depth, at the
    depths of ``near`` [N..., 3] (a solution from every view: depths that differ by millimetres
    change no weight that matters), so no set needs a pass of its own. Then a view's rows add
    the same [4, 4] block to the normal matrix, whichever set it is in: a set's is a sum of
    per-view coefficients times four fixed matrices per camera, one product for all points."""
    geom = _RigGeometry(rig)
    flat_pixels, weights, observed, out_shape = _prepare(rig, pixels, confidence, 0.0)
    w2 = _depth_weights(geom, near.reshape(-1, 3), weights) ** 2  # [C, N]
    live = np.flatnonzero((w2 > 0).sum(axis=0) >= 2)  # no set of a point seen by fewer has one
    w2 = w2[:, live].T  # [N', C]
    xy = np.moveaxis(np.where(observed[:, live, None], geom.normalise(flat_pixels[:, live]), 0.0), 0, 1)  # [N', C, 2]
    # rows w (x p2 - p0), w (y p2 - p1) of P = [p0; p1; p2]: their outer products' sum is
    # w^2 ((x^2 + y^2) p2 p2' - x (p2 p0' + p0 p2') - y (p2 p1' + p1 p2') + p0 p0' + p1 p1').
    p0, p1, p2 = (geom.Rt[:, i] for i in range(3))  # [C, 4]
    outer = lambda a, b: a[:, :, None] * b[:, None, :]  # noqa: E731
    fixed = np.stack(
        [outer(p2, p2), -(outer(p2, p0) + outer(p0, p2)), -(outer(p2, p1) + outer(p1, p2)), outer(p0, p0) + outer(p1, p1)], axis=1
    )  # [C, 4, 4, 4]
    coefficients = w2[..., None] * np.stack([(xy**2).sum(axis=-1), xy[..., 0], xy[..., 1], np.ones_like(w2)], axis=-1)  # [N', C, 4]
    points = np.full((len(sets), flat_pixels.shape[1], 3), np.nan)
    for s, members in enumerate(np.asarray(sets, bool)):
        augmented = (coefficients[:, members].reshape(len(live), 4 * members.sum()) @ fixed[members].reshape(-1, 16)).reshape(-1, 4, 4)
        solved = _solve_symmetric_3x3(augmented[:, :3, :3], -augmented[:, :3, 3])
        points[s, live] = np.where(((w2[:, members] > 0).sum(axis=1) >= 2)[:, None], solved, np.nan)
    valid = np.all(np.isfinite(points), axis=-1)
    return points.reshape((len(sets),) + out_shape + (3,)), valid.reshape((len(sets),) + out_shape)


def _solve_symmetric_3x3(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """[N, 3] solutions of symmetric [N, 3, 3] systems with right-hand sides [N, 3], by their
    cofactors (many times faster than a batched LU for 3 x 3); NaN where (nearly) singular."""
    a, b, c, d, e, f = (normal[:, i, j] for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    adjugate = np.stack([d * f - e * e, c * e - b * f, b * e - c * d, a * f - c * c, b * c - a * e, a * d - b * b], axis=-1)
    det = a * adjugate[:, 0] + b * adjugate[:, 1] + c * adjugate[:, 2]
    rows = adjugate[:, [[0, 1, 2], [1, 3, 4], [2, 4, 5]]]  # [N, 3, 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        solved = np.einsum("nij,nj->ni", rows, rhs) / det[:, None]
    scale = np.abs(a + d + f) ** 3
    return np.where((np.abs(det) > 1e-12 * scale)[:, None] & np.isfinite(det)[:, None], solved, np.nan)


def _depth_weights(geom: _RigGeometry, points: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Row weights sqrt(w) * f / depth; a view with the point behind it gets weight 0."""
    depth = geom.depths(np.where(np.isfinite(points), points, 0.0))
    scale = np.where(depth > 1e-6, geom.focal[:, None] / np.maximum(depth, 1e-6), 0.0)
    return np.sqrt(base) * scale


def _solve(geom, normalised, base_weights, passes=2):
    # First pass: unit depths (algebraic error); later passes: geometric, in pixels.
    weights = np.sqrt(base_weights) * geom.focal[:, None]
    points = _weighted_solve(geom, normalised, weights)
    for _ in range(passes - 1):
        points = _weighted_solve(geom, normalised, _depth_weights(geom, points, base_weights))
    return points


def _view_errors(geom, points, pixels):
    """[C, N] pixel distance between each observed view and the projection of points [N, 3]."""
    finite = np.all(np.isfinite(points), axis=-1)
    projected = geom.project(np.where(finite[:, None], points, 0.0))
    errors = np.linalg.norm(projected - pixels, axis=-1)
    errors[:, ~finite] = np.nan
    return errors


def _finish(points, used, view_errors, out_shape, threshold_px=None) -> Triangulation:
    valid = np.all(np.isfinite(points), axis=-1) & (used.sum(axis=0) >= 2)
    points = np.where(valid[:, None], points, np.nan)
    views = np.where(valid, used.sum(axis=0), 0)
    counted = used & valid[None] & np.isfinite(view_errors)
    total = np.where(counted, view_errors, 0.0).sum(axis=0)
    count = counted.sum(axis=0)
    reprojection = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    C = used.shape[0]
    return Triangulation(
        points=points.reshape(out_shape + (3,)),
        valid=valid.reshape(out_shape),
        views=views.reshape(out_shape),
        used=used.reshape((C,) + out_shape),
        view_errors=view_errors.reshape((C,) + out_shape),
        reprojection_error=reprojection.reshape(out_shape),
        threshold_px=threshold_px,
    )


def _prepare(rig: Rig, pixels: np.ndarray, confidence: np.ndarray, min_confidence: float):
    pixels = np.asarray(pixels, dtype=np.float64)
    confidence = np.asarray(confidence, dtype=np.float64)
    C = len(rig)
    if pixels.shape[0] != C or pixels.shape[-1] != 2 or confidence.shape != pixels.shape[:-1]:
        raise ValueError(
            f"expected pixels [C={C}, ..., 2] and confidence [C, ...], got {pixels.shape} and {confidence.shape}"
        )
    out_shape = pixels.shape[1:-1]
    flat_pixels = pixels.reshape(C, -1, 2)
    flat_conf = confidence.reshape(C, -1)
    observed = np.all(np.isfinite(flat_pixels), axis=-1) & (flat_conf >= min_confidence) & (flat_conf > 0)
    weights = np.where(observed, flat_conf, 0.0)
    return flat_pixels, weights, observed, out_shape


def triangulate(rig: Rig, pixels: np.ndarray, confidence: np.ndarray, min_confidence: float = 0.1) -> Triangulation:
    """Confidence-weighted DLT of undistorted pixels [C, N..., 2] with confidences [C, N...].

    Observations under ``min_confidence`` are not used. A point needs 2 used views to be valid.
    """
    geom = _RigGeometry(rig)
    flat_pixels, weights, observed, out_shape = _prepare(rig, pixels, confidence, min_confidence)
    normalised = np.where(observed[..., None], geom.normalise(flat_pixels), 0.0)
    points = _solve(geom, normalised, weights)
    depth = geom.depths(np.where(np.isfinite(points), points, 0.0))
    used = observed & (depth > 1e-6)
    return _finish(points, used, _view_errors(geom, points, flat_pixels), out_shape)


def _spread_threshold(errors: np.ndarray, observed: np.ndarray, min_threshold_px: float) -> float:
    """4 x the MAD-based spread of the observed views' residuals, at least min_threshold_px."""
    residuals = errors[observed & np.isfinite(errors)]
    spread = 1.4826 * np.median(residuals) if residuals.size else 0.0
    return max(min_threshold_px, 4.0 * float(spread))


def _anneal(geom, normalised, weights, pixels, points, errors, fallback, scales):
    """IRLS with a Geman-McClure weight at each scale in turn (wide to narrow)."""
    enough_views = (weights > 0).sum(axis=0) >= 2
    for scale in scales:
        gm = (scale**2 / (scale**2 + np.where(np.isfinite(errors), errors, np.inf) ** 2)) ** 2
        robust = weights * gm
        robust = np.where((robust > 1e-12).sum(axis=0) >= 2, robust, weights)  # never below 2 views
        points = _weighted_solve(geom, normalised, _depth_weights(geom, points, robust))
        points = np.where(np.isfinite(points) | ~enough_views[:, None], points, fallback)
        errors = _view_errors(geom, points, pixels)
    return points, errors


def triangulate_robust(
    rig: Rig,
    pixels: np.ndarray,
    confidence: np.ndarray,
    min_confidence: float = 0.1,
    threshold_px: float | None = None,
    min_threshold_px: float = 4.0,
    iterations: int = 4,
) -> Triangulation:
    """Outlier-rejecting weighted DLT; same contract as :func:`triangulate`.

    threshold_px: views reprojecting further than this from the estimate are rejected. None picks
    it from the data, so one setting works for webcams and for 4K: 4 x the robust (MAD) spread
    of the residuals over all points, at least ``min_threshold_px``. The spread is measured
    twice: on the plain solution (inflated, since outliers drag it), then again on the robust
    solution, and the annealing continues down to the second, tighter threshold.
    """
    geom = _RigGeometry(rig)
    flat_pixels, weights, observed, out_shape = _prepare(rig, pixels, confidence, min_confidence)
    normalised = np.where(observed[..., None], geom.normalise(flat_pixels), 0.0)
    plain = _solve(geom, normalised, weights)
    errors = _view_errors(geom, plain, flat_pixels)
    automatic = threshold_px is None
    if automatic:
        threshold_px = _spread_threshold(errors, observed, min_threshold_px)
    # Graduated non-convexity: start wide (nearly least squares), narrow to the threshold.
    scales = np.geomspace(16.0 * threshold_px, threshold_px, iterations)
    points, errors = _anneal(geom, normalised, weights, flat_pixels, plain, errors, plain, scales)
    if automatic:
        tighter = _spread_threshold(errors, observed, min_threshold_px)
        if tighter < threshold_px:
            threshold_px = tighter
            points, errors = _anneal(geom, normalised, weights, flat_pixels, points, errors, plain, (2.0 * tighter, tighter))
    inliers = observed & (np.where(np.isfinite(errors), errors, np.inf) <= threshold_px)
    final = _solve(geom, normalised, np.where(inliers, weights, 0.0))
    errors = _view_errors(geom, final, flat_pixels)
    depth = geom.depths(np.where(np.isfinite(final), final, 0.0))
    used = inliers & (depth > 1e-6)
    return _finish(final, used, errors, out_shape, float(threshold_px))
