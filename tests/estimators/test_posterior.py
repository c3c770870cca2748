"""The covariances from the banded system (posterior.py): the selected inverse is the dense
inverse within its band, and batch's covariances and lag covariances are GTSAM's Marginals of
the window's graph, blended across windows; the sampling covariances are the dense sandwich
H^-1 G H^-1 of the same graph's information."""

import gtsam
import numpy as np
import pytest

from handgraph.estimators import estimate
from handgraph.estimators.batch import BatchSmoother, blend_weights, build_graph, solve_window, window_bounds, window_posterior
from handgraph.estimators.config import ConfigError, EstimatorConfig
from handgraph.estimators.factors import joint_key
from handgraph.estimators.initialisation import initial_values
from handgraph.estimators.posterior import KIND_LAGS, debiased_inverse, inverse_blocks, sampling_inverse, selected_blocks, selected_inverse
from handgraph.estimators.prepare import prepare_recording
from handgraph.estimators.simulation import hand_motion, observe, ring_rig
from handgraph.estimators.skeleton import NUM_JOINTS


def _banded_spd(n: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random SPD matrix [n, n] of half bandwidth w, L L^T of a random banded L (diagonally
    dominant, so that H is well conditioned), and its upper banded storage [w + 1, n]."""
    rng = np.random.default_rng(seed)
    offsets = np.subtract.outer(np.arange(n), np.arange(n))
    L = np.where((offsets > 0) & (offsets <= w), rng.normal(size=(n, n)), 0.0)
    L[np.diag_indices(n)] = 0.5 + np.abs(L).sum(axis=1) * rng.uniform(0.6, 1.0, n)
    H = L @ L.T
    band = np.zeros((w + 1, n))
    for k in range(w + 1):
        band[w - k, k:] = np.diagonal(H, k)
    return H, band


@pytest.mark.parametrize(
    "n, w, width, block",
    [
        (60, 3, None, None), (60, 3, 9, None), (97, 8, 8, 13), (97, 8, 20, 31), (130, 25, 27, None), (12, 4, 11, 11),
        (7, 2, 2, 100), (97, 8, 20, 8), (131, 10, 37, None), (64, 5, 31, 7), (40, 3, 39, None),
    ],
)  # fmt: skip
def test_selected_inverse_is_the_dense_inverse_within_its_band(n, w, width, block):
    """Every entry within the band asked for (wider than H's too: several blocks right of the
    diagonal), any block size from H's band up (a last block shorter than the others, one block
    for all), to 1e-9 of the inverse's largest entry."""
    H, band = _banded_spd(n, w, seed=n + w)
    expected = np.linalg.inv(H)
    inverse = selected_inverse(band, width, block)
    width = w if width is None else width
    assert inverse.shape == (width + 1, n)
    i, j = np.triu_indices(n)
    inside = j - i <= width
    i, j = i[inside], j[inside]
    np.testing.assert_allclose(inverse[width + i - j, j], expected[i, j], rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    rows = np.array([0, n - 3, n // 2])
    cols = np.array([min(width - 2, n - 3), n - 3 - min(width - 2, n - 3), n // 2])  # both sides of the diagonal
    want = np.stack([expected[r : r + 3, c : c + 3] for r, c in zip(rows, cols)])
    np.testing.assert_allclose(inverse_blocks(inverse, rows, cols), want, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


@pytest.mark.parametrize("n, w, block", [(97, 8, None), (64, 5, 7), (40, 3, 100)])
def test_selected_blocks_are_the_dense_inverses_blocks_at_any_distance(n, w, block):
    """3x3 blocks on, near and far from the diagonal (several of the recursion's blocks away,
    either side of it, straddling its block boundaries), as the window's covariances ask for
    them, to 1e-9 of the inverse's largest entry."""
    H, band = _banded_spd(n, w, seed=n + w)
    expected = np.linalg.inv(H)
    rng = np.random.default_rng(n)
    rows = rng.integers(0, n - 2, size=60)
    cols = np.clip(rows + rng.integers(-4 * w, 4 * w + 1, size=60), 0, n - 3)
    want = np.stack([expected[r : r + 3, c : c + 3] for r, c in zip(rows, cols)])
    np.testing.assert_allclose(selected_blocks(band, rows, cols, block), want, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    assert np.any(np.abs(rows - cols) > 2 * w)  # far beyond H's band


def test_selected_inverse_refuses_a_block_narrower_than_the_band():
    _, band = _banded_spd(20, 4, seed=0)
    with pytest.raises(ValueError, match="block must be at least the band's width \\(4\\), got 3"):
        selected_inverse(band, width=6, block=3)
    with pytest.raises(ValueError, match="beyond the band's 4"):
        inverse_blocks(selected_inverse(band), np.array([0]), np.array([3]))


@pytest.mark.parametrize("n, w, width", [(60, 3, None), (97, 8, 20), (45, 6, 6)])
def test_sampling_inverse_is_the_dense_sandwich_within_its_band(n, w, width):
    """H^-1 G H^-1 for G a block diagonal share of H (3x3 blocks, as the projections' G), to
    1e-5 of its largest entry (the central difference's O(h^2))."""
    H, G, band, data_band = _with_projection_share(n, w, seed=n)
    H_inv = np.linalg.inv(H)
    _assert_band_is(sampling_inverse(band, data_band, width), H_inv @ G @ H_inv, w if width is None else width, 1e-5)


def _with_projection_share(n: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """H = P + G [n, n], P a random SPD matrix of half bandwidth w (_banded_spd) and G a random
    block diagonal PSD share (3x3 blocks, as the projections' G), and both in upper banded
    storage [w + 1, n]: (H, G, H's band, G's band)."""
    P, _ = _banded_spd(n, w, seed=seed)
    rng = np.random.default_rng(seed + 1)
    G = np.zeros((n, n))
    for start in range(0, n - 2, 3):
        root = rng.normal(size=(3, 3))
        G[start : start + 3, start : start + 3] = root @ root.T
    H = P + G
    band, data_band = (np.stack([np.pad(np.diagonal(M, k), (k, 0)) for k in range(w, -1, -1)]) for M in (H, G))
    return H, G, band, data_band


def _assert_band_is(inverse: np.ndarray, expected: np.ndarray, width: int, tolerance: float) -> None:
    """Every entry of banded ``inverse`` [width + 1, n] is dense ``expected``'s within ``tolerance``
    of its largest entry."""
    i, j = np.triu_indices(len(expected))
    inside = j - i <= width
    atol = tolerance * np.abs(expected).max()
    np.testing.assert_allclose(inverse[width + i[inside] - j[inside], j[inside]], expected[i[inside], j[inside]], rtol=0, atol=atol)


def _recording(frames: int, seed: int = 4):
    """A hard little recording: 4 cameras, 2 hands, 3 px noise, 10% outliers, 10% dropouts."""
    rig = ring_rig(4)
    return rig, observe(rig, hand_motion(frames, seed=seed), seed=seed, noise_px=3.0, outlier_fraction=0.1, dropout=0.1)


def _problems(rig, detections, config):
    """The recording's prepared observations and its batch windows' problems, with their bounds."""
    prepared = prepare_recording(rig, detections, config)
    tri = prepared.triangulation
    init, filled = initial_values(tri.points, tri.valid, prepared.present, prepared.links, detections.hands, prepared.bone_lengths)
    bounds = window_bounds(len(detections), config.batch_window, config.batch_overlap)
    smoother = BatchSmoother(rig, config)
    return prepared, bounds, [smoother._window(prepared, init, filled, a, b) for a, b in bounds]


def _ordered_values(joints: np.ndarray, present: np.ndarray) -> tuple[gtsam.Values, list[int], gtsam.Ordering]:
    """Solved joints [W, H, 21, 3] as the window's Values, their keys ascending and that
    ordering (the dense Hessians' rows, 3 per key)."""
    values = _values(joints, present)
    keys = sorted(values.keys())
    ordering = gtsam.Ordering()
    for key in keys:
        ordering.push_back(key)
    return values, keys, ordering


def _values(joints: np.ndarray, present: np.ndarray) -> gtsam.Values:
    """Solved joints [W, H, 21, 3] as the window's Values."""
    values = gtsam.Values()
    H = present.shape[1]
    for t, h in zip(*np.nonzero(present)):
        for j in range(NUM_JOINTS):
            values.insert(joint_key(t, h, j, H), joints[t, h, j])
    return values


@pytest.mark.parametrize(
    "changes, reweighted",
    [({}, False), ({"motion_model": "constant_position"}, False), ({"robust_kernel": "cauchy"}, True), ({"robust_kernel": "gnc"}, False)],
    ids=["constant-velocity", "constant-position", "cauchy-reweighted-temporal", "gnc"],
)
def test_window_covariances_are_gtsams_joint_marginals(changes, reweighted):
    """Each joint's covariance and its cross-covariances with itself 1 and 2 frames before are
    GTSAM's jointMarginalCovariance of its keys at t, t-1 and t-2 in the window's whole graph
    (projections included) at the solution, to 1e-8 relative; NaN where a frame is missing.
    reweighted: with the temporal factors' precisions scaled per joint (a heavy-tailed temporal
    kernel's weights)."""
    config = EstimatorConfig(compute_covariance=True, **changes)
    rig, detections = _recording(14)
    _, _, (problem,) = _problems(rig, detections, config)
    joints, uncertainty, _ = solve_window(problem)
    covariance, lag_covariance = uncertainty.covariance, uncertainty.lag_covariance
    assert uncertainty.smoothing_bias is None  # the "debiased" kind's alone
    present = problem.present
    H = present.shape[1]
    assert lag_covariance.shape == present.shape + (NUM_JOINTS, 2, 3, 3)
    values = _values(joints, present)
    weights = None
    if reweighted:
        weights = np.random.default_rng(3).uniform(0.2, 1.0, present.shape + (NUM_JOINTS,))
        reweighted_uncertainty = window_posterior(problem, values, weights)
        covariance, lag_covariance = reweighted_uncertainty.covariance, reweighted_uncertainty.lag_covariance
    graph, _, _ = build_graph(problem, weights)
    marginals = gtsam.Marginals(graph, values)
    triples = [(t, h) for t, h in zip(*np.nonzero(present)) if t >= 2 and present[t - 1, h] and present[t - 2, h]]
    assert len(triples) >= 10
    for t, h in triples[::3]:
        for j in (0, 9, 20):
            keys = [joint_key(t - lag, h, j, H) for lag in (0, 1, 2)]
            joint = marginals.jointMarginalCovariance(keys)
            for got, (a, b) in zip(
                (covariance[t, h, j], lag_covariance[t, h, j, 0], lag_covariance[t, h, j, 1]), ((0, 0), (0, 1), (0, 2))
            ):
                want = joint.at(keys[a], keys[b])
                np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-8 * np.abs(want).max())
    assert np.isnan(lag_covariance[0]).all() and np.isnan(lag_covariance[1, :, :, 1]).all()
    for lag in (1, 2):  # missing exactly where the hand is absent at t or t - lag
        has = np.isfinite(lag_covariance[lag:, :, :, lag - 1]).all(axis=(-1, -2, -3))
        np.testing.assert_array_equal(has, present[lag:] & present[:-lag])


def test_sampling_covariances_are_the_sandwich_of_the_windows_information():
    """covariance_kind "sampling": each joint's covariance and lag covariances are the blocks of
    H^-1 G H^-1, H the window graph's dense information at the solution (GTSAM's hessian) and G
    its projection factors' share, to 1e-5 relative; the estimate is the posterior run's, and
    the posterior exceeds the sampling covariance by H^-1 (H - G) H^-1, positive semidefinite."""
    rig, detections = _recording(10)
    posterior_config = EstimatorConfig(compute_covariance=True, robust_kernel="cauchy")
    config = posterior_config.replace(covariance_kind="sampling")
    _, _, (problem,) = _problems(rig, detections, config)
    joints, uncertainty, _ = solve_window(problem)
    covariance, lag_covariance = uncertainty.covariance, uncertainty.lag_covariance
    _, _, (posterior_problem,) = _problems(rig, detections, posterior_config)
    posterior_joints, posterior_uncertainty, _ = solve_window(posterior_problem)
    posterior_covariance = posterior_uncertainty.covariance
    np.testing.assert_array_equal(joints, posterior_joints)
    present = problem.present
    H = present.shape[1]
    values, keys, ordering = _ordered_values(joints, present)
    graph, _, _ = build_graph(problem)
    priors, _, _ = build_graph(problem, projections=False)
    information = graph.linearize(values).hessian(ordering)[0]
    G = information - priors.linearize(values).hessian(ordering)[0]
    H_inv = np.linalg.inv(information)
    sandwich = H_inv @ G @ H_inv
    index = {key: 3 * k for k, key in enumerate(keys)}
    scale = np.abs(np.diagonal(sandwich)).max()
    checked = 0
    for t, h in zip(*np.nonzero(present)):
        for j in (0, 12):
            a = index[joint_key(t, h, j, H)]
            np.testing.assert_allclose(covariance[t, h, j], sandwich[a : a + 3, a : a + 3], rtol=0, atol=1e-5 * scale)
            difference = np.linalg.eigvalsh(posterior_covariance[t, h, j] - covariance[t, h, j])
            assert difference.min() > -1e-9 * scale and difference.max() > 0
            for lag in KIND_LAGS[config.covariance_kind]:
                if t >= lag and present[t - lag, h]:
                    b = index[joint_key(t - lag, h, j, H)]
                    np.testing.assert_allclose(lag_covariance[t, h, j, lag - 1], sandwich[a : a + 3, b : b + 3], rtol=0, atol=1e-5 * scale)
                    checked += 1
    assert checked >= 20
    assert lag_covariance.shape[3] == 4  # lags 1 to 4: the sandwich is not Markov of order 2 (posterior.KIND_LAGS)


def test_sampling_covariances_are_refused_where_no_projections_share_exists():
    """GNC's graph and a stream's filter have no one information to re-draw keypoints through:
    the config says which field, and why."""
    with pytest.raises(ConfigError, match="'covariance_kind' must be 'posterior' with robust_kernel 'gnc'"):
        EstimatorConfig(compute_covariance=True, covariance_kind="sampling", robust_kernel="gnc")
    with pytest.raises(ConfigError, match="'covariance_kind' must be one of"):
        EstimatorConfig(covariance_kind="bootstrap")
    rig, detections = _recording(4)
    with pytest.raises(ConfigError, match="'covariance_kind' must be 'posterior' for the incremental method"):
        estimate(rig, detections, method="incremental", config=EstimatorConfig(compute_covariance=True, covariance_kind="sampling"))


def test_a_band_too_wide_to_store_takes_gtsams_marginals_to_the_same_covariances():
    """Above the band's storage cap the covariances come from gtsam.Marginals (per key, and
    jointly with the earlier frames): the banded inverse's, to 1e-9 relative."""
    config = EstimatorConfig(compute_covariance=True)
    rig, detections = _recording(6, seed=7)
    _, _, (problem,) = _problems(rig, detections, config)
    joints, uncertainty, _ = solve_window(problem)
    covariance, lag_covariance = uncertainty.covariance, uncertainty.lag_covariance
    fallback = window_posterior(problem, _values(joints, problem.present), max_band_entries=0)
    fallback_covariance, fallback_lags = fallback.covariance, fallback.lag_covariance
    scale = np.nanmax(np.abs(covariance))
    np.testing.assert_allclose(fallback_covariance, covariance, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(fallback_lags, lag_covariance, rtol=1e-9, atol=1e-9 * scale)
    assert np.isfinite(lag_covariance).any()


def test_lag_covariances_are_blended_from_the_windows_holding_both_frames():
    """Over several windows, a lag entry is the windows' blend (their linear weights) among
    those that hold both frames t and t - l: at a window's first l frames the earlier window's
    alone. The estimate's Poses carry the blend."""
    config = EstimatorConfig(compute_covariance=True, batch_window=16, batch_overlap=6)
    rig, detections = _recording(34, seed=5)
    prepared, bounds, problems = _problems(rig, detections, config)
    assert len(bounds) >= 3
    joints, blended, _ = BatchSmoother(rig, config).solve(prepared)
    covariance, lag_covariance = blended.covariance, blended.lag_covariance
    windows = [solve_window(problem) for problem in problems]
    weights = blend_weights(bounds)
    present = prepared.present
    (a0, b0), (a1, _) = bounds[:2]
    earlier, later = windows[0][1].lag_covariance, windows[1][1].lag_covariance
    for lag in (1, 2):
        for t in range(a1, b0):
            hands = present[t] & present[t - lag]
            assert hands.any()
            first = earlier[t - a0, hands, :, lag - 1]
            if t - lag < a1:  # the later window lacks frame t - lag: the earlier window's alone
                assert np.isnan(later[t - a1, :, :, lag - 1]).all()
                np.testing.assert_allclose(lag_covariance[t, hands, :, lag - 1], first, rtol=1e-12)  # w x / w
            else:
                w0, w1 = weights[0][t - a0], weights[1][t - a1]
                blend = (w0 * first + w1 * later[t - a1, hands, :, lag - 1]) / (w0 + w1)
                np.testing.assert_allclose(lag_covariance[t, hands, :, lag - 1], blend, rtol=1e-12)
    poses = estimate(rig, detections, method="batch", config=config)
    np.testing.assert_array_equal(poses.lag_covariance, lag_covariance)
    np.testing.assert_array_equal(poses.covariance, covariance)


@pytest.mark.parametrize("n, w, width", [(60, 3, None), (97, 8, 20)])
def test_debiased_inverse_is_the_dense_debiased_covariance_within_its_band(n, w, width):
    """M G M^T, M = 2 H^-1 - H^-1 G H^-1, for G a block diagonal share of H, to 1e-4 of its
    largest entry (the third derivative's O(h^2))."""
    H, G, band, data_band = _with_projection_share(n, w, seed=n + 1)
    H_inv = np.linalg.inv(H)
    M = 2 * H_inv - H_inv @ G @ H_inv
    _assert_band_is(debiased_inverse(band, data_band, width), M @ G @ M.T, w if width is None else width, 1e-4)


def test_debiased_kind_gives_the_dense_bias_and_the_debiased_estimates_covariances():
    """covariance_kind "debiased" on a window's graph, against its dense information H (GTSAM's
    hessian), G its projections' share and the priors' (every factor but the projections)
    gradient J^T b there: the smoothing bias is H^-1 J^T b (b = -r, the priors' whitened
    residuals negated, GTSAM's eta) at the estimate (1e-8 relative), the temporal factors' share
    of it -H^-1 Q_t x_hat, and the covariances and lag covariances are the blocks of M G M^T,
    M = 2 H^-1 - H^-1 G H^-1 (1e-4 of the largest). The estimate is the sampling run's, and the
    debiased estimate's spread exceeds the sampling covariances' (M G M^T - H^-1 G H^-1 is
    positive semidefinite: its eigenvalues lambda (2 - lambda)^2 - lambda >= 0 for the
    eigenvalues lambda of H^-1 G in [0, 1])."""
    rig, detections = _recording(10)
    config = EstimatorConfig(compute_covariance=True, covariance_kind="debiased")
    _, _, (problem,) = _problems(rig, detections, config)
    joints, uncertainty, _ = solve_window(problem)
    _, _, (sampling_problem,) = _problems(rig, detections, config.replace(covariance_kind="sampling"))
    sampling_joints, sampling, _ = solve_window(sampling_problem)
    np.testing.assert_array_equal(joints, sampling_joints)
    present = problem.present
    H = present.shape[1]
    values, keys, ordering = _ordered_values(joints, present)

    def system(graph):
        return graph.linearize(values).hessian(ordering)

    whole, _ = system(build_graph(problem)[0])
    priors, pull = system(build_graph(problem, projections=False)[0])
    without_temporal, temporal_pull = system(build_graph(problem, projections=False, temporal=False)[0])
    G, Q_t = whole - priors, priors - without_temporal
    H_inv = np.linalg.inv(whole)
    x = np.concatenate([values.atPoint3(key) for key in keys])
    bias = H_inv @ pull
    np.testing.assert_allclose(H_inv @ (pull - temporal_pull), -H_inv @ Q_t @ x, rtol=0, atol=1e-9 * np.abs(bias).max())
    M = 2 * H_inv - H_inv @ G @ H_inv
    debiased = M @ G @ M.T
    index = {key: 3 * k for k, key in enumerate(keys)}
    scale = np.abs(np.diagonal(debiased)).max()
    bias_scale = np.abs(bias).max()
    assert bias_scale > 1e-5  # the recording's motion is fast enough for the prior to pull
    checked = 0
    for t, h in zip(*np.nonzero(present)):
        for j in range(NUM_JOINTS):
            a = index[joint_key(t, h, j, H)]
            np.testing.assert_allclose(uncertainty.smoothing_bias[t, h, j], bias[a : a + 3], rtol=0, atol=1e-8 * bias_scale)
            if j not in (0, 12):
                continue
            np.testing.assert_allclose(uncertainty.covariance[t, h, j], debiased[a : a + 3, a : a + 3], rtol=0, atol=1e-4 * scale)
            wider = np.linalg.eigvalsh(uncertainty.covariance[t, h, j] - sampling.covariance[t, h, j])
            assert wider.min() > -1e-4 * scale and wider.max() > 0
            for lag in KIND_LAGS[config.covariance_kind]:
                if t >= lag and present[t - lag, h]:
                    b = index[joint_key(t - lag, h, j, H)]
                    np.testing.assert_allclose(uncertainty.lag_covariance[t, h, j, lag - 1], debiased[a : a + 3, b : b + 3], rtol=0, atol=1e-4 * scale)
                    checked += 1
    assert checked >= 20
    assert uncertainty.lag_covariance.shape[3] == 4
    assert np.isnan(uncertainty.smoothing_bias[~present]).all()


def test_the_smoothing_bias_is_blended_across_windows_into_the_poses():
    """covariance_kind "debiased" over several windows: Poses.smoothing_bias is the windows'
    biases blended with their linear weights (NaN where a joint is not valid), and the joints
    are the posterior run's."""
    config = EstimatorConfig(compute_covariance=True, covariance_kind="debiased", batch_window=16, batch_overlap=6)
    rig, detections = _recording(34, seed=5)
    prepared, bounds, problems = _problems(rig, detections, config)
    windows = [solve_window(problem) for problem in problems]
    weights = blend_weights(bounds)
    poses = estimate(rig, detections, method="batch", config=config)
    plain = estimate(rig, detections, method="batch", config=config.replace(covariance_kind="posterior"))
    np.testing.assert_array_equal(poses.joints, plain.joints)
    assert plain.smoothing_bias is None
    bias = poses.smoothing_bias
    assert bias.shape == poses.joints.shape
    np.testing.assert_array_equal(np.isfinite(bias).all(axis=-1), poses.valid)
    (a0, b0), (a1, _) = bounds[:2]
    checked = 0
    for t in range(a1, b0):
        w0, w1 = weights[0][t - a0], weights[1][t - a1]
        blend = (w0 * windows[0][1].smoothing_bias[t - a0] + w1 * windows[1][1].smoothing_bias[t - a1]) / (w0 + w1)
        valid = poses.valid[t]
        np.testing.assert_allclose(bias[t][valid], blend[valid], rtol=1e-12, atol=1e-15)
        checked += int(valid.sum())
    assert checked > 100
    assert 1e-6 < np.nanmax(np.abs(bias)) < 0.01  # a pull of micrometres to millimetres, not noise's size
