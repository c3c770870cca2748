"""Batch smoothing: Levenberg-Marquardt over a whole sequence, in overlapping windows.

Each window is an independent factor graph (projection + temporal + skeleton factors) solved
from weighted-DLT initial values; consecutive windows share ``batch_overlap`` frames, blended
with linear weights, so memory stays bounded by the window however long the recording is.
Windows can be solved in worker processes (GTSAM holds the GIL while it solves). With a
heavy-tailed ``temporal_kernel`` each window's temporal factors are reweighted from its solution
and it is solved again (temporal_kernel.py). Levenberg-Marquardt linearises the projections and
the skeleton's distance factors in bulk and takes the temporal factors, which are linear, as
constant rows (bulk_lm.py); GNC, which reweights factors itself, runs GTSAM's optimiser on the
whole graph.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np
from scipy import sparse

from . import bulk_lm, posterior
from .camera import Rig
from .config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, EstimatorConfig
from .factors import KERNEL_DEFAULTS, FactorBuilder, joint_key
from .initialisation import initial_values
from .prepare import PreparedRecording
from .skeleton import BONES, NUM_JOINTS, PALM_PAIRS
from .temporal_kernel import REWEIGHT_ROUNDS, temporal_residuals, temporal_weights
from .types import COVARIANCE_LAGS

# Levenberg-Marquardt's damping never goes below this (GTSAM's default starts at 1e-5 and divides
# by 10 per accepted step). Damping adds lambda to each variable's curvature: a joint without a
# triangulation has at least 1/fallback_prior_sigma^2 >= 11 m^-2, a triangulated one ~1e6 from
# its projections, so damping under 1 leaves the steps as they are, and a rejected step used to
# climb through 6-10 solves that all gave the same trial cost (simulated L2) before reaching a
# damping that mattered.
MIN_LM_LAMBDA = 1.0
# Levenberg-Marquardt stops when an iteration lowers the cost by less than this (or by less than
# the config's relative_error_tol).
ABSOLUTE_ERROR_TOL = 1e-9
# Fewer projections than this (all windows together) are solved in this process even when
# ``workers`` > 1: starting the pool and sending the problems across costs more than it saves
# (measured: 60 frames x 4 cameras x 2 hands, 10,080 observations in 2 windows, took 2.2-3.0 s
# on 2 workers against 1.8-2.3 s in one process; 300 x 12 x 2, about 140,000, took 0.66x in docs/benchmarks.md's
# estimation core).
MIN_PARALLEL_OBSERVATIONS = 20_000


@dataclass(eq=False)
class Uncertainty:
    """What batch says of its joints' error, beside the joints (of a window, or of the recording
    blended from its windows; NaN where a hand is absent): each joint's covariance [W, H, 21, 3,
    3] and its cross-covariances with itself l frames before [W, H, 21, L, 3, 3], l in
    posterior.KIND_LAGS of the kind (1, 2 for the posterior; 1 to 4 for "sampling" and
    "debiased") (m^2; Poses.covariance and lag_covariance), of the config's covariance_kind;
    for the kind "debiased", the estimated smoothing bias [W, H, 21, 3] (m; Poses.smoothing_bias), else None."""

    covariance: np.ndarray
    lag_covariance: np.ndarray
    smoothing_bias: np.ndarray | None = None

    @classmethod
    def absent(cls, W: int, H: int, kind: str) -> "Uncertainty":
        """Every entry NaN: a window without a joint to solve."""
        bias = np.full((W, H, NUM_JOINTS, 3), np.nan) if kind == "debiased" else None
        lags = len(posterior.KIND_LAGS[kind])
        return cls(np.full((W, H, NUM_JOINTS, 3, 3), np.nan), np.full((W, H, NUM_JOINTS, lags, 3, 3), np.nan), bias)


@dataclass(eq=False)
class WindowProblem:
    """Everything one window's solve needs (picklable, for worker processes)."""

    rig: Rig
    config: EstimatorConfig
    pixels: np.ndarray  # [W, C, H, 21, 2] undistorted
    confidence: np.ndarray  # [W, C, H, 21]
    times: np.ndarray  # [W]
    init: np.ndarray  # [W, H, 21, 3]
    filled: np.ndarray  # [W, H, 21]
    present: np.ndarray  # [W, H]
    links: np.ndarray  # [W, H] local indices, -1 = none
    bones: np.ndarray  # [H, 20]
    palms: np.ndarray  # [H, 6]
    sigma_px: float
    motion_sigmas: np.ndarray  # [H] the motion prior's sigma per hand
    bone_sigmas: np.ndarray  # [H, 20] the bone-length factors' sigmas
    palm_sigmas: np.ndarray  # [H, 6] the palm factors' sigmas


