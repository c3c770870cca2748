"""The oracle: the simulated detections with their true association, for the benchmark."""

import numpy as np

from handgraph.estimators import simulation as sim


def _median_error(a, b):
    with np.errstate(invalid="ignore"):
        return np.nanmedian(np.linalg.norm(a - b, axis=-1), axis=-1)


def test_crew_oracle_has_the_truths_slots_and_the_detected_pixels():
    spec = sim.level("L4")
    seq = sim.simulate_operating_room(spec, 30, seed=4)
    oracle = seq.oracle_detections()
    assert oracle.assigned and oracle.hands == seq.hands == seq.truth_hands
    assert [(s.side, s.track, s.person) for s in oracle.hands] == [(side, p, p) for p in range(3) for side in ("left", "right")]
    np.testing.assert_array_equal(oracle.frames, seq.detections.frames)
    np.testing.assert_array_equal(oracle.times, seq.detections.times)
    # Per view and frame: the same 2D hands as the detections, each under the hand it truly is.
    observed = (oracle.confidence > 0).any(axis=-1)  # [T, C, H]
    listed = (seq.detections.confidence > 0).any(axis=-1)  # [T, C, K]
    np.testing.assert_array_equal(observed.sum(axis=-1), listed.sum(axis=-1))
    swapped = 0
    for t, c in zip(*np.nonzero(observed.any(axis=-1))):
        for h in np.flatnonzero(observed[t, c]):
            same = [
                k for k in np.flatnonzero(listed[t, c])
                if np.array_equal(seq.detections.keypoints[t, c, k], oracle.keypoints[t, c, h], equal_nan=True)
            ]  # fmt: skip
            assert len(same) == 1
            swapped += seq.detections.hands[same[0]].side != oracle.hands[h].side
            own, other = (_median_error(oracle.keypoints[t, c, h], seq.truth_2d.keypoints[t, c, g]) for g in (h, h ^ 1))
            assert not own > other  # nearer its own hand's truth than the same person's other hand's
    assert swapped > 0  # the level's swaps are there, and the oracle undoes them


def test_oracle_is_deterministic_and_leaves_the_detections_alone():
    seq = sim.simulate_operating_room("L3", 8, seed=2)
    again = sim.simulate_operating_room("L3", 8, seed=2)
    first, second = seq.oracle_detections(), again.oracle_detections()
    np.testing.assert_array_equal(first.keypoints, second.keypoints)
    np.testing.assert_array_equal(first.confidence, second.confidence)
    np.testing.assert_array_equal(seq.detections.keypoints, again.detections.keypoints)


def test_single_person_oracle_undoes_the_swaps():
    seq = sim.simulate_operating_room("L2", 60, seed=3)
    oracle, detections = seq.oracle_detections(), seq.detections
    assert oracle.hands == detections.hands
    same = np.all(np.isclose(oracle.keypoints, detections.keypoints) | np.isnan(detections.keypoints), axis=(2, 3, 4))
    flipped = np.all(np.isclose(oracle.keypoints, detections.keypoints[:, :, ::-1]) | np.isnan(detections.keypoints[:, :, ::-1]), axis=(2, 3, 4))
    assert np.all(same | flipped)  # [T, C]: each view as detected, or with its two hands exchanged
    assert (flipped & ~same).any()
