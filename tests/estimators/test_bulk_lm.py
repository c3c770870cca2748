"""Batch's bulk Levenberg-Marquardt (bulk_lm.py) is GTSAM's on the whole graph: the projections
linearised in numpy are GTSAM's linearisation, their cost GTSAM's error, and the loop reaches
GTSAM's optimum, iterations and covariances."""

import dataclasses

import gtsam
import numpy as np
import pytest

from handgraph.estimators import bulk_lm
from handgraph.estimators.batch import BatchSmoother, build_graph, bulk_projections, lm_params, skeleton_ranges, solve_window, temporal_factors
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.factors import FactorBuilder, joint_key
from handgraph.estimators.initialisation import initial_values
from handgraph.estimators.prepare import prepare_recording
from handgraph.estimators.simulation import hand_motion, observe, ring_rig
from handgraph.estimators.skeleton import NUM_JOINTS

KERNELS = ["huber", "cauchy", "tukey", "geman_mcclure", "none"]


def _two_hands_seen_badly(kernel: str):
    """Two hands' joints in 6 views, linearised off the truth: gross errors past every kernel's
    threshold, a joint no view sees, one seen by two, one behind every camera. -> the bulk
    projections, the same factors in a GTSAM graph, and the point as Values."""
    rig = ring_rig(6)
    rng = np.random.default_rng(11)
    truth = hand_motion(2, seed=11)[:, 0].reshape(-1, 3)  # two poses as two hands [42, 3]
    point = truth + rng.normal(0.0, 0.002, truth.shape)
    point[30] = (0.0, 0.0, 50.0)  # far above the ring, behind every camera (they look down at the site)
    pixels = rig.project_undistorted(truth) + rng.normal(0.0, 3.0, (len(rig), 2 * NUM_JOINTS, 2))
    pixels[0, :5] += 40.0  # gross errors
    confidence = rng.uniform(0.3, 1.0, (len(rig), 2 * NUM_JOINTS))
    confidence[:, 7] = 0.0  # never seen
    confidence[2:, 8] = 0.0  # seen by two views
    builder = FactorBuilder(rig, EstimatorConfig(robust_kernel=kernel), n_hands=2, sigma_px=2.0)
    keys = list(range(2 * NUM_JOINTS))  # frame 0, hands 0 and 1: joint_key order
    projections = bulk_lm.BulkProjections(builder, pixels, confidence, keys)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    builder.add_projections(graph, 0, pixels.reshape(len(rig), 2, NUM_JOINTS, 2), confidence.reshape(len(rig), 2, NUM_JOINTS), np.ones(2, dtype=bool))
    for key in keys:
        values.insert(key, point[key])
    return projections, graph, values, point