def build_graph(
    problem: WindowProblem, temporal_weights: np.ndarray | None = None, *, projections: bool = True, temporal: bool = True,
    ranges: bool = True,
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, list[int]]:
    """The window's factor graph, its initial values and the indices of its non-projection
    factors (the known inliers for GNC). temporal_weights [W, H, 21]: each temporal factor's
    precision's factor, by its last frame (a heavy-tailed kernel's; None: 1). projections:
    False leaves the projection factors out (:func:`bulk_projections` stands for them);
    temporal: False leaves the temporal factors out (:func:`temporal_factors` stands for them);
    ranges: False leaves the bone and palm factors out (:func:`skeleton_ranges` stands for them)."""
    cfg = problem.config
    W, H = problem.present.shape
    builder = FactorBuilder(problem.rig, cfg, H, problem.sigma_px)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    known_inliers: list[int] = []

    def mark_inliers(start: int) -> None:
        known_inliers.extend(range(start, graph.size()))

    # Zeros for every variable: the linearisation point of the linear constant-velocity factors.
    origin = gtsam.Values() if cfg.motion_model == "constant_velocity" and temporal else None
    zero = np.zeros(3)
    for t in range(W):
        hands = problem.present[t]
        if not np.any(hands):
            continue
        for h in np.flatnonzero(hands).tolist():  # Python ints: GTSAM converts numpy ones to keys slowly
            for j in range(NUM_JOINTS):
                key = builder.key(t, h, j)
                values.insert(key, problem.init[t, h, j])
                if origin is not None:
                    origin.insert(key, zero)
        if projections:
            builder.add_projections(graph, t, problem.pixels[t], problem.confidence[t], hands)
        start = graph.size()
        for h in np.flatnonzero(hands).tolist():
            if ranges:
                builder.add_skeleton(graph, t, h, problem.bones[h], problem.palms[h], problem.bone_sigmas[h], problem.palm_sigmas[h])
            elif cfg.joint_limits:
                builder.add_joint_limits(graph, t, h)
            for j in np.flatnonzero(problem.filled[t, h]).tolist():
                builder.add_fallback_prior(graph, t, h, j, problem.init[t, h, j])
            prev = int(problem.links[t, h])
            if prev < 0 or not temporal:
                continue
            dt = problem.times[t] - problem.times[prev]
            sigma = problem.motion_sigmas[h] if temporal_weights is None else problem.motion_sigmas[h] / np.sqrt(temporal_weights[t, h])
            if cfg.motion_model == "constant_position":
                builder.add_constant_position(graph, prev, t, h, dt, sigma)
            elif cfg.motion_model == "constant_velocity":
                prev2 = int(problem.links[prev, h])
                if prev2 >= 0:
                    dt0 = problem.times[prev] - problem.times[prev2]
                    builder.add_constant_velocity(graph, (prev2, prev, t), h, (dt0, dt), sigma, origin)
        mark_inliers(start)
    return graph, values, known_inliers


def bulk_projections(problem: WindowProblem) -> bulk_lm.BulkProjections:
    """The window's projection factors as arrays, for its variables in key order (present
    (frame, hand) pairs row-major, then joints): exactly the factors build_graph adds."""
    H = problem.present.shape[1]
    ts, hs = np.nonzero(problem.present)
    C = problem.confidence.shape[1]
    pixels = problem.pixels[ts, :, hs].transpose(1, 0, 2, 3).reshape(C, -1, 2)  # [C, N, 2]
    confidence = problem.confidence[ts, :, hs].transpose(1, 0, 2).reshape(C, -1)  # [C, N]
    builder = FactorBuilder(problem.rig, problem.config, H, problem.sigma_px)
    return bulk_lm.BulkProjections(builder, pixels, confidence, window_keys(problem))


