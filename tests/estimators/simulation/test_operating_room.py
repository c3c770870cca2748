"""The simulated operating room: deterministic, at the published complexity levels, and with the
detector errors its documentation promises."""

import numpy as np
import pytest

from handgraph.estimators import simulation as sim
from handgraph.estimators.io import read_detections, read_poses, read_rig
from handgraph.estimators.types import HandSlot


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


# -- several people (L3-L5) ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def crews():
    return {name: sim.simulate_operating_room(name, 90, seed=3) for name in ("L3", "L4", "L5")}


def test_crews_have_their_people_and_no_identities_in_the_detections(crews):
    for name, seq in crews.items():
        people = seq.level.crew.people
        assert people == 3 and seq.truth.shape[1] == 2 * people and seq.info["people"] == people
        assert [(s.side, s.person) for s in seq.hands] == [(side, p) for p in range(people) for side in ("left", "right")]
        assert not seq.detections.assigned  # the association must find who is who
        assert seq.detections.view_track is None and seq.detections.body is None  # no hints unless asked
        # Each view lists a variable number of hands: up to one per person and side.
        listed = (seq.detections.confidence > 0).any(axis=-1).sum(axis=-1)
        assert listed.max() <= 2 * people and listed.max() > 2
    # The people stand apart in L3 and their hands come together in L4.
    def closest_hands(seq):
        wrists = seq.truth[:, :, 0]
        gaps = np.linalg.norm(wrists[:, :, None] - wrists[:, None], axis=-1)
        other = np.repeat(np.arange(3), 2)
        return np.nanmin(np.where(other[:, None] != other[None, :], gaps, np.nan))
    assert closest_hands(crews["L3"]) > 0.12 > closest_hands(crews["L4"])
    assert crews["L3"].info["joints_under_2_visible_views"] == 0.0  # L3: good observability


def test_l4_bodies_hide_whole_hands_from_some_views(crews):
    l3, l4 = crews["L3"], crews["L4"]
    assert l3.info["whole_hand_hidden_share"] == 0.0 < 0.05 < l4.info["whole_hand_hidden_share"]
    in_image = np.isfinite(l4.truth_2d.keypoints[..., 0]).any(axis=-1)  # [T, C, H]
    hidden_whole = in_image & (l4.hidden | ~np.isfinite(l4.truth_2d.keypoints[..., 0])).all(axis=-1)
    # Some hands are lost whole in some views, yet every hand is seen somewhere.
    assert hidden_whole.any(axis=1).mean() > 0.2 and not hidden_whole.all(axis=1).any()
    assert l4.info["observed_share"] < l3.info["observed_share"]


def test_l5_people_enter_and_leave(crews):
    seq = crews["L5"]
    present = np.isfinite(seq.truth[:, ::2, 0, 0])  # [T, P] by each person's left wrist
    assert present[:, 0].all()  # the surgeon stays
    comes_and_goes = [p for p in range(1, 3) if present[:, p].any() and not present[:, p].all()]
    assert comes_and_goes
    np.testing.assert_allclose(seq.info["present_share"], present.mean(axis=0), atol=1e-4)
    truth = seq.truth_poses()
    assert not truth.valid[~np.repeat(present, 2, axis=1)].any()  # no truth while away
    changes = np.abs(np.diff(present.astype(int), axis=0)).sum()
    assert changes >= 3  # entries and exits


def test_crew_files_round_trip_without_tracks_and_with_persons(tmp_path):
    seq = sim.simulate_operating_room("L3", 6, seed=2)
    paths = sim.write_sequence(seq, tmp_path)
    lines = paths["detections"].read_text().splitlines()
    assert '"track":null' in lines[0] and '"track":0' not in lines[0]
    rig = read_rig(paths["rig"])
    det = read_detections(paths["detections"], cameras=rig.names)
    assert not det.assigned
    np.testing.assert_array_equal((det.confidence > 0).any(axis=-1).sum(axis=-1), (seq.detections.confidence > 0).any(axis=-1).sum(axis=-1))
    truth = read_poses(paths["truth"])
    by_slot = {slot: h for h, slot in enumerate(truth.hands)}
    for h, slot in enumerate(seq.hands):
        assert slot in by_slot and slot.person == slot.track
        np.testing.assert_allclose(truth.joints[:, by_slot[slot]], seq.truth[:, h], atol=1e-6)
    import json

    assert json.loads(paths["scene"].read_text())["crew"]["people"] == 3


