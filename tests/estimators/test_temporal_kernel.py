"""The heavy-tailed temporal kernel: its residuals are the factor graph's, its mixture keeps a
Gaussian's weights at 1, and a reweighted solve changes only the temporal factors' weights."""

import gtsam
import numpy as np
import pytest

from handgraph.estimators.batch import BatchSmoother, build_graph, solve_window
from handgraph.estimators.config import ConfigError, EstimatorConfig
from handgraph.estimators.initialisation import initial_values
from handgraph.estimators.prepare import prepare_recording
from handgraph.estimators.simulation import hand_motion, observe, ring_rig
from handgraph.estimators.temporal_kernel import mixture_weights, temporal_residuals, temporal_weights


def _one_window(frames: int, seed: int, **config):
    rig = ring_rig(4)
    detections = observe(rig, hand_motion(frames, seed=seed), seed=seed, noise_px=3.0, outlier_fraction=0.1, dropout=0.1)
    config = EstimatorConfig(**config)
    prepared = prepare_recording(rig, detections, config)
    tri = prepared.triangulation
    init, filled = initial_values(tri.points, tri.valid, prepared.present, prepared.links, detections.hands, prepared.bone_lengths)
    return BatchSmoother(rig, config)._window(prepared, init, filled, 0, frames)


def _temporal_errors(graph, values, kind) -> float:
    return sum(graph.at(i).error(values) for i in range(graph.size()) if isinstance(graph.at(i), kind))


@pytest.mark.parametrize("model, kind", [("constant_velocity", gtsam.LinearContainerFactor), ("constant_position", gtsam.BetweenFactorPoint3)])
def test_residuals_are_the_temporal_factors_whitened_errors(model, kind):
    problem = _one_window(30, seed=1, motion_model=model)
    graph, values, _ = build_graph(problem)
    joints = np.where(problem.present[..., None, None], problem.init, np.nan)
    residuals = temporal_residuals(joints, problem.times, problem.links, model, problem.motion_sigmas)
    assert np.isfinite(residuals).sum() > 0.8 * problem.present.sum() * 21  # every factor but a segment's first frames
    # GTSAM's error is half the whitened squared norm.
    assert 0.5 * np.nansum(residuals**2) == pytest.approx(_temporal_errors(graph, values, kind), rel=1e-9)

    # Weighted factors are the same factors, each precision scaled by its weight.
    weights = np.random.default_rng(0).uniform(0.2, 3.0, residuals.shape)
    weighted, _, _ = build_graph(problem, weights)
    assert np.nansum(0.5 * weights * residuals**2) == pytest.approx(_temporal_errors(weighted, values, kind), rel=1e-9)


def test_the_mixture_weighs_a_gaussians_residuals_alike_and_a_heavy_tail_down():
    rng = np.random.default_rng(2)
    gaussian = np.linalg.norm(rng.normal(size=(3000, 3)), axis=1)
    assert np.allclose(mixture_weights(gaussian), 1.0, atol=0.02)

    # Mostly a still hand, now and then a reach four times as fast.
    scale = np.where(rng.random(3000) < 0.8, 0.5, 2.0)
    tailed = np.linalg.norm(rng.normal(size=(3000, 3)) * scale[:, None], axis=1)
    weights = mixture_weights(tailed)
    order = np.argsort(tailed)
    assert weights[order[:100]].min() > 2.0 and weights[order[-100:]].max() < 0.5
    # A larger residual never weighs more (the expected precision falls with it).
    assert np.all(np.diff(weights[order]) <= 1e-9)


def test_student_t_and_gaussian_weights():
    residuals = np.array([[[0.0, 1.0, 10.0, np.nan]]])
    assert np.array_equal(temporal_weights("gaussian", residuals), np.ones_like(residuals))
    assert temporal_weights("student_t", residuals) == pytest.approx(np.array([[[2.0, 1.5, 6.0 / 103.0, 1.0]]]))


@pytest.mark.parametrize("kernel", ["student_t", "mixture"])
def test_a_heavy_tailed_kernel_reweights_the_temporal_factors_only(kernel):
    gaussian = _one_window(40, seed=3)
    reweighted = _one_window(40, seed=3, temporal_kernel=kernel)
    joints, _, figures = solve_window(gaussian)
    robust, _, robust_figures = solve_window(reweighted)
    assert np.array_equal(np.isfinite(joints), np.isfinite(robust))
    moved = np.nanmax(np.linalg.norm(robust - joints, axis=-1))
    assert 1e-6 < moved < 0.02  # a different estimate, of the same hand
    assert robust_figures["factors"] == figures["factors"] and robust_figures["iterations"] > figures["iterations"]


def test_an_unknown_temporal_kernel_is_refused_by_name():
    with pytest.raises(ConfigError, match="temporal_kernel.*one of"):
        EstimatorConfig(temporal_kernel="laplace")