def window_keys(problem: WindowProblem) -> list[int]:
    """The window's variables' keys in key order: present (frame, hand) pairs row-major, then
    joints (ascending)."""
    H = problem.present.shape[1]
    ts, hs = np.nonzero(problem.present)
    return (((ts * H + hs) * NUM_JOINTS)[:, None] + np.arange(NUM_JOINTS)).ravel().tolist()


def temporal_factors(problem: WindowProblem, temporal_weights: np.ndarray | None = None) -> bulk_lm.LinearFactors:
    """The window's temporal factors, exactly those :func:`build_graph` adds (the same
    coefficients and sigmas), as whitened linear rows over its variables in key order (as
    :func:`bulk_projections`'): per factor 3 rows, sum_i a_i x_i / sigma over its frames' joint.
    temporal_weights: as build_graph's."""
    cfg = problem.config
    W, H = problem.present.shape
    index = np.full((W, H), -1)
    index[problem.present] = np.arange(np.count_nonzero(problem.present))  # (frame, hand) -> its variables' rank
    n = 3 * NUM_JOINTS * np.count_nonzero(problem.present)
    if cfg.motion_model not in ("constant_velocity", "constant_position"):
        return bulk_lm.LinearFactors(sparse.csr_matrix((0, n)), 0)
    ts, hs = np.nonzero(problem.present & (problem.links >= 0))
    prev = problem.links[ts, hs]
    if cfg.motion_model == "constant_velocity":
        keep = problem.links[prev, hs] >= 0
        ts, hs, prev = ts[keep], hs[keep], prev[keep]
        prev2 = problem.links[prev, hs]
    sigma = problem.motion_sigmas[hs][:, None]  # [K, 1] or, reweighted, per joint [K, 21]
    if temporal_weights is not None:
        sigma = sigma / np.sqrt(temporal_weights[ts, hs])
    dt = problem.times[ts] - problem.times[prev]
    if cfg.motion_model == "constant_velocity":
        dt0 = problem.times[prev] - problem.times[prev2]
        frames = (prev2, prev, ts)
        coefficients = (1.0 / dt0, -(1.0 / dt0 + 1.0 / dt), 1.0 / dt)
        sigma = sigma * ((dt0 + dt) / 2.0)[:, None]
    else:  # x1 - x0, BetweenFactorPoint3's error
        frames, coefficients = (prev, ts), (-np.ones_like(dt), np.ones_like(dt))
        sigma = sigma * dt[:, None]
    inverse = np.broadcast_to(1.0 / sigma, (len(ts), NUM_JOINTS))  # GTSAM whitens by 1 / sigma
    factor_rows = 3 * np.arange(len(ts) * NUM_JOINTS).reshape(-1, NUM_JOINTS, 1) + np.arange(3)  # [K, 21, 3]
    rows, cols, data = [], [], []
    for frame, coefficient in zip(frames, coefficients):
        variables = index[frame, hs][:, None] * NUM_JOINTS + np.arange(NUM_JOINTS)  # [K, 21]
        rows.append(factor_rows.ravel())
        cols.append((3 * variables[..., None] + np.arange(3)).ravel())
        data.append(np.broadcast_to((coefficient[:, None] * inverse)[..., None], factor_rows.shape).ravel())
    A = sparse.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * len(ts) * NUM_JOINTS, n))
    return bulk_lm.LinearFactors(A, len(ts) * NUM_JOINTS)


def skeleton_ranges(problem: WindowProblem) -> bulk_lm.RangeFactors:
    """The window's bone and palm factors, exactly those :func:`build_graph` adds
    (FactorBuilder.add_skeleton's), over its variables in key order (as :func:`bulk_projections`')."""
    cfg = problem.config
    present = np.count_nonzero(problem.present)
    ranks = np.arange(present)[:, None] * NUM_JOINTS  # each present (frame, hand)'s first variable
    hands = np.nonzero(problem.present)[1]
    bone_sigma = DEFAULT_BONE_SIGMA if cfg.bone_sigma is None else cfg.bone_sigma  # where no sigmas are learnt
    palm_sigma = DEFAULT_PALM_SIGMA if cfg.palm_sigma is None else cfg.palm_sigma
    first, second, lengths, sigmas = [], [], [], []
    for on, pairs, hand_lengths, hand_sigmas, default in (
        (bone_sigma > 0, BONES, problem.bones, problem.bone_sigmas, bone_sigma),
        (cfg.shape_prior, PALM_PAIRS, problem.palms, problem.palm_sigmas, palm_sigma),
    ):
        if not on:
            continue
        if hand_sigmas is None:
            hand_sigmas = np.full(hand_lengths.shape, default)
        first.append((ranks + pairs[:, 0]).ravel())
        second.append((ranks + pairs[:, 1]).ravel())
        lengths.append(hand_lengths[hands].ravel())
        sigmas.append(hand_sigmas[hands].ravel())
    if not first:
        return bulk_lm.RangeFactors(*(np.zeros(0, dtype=int),) * 2, np.zeros(0), np.ones(0))
    return bulk_lm.RangeFactors(*(np.concatenate(parts) for parts in (first, second, lengths, sigmas)))


