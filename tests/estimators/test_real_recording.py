"""End to end on a real recording: caliscope's 4 webcams with MediaPipe Holistic detections.

No 3D ground truth exists, so the checks are the ones a real recording supports: the factor
graph explains the detections at least as well as per-frame DLT (median reprojection residual
over every detection of the joints both report), and its bone lengths are steadier.
"""

import numpy as np
import pytest

from handgraph.estimators.config import EstimatorConfig
from handgraph.estimators.io import read_caliscope_holistic, read_rig
from handgraph.estimators.methods import estimate
from handgraph.estimators.results import view_errors
from handgraph.estimators.skeleton import BONES, bone_lengths


@pytest.fixture(scope="module")
def recording(caliscope_dir):
    rig = read_rig(caliscope_dir / "calibration.toml")
    assert rig["cam_0"].dist[4] != 0.0  # k3 is present and kept
    detections = read_caliscope_holistic(caliscope_dir / "detections_holistic.csv", rig.names)
    return rig, detections


@pytest.fixture(scope="module")
def results(recording):
    rig, detections = recording
    return {method: estimate(rig, detections, method=method) for method in ("dlt", "batch", "incremental")}


def _median_residual(rig, detections, poses, mask):
    errors = view_errors(rig, poses.joints, detections.keypoints)  # [T, C, H, 21]
    observed = (detections.confidence > 0) & mask[:, None]
    return float(np.median(errors[observed]))


def _bone_spread(poses):
    """[H, 20] interquartile range of each bone's length over the frames it is valid."""
    lengths = bone_lengths(poses.joints)
    both = poses.valid[..., BONES[:, 0]] & poses.valid[..., BONES[:, 1]]
    lengths = np.where(both, lengths, np.nan)
    q75, q25 = np.nanpercentile(lengths, [75, 25], axis=0)
    return q75 - q25


def test_runs_end_to_end_with_plausible_hands(recording, results):
    rig, detections = recording
    for method, poses in results.items():
        assert len(poses) == len(detections) == 267
        frames_with_hand = np.any(poses.valid, axis=-1).sum(axis=0)
        assert np.all(frames_with_hand > 150), (method, frames_with_hand)  # README: ~200 and ~180
        wrist_to_index = np.nanmedian(bone_lengths(poses.joints)[..., 4], axis=0)
        assert np.all((0.08 < wrist_to_index) & (wrist_to_index < 0.11)), (method, wrist_to_index)


def test_factor_graph_residual_no_worse_than_dlt(recording, results):
    rig, detections = recording
    both = results["dlt"].valid & results["batch"].valid & results["incremental"].valid
    dlt = _median_residual(rig, detections, results["dlt"], both)
    batch = _median_residual(rig, detections, results["batch"], both)
    incremental = _median_residual(rig, detections, results["incremental"], both)
    assert batch <= dlt
    # The causal estimate has no future frames to lean on: allow it 5% more than DLT.
    assert incremental <= 1.05 * dlt


def test_factor_graph_bones_are_steadier_than_dlt(results):
    dlt = _bone_spread(results["dlt"])
    for method in ("batch", "incremental"):
        spread = _bone_spread(results[method])
        assert np.all(spread < dlt), (method, np.argwhere(spread >= dlt))


def test_the_association_finds_the_one_person_the_labels_give(recording, results):
    """Associated by geometry alone (the side labels only a cue), the real recording is one
    person's two hands, close to what the labels give: the gate widens to the data's own spread
    (720p webcams, MediaPipe Holistic: a 5 cm gate broke it into seven tracks)."""
    from handgraph.estimators.config import EstimatorConfig

    rig, detections = recording
    associated = estimate(rig, detections, "batch", EstimatorConfig(association="always"))
    given = results["batch"]
    assert sorted(slot.side for slot in associated.hands) == ["left", "right"]
    assert len({slot.person for slot in associated.hands}) == 1
    assert associated.valid.mean() >= 0.97 * given.valid.mean()
    for k, slot in enumerate(associated.hands):
        h = [s.side for s in given.hands].index(slot.side)
        both = associated.valid[:, k] & given.valid[:, h]
        assert np.median(np.linalg.norm(associated.joints[:, k] - given.joints[:, h], axis=-1)[both]) < 0.005


def test_bridging_the_track_ends_leaves_the_rest_of_the_solve_as_it_was(recording, results):
    """single_view_end_frames 5 bridges hand-frames seen by one camera at the tracks' ends, some
    linked over a frame where the hand has no variables. Those once started as NaN, so
    Levenberg-Marquardt stopped before its first step and every joint kept its starting value
    (15.7 mm median from the solve's estimate, docs/benchmarks.md)."""
    rig, detections = recording
    base = results["batch"]
    ends = estimate(rig, detections, method="batch", config=EstimatorConfig(single_view_end_frames=5))
    assert ends.info["iterations"][0] > 0
    assert ends.single_view.sum() > base.single_view.sum()
    both = base.valid & ends.valid & ~ends.single_view[..., None]
    moved = np.linalg.norm(ends.joints - base.joints, axis=-1)[both]
    assert np.median(moved) < 0.001  # measured 0.05 mm
