import numpy as np
import pytest

from handgraph.estimators import skeleton as sk


def test_topology():
    assert len(sk.JOINT_NAMES) == sk.NUM_JOINTS == 21
    assert sk.BONES.shape == (20, 2)
    assert set(sk.BONES[:, 1]) == set(range(1, 21))
    for finger, chain in sk.FINGERS.items():
        assert sk.JOINT_NAMES[chain[0]].startswith(finger) and sk.PARENTS[chain[0]] == 0
        assert all(sk.PARENTS[chain[k + 1]] == chain[k] for k in range(3))
    assert np.all(sk.DEFAULT_BONE_LENGTHS > 0.01) and np.all(sk.DEFAULT_BONE_LENGTHS < 0.1)


@pytest.mark.parametrize("side", ["left", "right"])
def test_articulated_hand_keeps_bone_lengths_under_any_pose(side):
    rng = np.random.default_rng(0)
    lengths = sk.DEFAULT_BONE_LENGTHS * rng.uniform(0.9, 1.1, 20)
    for _ in range(5):
        hand = sk.articulated_hand(side, rng.uniform(0, 1.2, (5, 3)), rng.uniform(-0.2, 0.2, 5), lengths)
        np.testing.assert_allclose(sk.bone_lengths(hand), lengths, rtol=1e-12)


def test_left_is_the_mirror_of_right_and_fingers_curl_to_the_palm():
    right, left = sk.articulated_hand("right"), sk.articulated_hand("left")
    np.testing.assert_allclose(left[:, 0], -right[:, 0])
    np.testing.assert_allclose(left[:, 1:], right[:, 1:])
    assert right[4, 0] > 0 > left[4, 0]  # the thumb is radial: +x on a right hand
    curled = sk.articulated_hand("right", flexion=np.full((5, 3), 0.5))
    assert np.all(curled[sk.FINGERTIPS[1:], 2] > 0.02)  # +z is volar
    assert np.all(np.linalg.norm(curled[sk.FINGERTIPS], axis=1) < np.linalg.norm(right[sk.FINGERTIPS], axis=1))