def solve_window(problem: WindowProblem) -> tuple[np.ndarray, Uncertainty | None, dict]:
    """-> optimised joints [W, H, 21, 3] (NaN where absent), their :class:`Uncertainty`
    (:func:`window_posterior`; None unless the config's compute_covariance), figures."""
    cfg = problem.config
    started = time.perf_counter()
    bulk = cfg.robust_kernel != "gnc"
    # In bulk only the fallback priors and the joint limits are GTSAM factors.
    graph, values, known_inliers = build_graph(problem, projections=not bulk, temporal=not bulk, ranges=not bulk)
    projections = bulk_projections(problem) if bulk else None
    temporal = temporal_factors(problem) if bulk else None
    ranges = skeleton_ranges(problem) if bulk else None
    built = time.perf_counter()
    W, H = problem.present.shape
    out = np.full((W, H, NUM_JOINTS, 3), np.nan)
    factors = graph.size() + (projections.count() + temporal.count() + ranges.count() if bulk else 0)
    figures = {"factors": factors, "variables": values.size(), "build_s": built - started}
    if values.size() == 0:
        figures["solve_s"] = 0.0
        return out, Uncertainty.absent(W, H, cfg.covariance_kind) if cfg.compute_covariance else None, figures
    result, figures["iterations"] = _optimise(graph, values, known_inliers, projections, temporal, ranges, cfg)
    # Every value is a joint, in key order: present (frame, hand) pairs row-major, then joints.
    out[problem.present] = gtsam.utilities.extractPoint3(result).reshape(-1, NUM_JOINTS, 3)
    weights = None
    if cfg.temporal_kernel != "gaussian" and cfg.motion_model != "none":
        for _ in range(REWEIGHT_ROUNDS):
            residuals = temporal_residuals(out, problem.times, problem.links, cfg.motion_model, problem.motion_sigmas)
            weights = temporal_weights(cfg.temporal_kernel, residuals)
            if bulk:  # only the temporal factors change
                temporal = temporal_factors(problem, weights)
            else:
                graph, _, known_inliers = build_graph(problem, weights)
            result, iterations = _optimise(graph, result, known_inliers, projections, temporal, ranges, cfg)
            out[problem.present] = gtsam.utilities.extractPoint3(result).reshape(-1, NUM_JOINTS, 3)
            if figures["iterations"] is not None:
                figures["iterations"] += iterations
    uncertainty = window_posterior(problem, result, weights) if cfg.compute_covariance else None
    figures["solve_s"] = time.perf_counter() - built
    return out, uncertainty, figures


def window_system(
    problem: WindowProblem, solution: gtsam.Values, temporal_weights: np.ndarray | None = None,
    max_band_entries: int = bulk_lm.MAX_BAND_ENTRIES,
) -> bulk_lm.BandedSystem:
    """The window's whole undamped Gauss-Newton system at ``solution``, loaded (its band None
    where it would pass ``max_band_entries``): the projection, temporal and range factors in
    numpy, as bulk_lm.optimise, or for GNC every factor linearised by GTSAM (G zero).
    temporal_weights: as :func:`window_posterior`'s."""
    H = problem.present.shape[1]
    points = gtsam.utilities.extractPoint3(solution).reshape(-1, 3)
    if problem.config.robust_kernel != "gnc":  # the projection, temporal and range factors in numpy, as bulk_lm.optimise
        rest, _, _ = build_graph(problem, projections=False, temporal=False, ranges=False)
        projections = bulk_projections(problem)
        G, g, _ = projections.normal_equations(points, projections.errors(points))
        system = bulk_lm.BandedSystem(
            projections.keys, H, max_band_entries, temporal_factors(problem, temporal_weights), skeleton_ranges(problem)
        )
        system.linearise(rest.linearize(solution), G, g, points)
    else:  # GNC's graph is GTSAM's whole: all of it linearised by GTSAM
        graph, _, _ = build_graph(problem, temporal_weights)
        n = len(points)
        system = bulk_lm.BandedSystem(window_keys(problem), H, max_band_entries)
        system.linearise(graph.linearize(solution), np.zeros((n, 3, 3)), np.zeros((n, 3)))
    return system