def test_identity_hints_on_request(tmp_path):
    config = tmp_path / "crew.toml"
    config.write_text("[crew]\nview_tracks = true\nbody_labels = true\npeople = 2\n[detector]\nswap_rate = 0.05\n")
    spec = sim.level("L4", config)
    seq = sim.simulate_operating_room(spec, 40, seed=5)
    det, truth_2d = seq.detections, seq.truth_2d
    listed = (det.confidence > 0).any(axis=-1)
    assert seq.truth.shape[1] == 4
    assert np.all((det.body >= 0) == listed) and np.all((det.view_track >= 0) == listed)
    for t in range(len(det)):
        for c in range(len(det.cameras)):
            labels, tracks = det.body[t, c][listed[t, c]], det.view_track[t, c][listed[t, c]]
            assert np.all(np.bincount(labels) <= 2) and len(set(tracks)) == len(tracks)
    # A swap gives a person's two hands the other's side: some view lists two hands of one side for one person.
    same_side = False
    for t, c in zip(*np.nonzero(listed.sum(axis=-1) >= 2)):
        sides = [det.hands[k].side for k in np.flatnonzero(listed[t, c])]
        labels = det.body[t, c][listed[t, c]]
        same_side |= any(labels[i] == labels[j] and sides[i] == sides[j] for i in range(len(sides)) for j in range(i))
    assert not same_side  # a swap exchanges both labels: a person still shows one left and one right
    assert truth_2d.hands == tuple(HandSlot(side, p) for p in range(2) for side in ("left", "right"))
    with pytest.raises(ValueError, match="crew"):
        bad = tmp_path / "bad.toml"
        bad.write_text("[crew]\npeople = 2\n")
        sim.level("L1", bad)
    crowd = tmp_path / "crowd.toml"
    crowd.write_text("[crew]\npeople = 4\n")
    with pytest.raises(ValueError, match="people must be between 1 and 3"):
        sim.level("L3", crowd)


def _rounded(value):
    """A TOML document's values with every float to 10 significant digits."""
    if isinstance(value, float):
        return float(f"{value:.10g}")
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    return value


def test_single_person_levels_are_unchanged(tmp_path):
    """`handgraph simulate --level L1 --frames 30 --seed 0`: the files as before the crews came.
    The rig's numbers to 10 significant digits: they are written in full, and their last bits
    follow the machine's vectorised sin and cos (numpy picks its SIMD kernels by CPU), where the
    other files' numbers are rounded when written."""
    import hashlib
    import json
    import tomllib

    paths = sim.write_sequence(sim.simulate_operating_room("L1", 30, seed=0), tmp_path)
    digests = {name: hashlib.sha256(path.read_bytes()).hexdigest() for name, path in paths.items() if name != "rig"}
    rig = _rounded(tomllib.loads(paths["rig"].read_text()))
    digests["rig"] = hashlib.sha256(json.dumps(rig, sort_keys=True).encode()).hexdigest()
    assert digests == {
        "rig": "8c2eac4454d5f4178522c6cedecebd8cc932771eae44f729fc56db9e24a8c614",
        "detections": "22137dad5693b9097a024063365589d8b697d9d1c6d15d73f706c70cd916a6f6",
        "truth": "c30e54b32fa542fa31cd01b1902c98b89e2285fec36a2a82a957187efc46ae00",
        "truth_2d": "7a1b03e78b350cf8e77dbfc46fbecd67bf3c21088ec9cfbddf36cbdacacaa22e",
        "scene": "942beecd667ed9ab51f7b3c649802a2b73538426783ec87d161976158cf9fdf9",
    }


def test_a_faster_scene_is_the_same_motion_on_a_faster_clock():
    """speed 2 at 30 fps is the level's scene sampled at 15 fps: every motion twice as fast."""
    scene = sim.level("L1").scene
    faster = sim.surgeon_hands(40, scene, fps=30.0, seed=2, speed=2.0)
    sampled = sim.surgeon_hands(40, scene, fps=15.0, seed=2)
    assert np.array_equal(faster.joints, sampled.joints)
    sequence = sim.simulate_operating_room("L0", 20, seed=1, speed=0.5)
    assert sequence.info["speed"] == 0.5
    assert "speed" not in sim.simulate_operating_room("L0", 20, seed=1).info