@pytest.mark.parametrize("kernel", KERNELS)
def test_bulk_linearisation_is_gtsams(kernel):
    """The per-joint normal equations are the projection factors' Gauss-Newton system as GTSAM
    linearises them (kernel weights included): information matrix and gradient to 1e-9
    relative (the constant, where a point is behind a camera, need not agree: it moves no step);
    their cost is GTSAM's graph.error, the point behind the cameras included."""
    projections, graph, values, point = _two_hands_seen_badly(kernel)
    errors = projections.errors(point)
    G, g, f = projections.normal_equations(point, errors)
    assert not G[7].any() and not g[7].any()  # no view sees joint 7: GTSAM's graph has no variable for it
    linear, ordering = gtsam.GaussianFactorGraph(), gtsam.Ordering()
    for key, factor in zip(projections.keys, projections.factors(G, g, f)):
        if key != 7:
            linear.push_back(factor)
            ordering.push_back(key)
    expected = graph.linearize(values).augmentedHessian(ordering)
    actual = linear.augmentedHessian(ordering)
    np.testing.assert_allclose(actual[:-1], expected[:-1], rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    assert np.abs(expected[:-1, -1]).max() > 0  # a gradient to compare
    assert len(errors.behind) > 0  # the point behind the cameras is costed, not dropped
    assert projections.cost(errors) == pytest.approx(graph.error(values), rel=1e-12)


def _one_window(config: EstimatorConfig, frames: int = 30, seed: int = 4):
    """A hard little recording's one window: 4 cameras, 3 px noise, 10% outliers, 10% dropouts."""
    rig = ring_rig(4)
    detections = observe(rig, hand_motion(frames, seed=seed), seed=seed, noise_px=3.0, outlier_fraction=0.1, dropout=0.1)
    prepared = prepare_recording(rig, detections, config)
    tri = prepared.triangulation
    init, filled = initial_values(tri.points, tri.valid, prepared.present, prepared.links, detections.hands, prepared.bone_lengths)
    return BatchSmoother(rig, config)._window(prepared, init, filled, 0, frames)


@pytest.mark.parametrize(
    "changes",
    [
        {"robust_kernel": "huber"},
        {"robust_kernel": "cauchy"},
        {"motion_model": "constant_position"},  # other band structures
        {"motion_model": "none"},
        {"motion_model": "none", "bone_sigma": 0.0, "shape_prior": False},  # most joints in no other factor
        {"joint_limits": True},  # CustomFactors among the factors GTSAM linearises
    ],
)
def test_bulk_levenberg_marquardt_reaches_gtsams_optimum(changes):
    """On the whole window graph (projection factors included) GTSAM's LM and the bulk loop on
    the rest plus the bulk projections reach the same solution (to a nanometre), in as many
    iterations, after moving the joints by millimetres; and the covariances from the bulk
    linear system are the nonlinear graph's Marginals' to 1e-9 relative."""
    config = EstimatorConfig(compute_covariance=True, **changes)
    problem = _one_window(config)
    graph, values, _ = build_graph(problem)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params(config))
    optimum = optimizer.optimize()
    expected = gtsam.utilities.extractPoint3(optimum)

    joints, uncertainty, figures = solve_window(problem)
    covariance = uncertainty.covariance
    actual = joints[problem.present].reshape(-1, 3)
    assert figures["iterations"] == optimizer.iterations() > 1
    assert figures["factors"] == graph.size()
    assert np.abs(actual - expected).max() < 1e-9
    assert np.abs(expected - gtsam.utilities.extractPoint3(values)).max() > 1e-3

    marginals = gtsam.Marginals(graph, optimum)
    H = problem.present.shape[1]
    for t, h in list(zip(*np.nonzero(problem.present)))[::7]:
        for j in (0, 8, 20):
            want = marginals.marginalCovariance(joint_key(t, h, j, H))
            np.testing.assert_allclose(covariance[t, h, j], want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


def test_bulk_levenberg_marquardt_takes_gtsams_rejected_steps():
    """Started 30 cm off with a tiny damping under Tukey's kernel, GTSAM's LM rejects steps and
    raises lambda; the bulk loop follows it to the same solution and iteration count."""
    config = EstimatorConfig(robust_kernel="tukey")
    problem = _one_window(config, frames=12, seed=9)
    rng = np.random.default_rng(9)
    problem = dataclasses.replace(problem, init=problem.init + rng.normal(0.0, 0.3, problem.init.shape))
    graph, values, _ = build_graph(problem)
    params = lm_params(config)
    params.setlambdaInitial(1e-6)
    params.setlambdaLowerBound(1e-6)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    optimum = optimizer.optimize()
    rest, values, _ = build_graph(problem, projections=False)
    settings = bulk_lm.LMSettings(config.max_iterations, config.relative_error_tol, 1e-9, 1e-6, 1e-6)
    solution, iterations = bulk_lm.optimise(rest, values, bulk_projections(problem), settings)
    assert optimizer.lambda_() > 1e-6  # lambda was raised: steps were rejected
    assert iterations == optimizer.iterations()
    assert np.abs(gtsam.utilities.extractPoint3(solution) - gtsam.utilities.extractPoint3(optimum)).max() < 1e-9


def test_a_band_too_wide_to_store_is_solved_sparse_to_the_same_step():
    """Above its storage cap the system is solved by sparse LU: the same damped step as the
    banded Cholesky's, to rounding."""
    config = EstimatorConfig()
    problem = _one_window(config)
    rest, values, _ = build_graph(problem, projections=False)
    projections = bulk_projections(problem)
    points = gtsam.utilities.extractPoint3(values).reshape(-1, 3)
    G, g, _ = projections.normal_equations(points, projections.errors(points))
    steps = []
    for cap in (bulk_lm.MAX_BAND_ENTRIES, 0):
        system = bulk_lm.BandedSystem(projections.keys, projections.builder.n_hands, max_band_entries=cap)
        system.linearise(rest.linearize(values), G, g)
        assert (system.band is None) == (cap == 0)
        steps.append(system.solve(1.0))
    assert np.abs(steps[0]).max() > 1e-4  # a step of millimetres to compare
    np.testing.assert_allclose(steps[1], steps[0], rtol=0, atol=1e-12)


def _factors_of(graph: gtsam.NonlinearFactorGraph, *types: str) -> gtsam.NonlinearFactorGraph:
    """The factors of ``graph`` of these GTSAM types (by class name)."""
    chosen = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        if type(graph.at(i)).__name__ in types:
            chosen.add(graph.at(i))
    return chosen


def _key_ordering(problem, graph: gtsam.NonlinearFactorGraph) -> tuple[gtsam.Ordering, np.ndarray]:
    """The window's variables that ``graph`` holds, in key order, and their columns among all
    the window's variables' dimensions (3 per variable, key order)."""
    keys = np.asarray(bulk_projections(problem).keys)
    held = np.isin(keys, list(gtsam.KeyVector(graph.keys())))
    ordering = gtsam.Ordering()
    for key in keys[held].tolist():
        ordering.push_back(key)
    return ordering, (3 * np.flatnonzero(held)[:, None] + np.arange(3)).ravel()


def _augmented(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """GTSAM's augmentedHessian of the whitened system A d = b: [[A^T A, A^T b], [b^T A, b^T b]]."""
    return np.block([[A.T @ A, (A.T @ b)[:, None]], [(b @ A)[None], np.array([[b @ b]])]])


@pytest.mark.parametrize("motion_model", ["constant_velocity", "constant_position"])
@pytest.mark.parametrize("reweighted", [False, True])
def test_temporal_rows_are_gtsams_temporal_factors(motion_model, reweighted):
    """The temporal factors as linear rows (jittered time stamps give uneven time steps; a
    heavy-tailed kernel's weights give every joint its own sigma) are GTSAM's factors: the same
    count, the same augmented Gauss-Newton system at a point (information, gradient and
    constant) to 1e-9 relative, and the same error."""
    config = EstimatorConfig(motion_model=motion_model)
    problem = _one_window(config)
    rng = np.random.default_rng(3)
    problem = dataclasses.replace(problem, times=problem.times + rng.uniform(0.0, 0.01, problem.times.shape))
    weights = rng.uniform(0.2, 1.0, problem.present.shape + (NUM_JOINTS,)) if reweighted else None
    graph, values, _ = build_graph(problem, weights, projections=False)
    expected_factors = _factors_of(graph, "BetweenFactorPoint3", "LinearContainerFactor")  # the temporal factors
    rows = temporal_factors(problem, weights)
    assert rows.count() == expected_factors.size() > 0
    points = gtsam.utilities.extractPoint3(values).reshape(-1, 3)
    ordering, columns = _key_ordering(problem, expected_factors)
    expected = expected_factors.linearize(values).augmentedHessian(ordering)
    actual = _augmented(rows.A.toarray()[:, columns], -(rows.A @ points.ravel()))  # the rows' system at the point: A d = -A x
    assert rows.A[:, np.setdiff1d(np.arange(points.size), columns)].nnz == 0  # nothing on variables GTSAM's factors lack
    np.testing.assert_allclose(actual, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    assert np.abs(expected[:-1, -1]).max() > 0  # a gradient to compare
    assert rows.cost(points) == pytest.approx(expected_factors.error(values), rel=1e-12)


@pytest.mark.parametrize("motion_model", ["constant_velocity", "constant_position"])
def test_bulk_levenberg_marquardt_with_reweighted_temporal_rows_reaches_gtsams_optimum(motion_model):
    """With every temporal factor reweighted (a heavy-tailed kernel's round), the bulk loop on
    the skeleton and priors plus the projections and temporal rows reaches GTSAM's LM's optimum
    on the whole graph, to a nanometre, in as many iterations."""
    config = EstimatorConfig(motion_model=motion_model, robust_kernel="cauchy")
    problem = _one_window(config, seed=6)
    weights = np.random.default_rng(6).uniform(0.05, 1.0, problem.present.shape + (NUM_JOINTS,))
    graph, values, _ = build_graph(problem, weights)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params(config))
    optimum = optimizer.optimize()
    rest, values, _ = build_graph(problem, weights, projections=False, temporal=False)
    settings = bulk_lm.LMSettings(config.max_iterations, config.relative_error_tol, 1e-9, 1.0, 1.0)
    solution, iterations = bulk_lm.optimise(rest, values, bulk_projections(problem), settings, temporal_factors(problem, weights))
    assert iterations == optimizer.iterations() > 1
    assert np.abs(gtsam.utilities.extractPoint3(solution) - gtsam.utilities.extractPoint3(optimum)).max() < 1e-9


@pytest.mark.parametrize("changes", [{}, {"shape_prior": False}, {"bone_sigma": 0.0}, {"bone_sigma": 0.004, "palm_sigma": 0.002}])
def test_skeleton_ranges_are_gtsams_range_factors(changes):
    """The bone and palm factors linearised in numpy are GTSAM's RangeFactor3s (learnt sigmas,
    configured ones, either set off): the same count, the same augmented Gauss-Newton system
    off the optimum (information, gradient, constant) to 1e-9 relative, and the same error."""
    problem = _one_window(EstimatorConfig(**changes))
    graph, values, _ = build_graph(problem, projections=False, temporal=False)
    expected_factors = _factors_of(graph, "RangeFactor3")
    ranges = skeleton_ranges(problem)
    assert ranges.count() == expected_factors.size() > 0
    points = gtsam.utilities.extractPoint3(values).reshape(-1, 3)
    at_first, at_second, b = ranges.rows(points)
    J = np.zeros((ranges.count(), points.size))
    for columns, rows in ((ranges.first, at_first), (ranges.second, at_second)):
        J[np.arange(ranges.count())[:, None], 3 * columns[:, None] + np.arange(3)] = rows
    ordering, columns = _key_ordering(problem, expected_factors)
    expected = expected_factors.linearize(values).augmentedHessian(ordering)
    assert not np.delete(J, columns, axis=1).any()  # nothing on variables GTSAM's factors lack
    np.testing.assert_allclose(_augmented(J[:, columns], b), expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    assert np.abs(b).max() > 0  # lengths off their profile: a gradient to compare
    assert ranges.cost(points) == pytest.approx(expected_factors.error(values), rel=1e-12)