def window_posterior(
    problem: WindowProblem, solution: gtsam.Values, temporal_weights: np.ndarray | None = None,
    max_band_entries: int = bulk_lm.MAX_BAND_ENTRIES,
) -> Uncertainty:
    """The covariances of the window's ``solution`` (every present joint), of the config's
    covariance_kind: the posterior, the inverse of the whole graph's Gauss-Newton system at it,
    what gtsam.Marginals of the graph computes, read off its banded Cholesky factor
    (posterior.py); the sampling covariance, that inverse about the projections' share; or,
    "debiased", the smoothing bias and the debiased estimate's sampling covariance.
    temporal_weights: the temporal factors' reweighting the solution was solved with
    (build_graph's).

    -> each joint's marginal covariance [W, H, 21, 3, 3] and its cross-covariance with itself
    l frames before [W, H, 21, L, 3, 3], l in posterior.KIND_LAGS of the kind
    (posterior.window_covariances; NaN where absent), and the bias [W, H, 21, 3]
    (posterior.smoothing_bias) for "debiased". A system whose band
    would pass ``max_band_entries`` (none today) goes to gtsam.Marginals instead: per joint
    marginalCovariance, and jointMarginalCovariance with its earlier frames."""
    system = window_system(problem, solution, temporal_weights, max_band_entries)
    kind = problem.config.covariance_kind
    if system.band is not None:
        covariance, lag_covariance = posterior.window_covariances(system, problem.present, kind)
        bias = None
        if kind == "debiased":
            W, H = problem.present.shape
            bias = np.full((W, H, NUM_JOINTS, 3), np.nan)
            bias[problem.present] = posterior.smoothing_bias(system).reshape(-1, NUM_JOINTS, 3)
        return Uncertainty(covariance, lag_covariance, bias)
    if kind != "posterior":  # GTSAM's Marginals give the posterior alone
        raise ValueError(f"covariance_kind {kind!r} needs a banded window system, and this one's band passes {max_band_entries} entries")
    if problem.config.robust_kernel != "gnc":
        with_temporal, _, _ = build_graph(problem, temporal_weights, projections=False)
        linear = bulk_lm.linear_system(with_temporal, solution, bulk_projections(problem))
    else:
        linear = build_graph(problem, temporal_weights)[0].linearize(solution)
    return Uncertainty(*_gtsam_posterior(gtsam.Marginals(linear, solution), problem.present))


