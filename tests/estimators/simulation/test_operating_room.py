"""The simulated operating room: deterministic, at the published complexity levels, and with the
detector errors its documentation promises."""

import numpy as np
import pytest

from handgraph.estimators import simulation as sim
from handgraph.estimators.io import read_detections, read_poses, read_rig


@pytest.fixture(scope="module")
def sequences():
    return {name: sim.simulate_operating_room(name, 90, seed=3) for name in ("L0", "L1", "L2")}


def test_rig_is_the_published_layout():
    rig = sim.operating_room_rig()
    assert len(rig) == 12 and all(c.size == (2160, 3840) for c in rig)
    distance = np.array([np.linalg.norm(c.center - sim.SITE) for c in rig])
    far = np.array([c.name.startswith("far") for c in rig])
    assert far.sum() == 4 and np.all((2.8 < distance[far]) & (distance[far] < 3.5))
    assert np.all((1.0 < distance[~far]) & (distance[~far] < 1.4))
    assert np.all(np.array([c.center[2] for c in np.array(rig.cameras)[far]]) > 2.4)  # high on the walls
    assert all(c.dist.size == 5 and c.dist[0] < 0 for c in sim.operating_room_rig(distortion=True))


def test_deterministic_from_the_seed():
    a = sim.simulate_operating_room("L1", 20, seed=5)
    b = sim.simulate_operating_room("L1", 20, seed=5)
    c = sim.simulate_operating_room("L1", 20, seed=6)
    np.testing.assert_array_equal(a.detections.keypoints, b.detections.keypoints)
    assert not np.allclose(np.nan_to_num(a.truth), np.nan_to_num(c.truth))


def test_levels_order_by_motion_and_occlusion(sequences):
    speed = {k: s.info["wrist_speed_p50_mps"] for k, s in sequences.items()}
    observed = {k: s.info["observed_share"] for k, s in sequences.items()}
    assert speed["L0"] < 0.05 < speed["L1"] < speed["L2"]
    assert observed["L0"] > observed["L1"] > observed["L2"]
    assert sequences["L0"].info["joints_under_2_visible_views"] == 0.0  # L0: every joint in 2 views
    long_l2 = sim.simulate_operating_room("L2", 600, seed=4)
    assert 0.7 < long_l2.info["wrist_speed_max_mps"] < 1.5  # fast moves of about 1 m/s


def test_hands_stay_anatomical(sequences):
    from handgraph.estimators.skeleton import bone_lengths

    for seq in sequences.values():
        lengths = bone_lengths(seq.truth)
        np.testing.assert_allclose(lengths, np.broadcast_to(seq.bone_lengths[None], lengths.shape), rtol=1e-9)
        assert np.all(seq.truth[..., 2] > 0.9)  # above the table top


def test_detector_errors_behave_as_documented():
    spec = sim.level("L2")
    seq = sim.simulate_operating_room(spec, 150, seed=8)
    det, truth_2d = seq.detections, seq.truth_2d
    error = np.linalg.norm(det.keypoints - truth_2d.keypoints, axis=-1)  # swapped views excluded below
    visible = truth_2d.confidence == 1.0
    observed = det.confidence > 0
    ok = visible & observed & np.isfinite(error) & (error < 40)
    # Confidence is correlated with the error: confident joints are more accurate.
    conf, err = det.confidence[ok], error[ok]
    assert np.median(err[conf > np.median(conf)]) < np.median(err[conf <= np.median(conf)])
    # Noise grows as the hand gets small: far-field cameras see larger pixel errors.
    far = np.array([name.startswith("far") for name in det.cameras])
    assert np.median(error[:, far][ok[:, far]]) > np.median(error[:, ~far][ok[:, ~far]])
    # Occluded joints are either missing or guessed with low-to-medium confidence.
    hidden = seq.hidden & np.isfinite(truth_2d.keypoints[..., 0])
    guessed = hidden & observed & (error > 14)
    assert 0.2 < observed[hidden].mean() < 0.9
    assert det.confidence[guessed].max() <= 0.5 + 1e-9 or np.mean(det.confidence[guessed] <= 0.5) > 0.8
    # Confident gross outliers exist.
    assert np.sum(visible & observed & (error > 50) & (det.confidence >= 0.6)) > 0


def test_written_files_round_trip(tmp_path):
    seq = sim.simulate_operating_room("L1", 12, seed=9)
    paths = sim.write_sequence(seq, tmp_path)
    rig = read_rig(paths["rig"])
    assert rig.names == seq.rig.names
    det = read_detections(paths["detections"], cameras=rig.names)
    np.testing.assert_allclose(np.nan_to_num(det.keypoints), np.nan_to_num(seq.detections.keypoints), atol=1e-3)
    truth = read_poses(paths["truth"])
    np.testing.assert_allclose(truth.joints, seq.truth, atol=1e-6)
    assert read_detections(paths["truth_2d"], cameras=rig.names).keypoints.shape == seq.truth_2d.keypoints.shape


def test_level_overrides_from_a_file(tmp_path):
    config = tmp_path / "detector.toml"
    config.write_text("[detector]\nnoise_px = 1.0\ngross_rate = 0.0\n[scene]\ntool_radius = 0.0\n")
    spec = sim.level("L2", config)
    assert spec.detector.noise_px == 1.0 and spec.detector.gross_rate == 0.0 and spec.scene.tool_radius == 0.0
    bad = tmp_path / "bad.toml"
    bad.write_text("[detector]\nnoise = 1.0\n")
    with pytest.raises(ValueError, match="noise"):
        sim.level("L1", bad)
    with pytest.raises(ValueError, match="L9"):
        sim.level("L9")
