"""The naive multi-person baseline (estimators/baselines.py) on a scene it must get right."""

import dataclasses

import numpy as np

from handgraph.estimators import simulation as sim
from handgraph.estimators.baselines import naive_association, naive_estimate
from handgraph.estimators.metrics import evaluate


def noise_free_pair(frames: int):
    """Two people at the table (L3's scene), a detector without errors; occluded joints dropped."""
    spec = sim.LEVELS["L3"]
    spec = dataclasses.replace(
        spec,
        detector=sim.DetectorModel(noise_px=0.0, tail_dof=0.0, gross_rate=0.0, occluded_missing=1.0),
        crew=dataclasses.replace(spec.crew, people=2),
    )
    return sim.simulate_operating_room(spec, frames, seed=1)


def test_a_hand_per_true_hand_on_a_noise_free_two_person_scene():
    seq = noise_free_pair(4)
    assert not seq.detections.assigned and seq.truth.shape[1] == 4
    poses = naive_estimate(seq.rig, seq.detections)
    assert poses.info["method"] == "naive"
    assert all(slot.person is None for slot in poses.hands)
    assert sorted(slot.side for slot in poses.hands) == ["left", "left", "right", "right"]  # one track per hand
    assert np.all(poses.valid.any(axis=-1).sum(axis=1) == 4)  # every frame: four hands, no more
    scores = evaluate(poses, seq.truth_poses(), identity=True)
    assert scores["recall"] == 1.0 and scores["false_hands"] == 0 and scores["id_switches"] == 0
    assert scores["side_error_rate"] == 0.0 and scores["mpjpe_mm"] < 0.5


def test_the_association_puts_each_view_hand_under_one_track():
    seq = noise_free_pair(2)
    assigned = naive_association(seq.rig, seq.detections)
    assert assigned.assigned and assigned.cameras == seq.rig.names
    listed = (seq.detections.confidence > 0).any(axis=-1).sum(axis=-1)  # [T, C] 2D hands per view
    placed = (assigned.confidence > 0).any(axis=-1).sum(axis=-1)
    np.testing.assert_array_equal(placed, listed)  # the noise-free hands all find their cluster
    for t in range(len(assigned)):
        for c in range(len(assigned.cameras)):
            for k in np.flatnonzero((assigned.confidence[t, c] > 0).any(axis=-1)):
                same = np.all(np.isclose(seq.detections.keypoints[t, c], assigned.keypoints[t, c, k]) | np.isnan(assigned.keypoints[t, c, k]), axis=(-1, -2))
                assert same.any()  # the pixels of one of the view's own hands, unchanged