def _gtsam_posterior(marginals: gtsam.Marginals, present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`window_posterior`'s covariances from GTSAM's ``marginals`` of the window's system."""
    W, H = present.shape
    covariance = np.full((W, H, NUM_JOINTS, 3, 3), np.nan)
    lagged = np.full((W, H, NUM_JOINTS, len(COVARIANCE_LAGS), 3, 3), np.nan)
    for t, h in zip(*np.nonzero(present)):
        earlier = [(index, t - lag) for index, lag in enumerate(COVARIANCE_LAGS) if t >= lag and present[t - lag, h]]
        for j in range(NUM_JOINTS):
            key = joint_key(t, h, j, H)
            covariance[t, h, j] = marginals.marginalCovariance(key)
            if earlier:
                joint = marginals.jointMarginalCovariance([key] + [joint_key(s, h, j, H) for _, s in earlier])
                for index, s in earlier:
                    lagged[t, h, j, index] = joint.at(key, joint_key(s, h, j, H))
    return covariance, lagged


def lm_params(cfg: EstimatorConfig) -> gtsam.LevenbergMarquardtParams:
    """GTSAM's Levenberg-Marquardt parameters for the batch (the bulk loop mirrors them)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(cfg.relative_error_tol)
    params.setAbsoluteErrorTol(ABSOLUTE_ERROR_TOL)
    params.setlambdaInitial(MIN_LM_LAMBDA)
    params.setlambdaLowerBound(MIN_LM_LAMBDA)
    return params


def _optimise(
    graph, values, known_inliers: list[int], projections: bulk_lm.BulkProjections | None, temporal: bulk_lm.LinearFactors | None,
    ranges: bulk_lm.RangeFactors | None, cfg: EstimatorConfig,
) -> tuple[gtsam.Values, int | None]:
    """Levenberg-Marquardt in bulk, where ``projections``, ``temporal`` and ``ranges`` stand for
    the projection, temporal and skeleton factors left out of ``graph``; else (GNC, which reweights the
    projection factors itself) GNC over GTSAM's Levenberg-Marquardt on the whole graph. From
    ``values``: the solution and its iterations (None under GNC)."""
    if projections is not None:
        settings = bulk_lm.LMSettings(cfg.max_iterations, cfg.relative_error_tol, ABSOLUTE_ERROR_TOL, MIN_LM_LAMBDA, MIN_LM_LAMBDA)
        return bulk_lm.optimise(graph, values, projections, settings, temporal, ranges)
    gnc_params = gtsam.GncLMParams(lm_params(cfg))
    gnc_params.setLossType(gtsam.GncLossType.TLS)
    gnc_params.setKnownInliers(known_inliers)
    gnc_params.setAllowNonNoiseModelFactors(True)  # the linear constant-velocity factors
    optimizer = gtsam.GncLMOptimizer(graph, values, gnc_params)
    threshold = cfg.robust_threshold if cfg.robust_threshold is not None else KERNEL_DEFAULTS["gnc"]
    optimizer.setInlierCostThresholds(0.5 * threshold**2)
    return optimizer.optimize(), None


def window_bounds(n_frames: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """[(start, stop)] covering 0..n_frames with ``overlap`` frames shared by neighbours."""
    if n_frames <= window:
        return [(0, n_frames)]
    step = window - overlap
    starts = list(range(0, n_frames - overlap, step))
    bounds = [(s, min(s + window, n_frames)) for s in starts]
    # Fold a short last window into its predecessor so no window is tiny.
    if len(bounds) > 1 and bounds[-1][1] - bounds[-1][0] < window // 2:
        bounds[-2] = (bounds[-2][0], n_frames)
        bounds.pop()
    return bounds


def blend_weights(bounds: list[tuple[int, int]]) -> list[np.ndarray]:
    """Per window [len] weights: linear ramps across each shared stretch, summing to 1."""
    weights = [np.ones(stop - start) for start, stop in bounds]
    for i in range(len(bounds) - 1):
        start_next, stop_here = bounds[i + 1][0], bounds[i][1]
        shared = stop_here - start_next
        if shared <= 0:
            continue
        ramp = (np.arange(shared) + 1.0) / (shared + 1.0)
        weights[i][-shared:] *= 1.0 - ramp
        weights[i + 1][:shared] *= ramp
    return weights


class BatchSmoother:
    """Smooths a whole recording with the factor graph: :meth:`solve` takes the recording's
    prepared observations and estimates (:func:`prepare.prepare_recording`) and returns the
    solved joints."""

    def __init__(self, rig: Rig, config: EstimatorConfig | None = None):
        self.rig = rig
        self.config = config or EstimatorConfig()

    def solve(
        self, prepared: PreparedRecording, progress: Callable[[int], None] | None = None
    ) -> tuple[np.ndarray, Uncertainty | None, dict]:
        """-> joints [T, H, 21, 3] (NaN where no hand is present), their :class:`Uncertainty`
        (None unless compute_covariance) and the solver's figures.

        Windows' estimates, covariances and biases are blended across their shared frames with
        the same linear weights. A lag entry (t, t - l) is blended from the windows that hold both rows:
        at a seam the next window's first l rows have none (their frame t - l is before it),
        so the entry there is the earlier window's alone.

        progress, if given, is called with the number of frames newly finished after each window.
        """
        cfg = self.config
        started = time.perf_counter()
        tri, present, links = prepared.triangulation, prepared.present, prepared.links
        init, filled = initial_values(
            tri.points, tri.valid, present, links, prepared.observations.detections.hands, prepared.bone_lengths
        )
        T, H = present.shape
        bounds = window_bounds(T, cfg.batch_window, cfg.batch_overlap)
        problems = [self._window(prepared, init, filled, a, b) for a, b in bounds]
        initialised = time.perf_counter()

        joints = np.zeros((T, H, NUM_JOINTS, 3))
        weight_sum = np.zeros((T, H, NUM_JOINTS, 1))
        blended = None
        if cfg.compute_covariance:
            lags = len(posterior.KIND_LAGS[cfg.covariance_kind])
            blended = Uncertainty(np.zeros((T, H, NUM_JOINTS, 3, 3)), np.zeros((T, H, NUM_JOINTS, lags, 3, 3)))
            if cfg.covariance_kind == "debiased":
                blended.smoothing_bias = np.zeros((T, H, NUM_JOINTS, 3))
            lag_weight_sum = np.zeros((T, H, NUM_JOINTS, lags, 1, 1))
        figures = []
        solved = self._solve_all(problems, bounds, progress)
        for (a, b), weights, (solution, uncertainty, info) in zip(bounds, blend_weights(bounds), solved):
            w = np.where(np.isfinite(solution), weights[:, None, None, None], 0.0)[..., :1]
            joints[a:b] += np.nan_to_num(solution) * w
            weight_sum[a:b] += w
            if blended is not None:
                blended.covariance[a:b] += np.nan_to_num(uncertainty.covariance) * w[..., None]
                lag = uncertainty.lag_covariance
                lag_w = np.where(np.isfinite(lag[..., :1, :1]), weights[:, None, None, None, None, None], 0.0)
                blended.lag_covariance[a:b] += np.nan_to_num(lag) * lag_w
                lag_weight_sum[a:b] += lag_w
                if blended.smoothing_bias is not None:
                    blended.smoothing_bias[a:b] += np.nan_to_num(uncertainty.smoothing_bias) * w
            figures.append(info)
        with np.errstate(invalid="ignore", divide="ignore"):
            joints = np.where(weight_sum > 0, joints / weight_sum, np.nan)
            if blended is not None:
                blended.covariance = np.where(weight_sum[..., None] > 0, blended.covariance / weight_sum[..., None], np.nan)
                blended.lag_covariance = np.where(lag_weight_sum > 0, blended.lag_covariance / lag_weight_sum, np.nan)
                if blended.smoothing_bias is not None:
                    blended.smoothing_bias = np.where(weight_sum > 0, blended.smoothing_bias / weight_sum, np.nan)
        return joints, blended, {
            "windows": len(bounds),
            "factors": sum(f["factors"] for f in figures),
            "iterations": [f.get("iterations") for f in figures],
            # Building the problem: the initial values, then each window's graph.
            "build_s": initialised - started + sum(f["build_s"] for f in figures),
            "solve_s": sum(f["solve_s"] for f in figures),
        }

    def _window(self, prepared: PreparedRecording, init, filled, a, b) -> WindowProblem:
        links = prepared.links
        local_links = links[a:b] - a
        local_links[(links[a:b] < a)] = -1  # a link to a frame before the window is cut
        return WindowProblem(
            self.rig, self.config, prepared.observations.pixels[a:b], prepared.gated_confidence[a:b],
            prepared.observations.detections.times[a:b], init[a:b], filled[a:b], prepared.present[a:b], local_links,
            prepared.bone_lengths, prepared.palm_distances, prepared.sigma_px, prepared.motion_sigmas,
            prepared.bone_sigmas, prepared.palm_sigmas,
        )  # fmt: skip

    def _solve_all(self, problems, bounds, progress):
        observations = sum(int(np.count_nonzero(problem.confidence)) for problem in problems)
        if self.config.workers > 1 and len(problems) > 1 and observations >= MIN_PARALLEL_OBSERVATIONS:
            with ProcessPoolExecutor(max_workers=self.config.workers) as pool:
                results = pool.map(solve_window, problems)
                for finished, result in zip(self._new_frames(bounds), results):
                    if progress:
                        progress(finished)
                    yield result
        else:
            for finished, problem in zip(self._new_frames(bounds), problems):
                result = solve_window(problem)
                if progress:
                    progress(finished)
                yield result

    @staticmethod
    def _new_frames(bounds):
        """Frames each window adds beyond its predecessors (the progress increments)."""
        done = 0
        for _, stop in bounds:
            yield stop - done
            done = stop
