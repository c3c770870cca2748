"""The batch solver's shortcuts change no result: the damping floor and the bulk read-back."""

import gtsam
import numpy as np

from handgraph.estimators.batch import MIN_LM_LAMBDA, BatchSmoother, build_graph, solve_window
from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.factors import joint_key
from handgraph.estimators.initialisation import initial_values
from handgraph.estimators.prepare import prepare_recording
from handgraph.estimators.simulation import hand_motion, observe, ring_rig
from handgraph.estimators.skeleton import NUM_JOINTS


def _one_window(frames: int, seed: int):
    """A hard little recording's one window, as BatchSmoother.solve builds it: 4 cameras, 3 px
    noise, 10% gross outliers, 10% dropouts."""
    rig = ring_rig(4)
    detections = observe(rig, hand_motion(frames, seed=seed), seed=seed, noise_px=3.0, outlier_fraction=0.1, dropout=0.1)
    config = EstimatorConfig()
    prepared = prepare_recording(rig, detections, config)
    tri = prepared.triangulation
    init, filled = initial_values(tri.points, tri.valid, prepared.present, prepared.links, detections.hands, prepared.bone_lengths)
    return BatchSmoother(rig, config)._window(prepared, init, filled, 0, frames)


def test_damping_floor_gives_what_gtsams_default_damping_gives():
    problem = _one_window(40, seed=3)
    joints, _, _ = solve_window(problem)

    graph, values, _ = build_graph(problem)
    params = gtsam.LevenbergMarquardtParams()  # GTSAM's own damping: from 1e-5, no floor
    assert params.getlambdaInitial() < MIN_LM_LAMBDA  # so the floor is a real change
    params.setMaxIterations(problem.config.max_iterations)  # and the same stopping rule
    params.setRelativeErrorTol(problem.config.relative_error_tol)
    params.setAbsoluteErrorTol(1e-9)
    optimum = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    W, H = problem.present.shape
    expected = np.full((W, H, NUM_JOINTS, 3), np.nan)
    for t, h in zip(*np.nonzero(problem.present)):
        for j in range(NUM_JOINTS):
            expected[t, h, j] = optimum.atPoint3(joint_key(t, h, j, H))

    # Every joint in its own slot (read back in bulk, in key order), within a micrometre of the
    # default's, while LM moved joints by millimetres from where it started.
    assert np.array_equal(np.isfinite(joints), np.isfinite(expected))
    assert np.nanmax(np.linalg.norm(joints - expected, axis=-1)) < 1e-6
    assert np.nanmax(np.linalg.norm(joints - np.where(problem.present[..., None, None], problem.init, np.nan), axis=-1)) > 1e-3
