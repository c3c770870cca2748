import numpy as np
import pytest

from handgraph.estimators.simulation import hand_motion, observe, ring_rig
from handgraph.estimators.triangulation import triangulate, triangulate_camera_sets, triangulate_robust


def _views(rig, detections):
    """[C, T, H, 21, 2] undistorted pixels and [C, T, H, 21] confidences."""
    pixels = rig.undistort(detections.keypoints, camera_axis=1)
    return np.moveaxis(pixels, 1, 0), np.moveaxis(detections.confidence, 1, 0)


@pytest.mark.parametrize("dist", [(), (-0.3, 0.09, 0.001, -0.002, 0.05)])
def test_noise_free_points_are_exact_over_all_frames_at_once(dist):
    rig = ring_rig(8, dist=dist)
    truth = hand_motion(20, seed=1)
    pixels, confidence = _views(rig, observe(rig, truth, noise_px=0.0))
    for solver in (triangulate, triangulate_robust):
        result = solver(rig, pixels, confidence)
        assert result.points.shape == truth.shape
        assert result.valid.all() and np.all(result.views == 8)
        np.testing.assert_allclose(result.points, truth, atol=1e-8)
        assert np.nanmax(result.reprojection_error) < 1e-5


def test_fewer_than_two_views_is_invalid_not_a_crash():
    rig = ring_rig(4)
    truth = hand_motion(3, seed=2)
    pixels, confidence = _views(rig, observe(rig, truth, noise_px=0.5))
    confidence[1:, 0, 0, :5] = 0.0  # frame 0, hand 0, joints 0-4: one view left
    confidence[:, 1, 1, 7] = 0.0  # frame 1, hand 1, joint 7: no view
    confidence[2:, 2, 0, 3] = 0.05  # under the confidence threshold in two views
    pixels[2:, 2, 0, 3] += 300.0
    for solver in (triangulate, triangulate_robust):
        result = solver(rig, pixels, confidence, min_confidence=0.1)
        assert not result.valid[0, 0, :5].any() and np.all(np.isnan(result.points[0, 0, :5]))
        assert not result.valid[1, 1, 7] and result.views[1, 1, 7] == 0
        assert result.valid[2, 0, 3] and result.views[2, 0, 3] == 2
        assert result.valid.sum() == result.valid.size - 6
        assert np.all(np.isfinite(result.points[result.valid]))


def test_absurd_pixels_make_a_point_invalid_not_a_crash():
    """Pixels 1e20 away (a corrupted file or client) make the normal equations singular: that
    point is NaN, every other point of the batch is still solved. Found by the service fuzzer."""
    rig = ring_rig(4)
    truth = hand_motion(2, seed=3)
    pixels, confidence = _views(rig, observe(rig, truth, noise_px=0.0))
    pixels[:, 0, 0, 5] = 1e20
    for solver in (triangulate, triangulate_robust):
        result = solver(rig, pixels, confidence)
        assert not result.valid[0, 0, 5]
        others = np.ones(truth.shape[:-1], dtype=bool)
        others[0, 0, 5] = False
        np.testing.assert_allclose(result.points[others], truth[others], atol=1e-6)


@pytest.mark.parametrize("n_cameras", [12, 24])
def test_robust_variant_rejects_confident_outliers(n_cameras):
    rig = ring_rig(n_cameras)
    truth = hand_motion(30, seed=3)
    detections = observe(rig, truth, noise_px=1.0, outlier_fraction=0.1, seed=3)
    pixels, confidence = _views(rig, detections)
    plain = triangulate(rig, pixels, confidence)
    robust = triangulate_robust(rig, pixels, confidence)
    plain_mm = np.nanmean(np.linalg.norm(plain.points - truth, axis=-1)) * 1000
    robust_mm = np.nanmean(np.linalg.norm(robust.points - truth, axis=-1)) * 1000
    assert robust_mm < 1.0 < plain_mm
    assert robust.valid.all()
    # Outlier views are the ones left out: on average 10% of views.
    assert 0.85 * n_cameras < robust.views.mean() < 0.95 * n_cameras


def test_weights_follow_confidence():
    """A view with lower confidence pulls less: the estimate moves towards confident views."""
    rig = ring_rig(3)
    truth = hand_motion(1, seed=4)
    pixels, confidence = _views(rig, observe(rig, truth, noise_px=0.0))
    pixels[0] += 5.0
    shifted = {}
    for c0 in (1.0, 0.2):
        confidence[0] = c0
        shifted[c0] = np.nanmean(np.linalg.norm(triangulate(rig, pixels, confidence).points - truth, axis=-1))
    assert shifted[0.2] < 0.5 * shifted[1.0]


def test_camera_sets_are_each_their_own_cameras_dlt_in_one_pass():
    """Each set's point is the weighted DLT of its cameras alone (their rows weighted at the
    depths of a point near it); a set left with one view has no point."""
    rig = ring_rig(8)
    truth = hand_motion(10, seed=3)
    pixels, confidence = _views(rig, observe(rig, truth, noise_px=2.0, seed=3))
    confidence[2:, 4, 1, 6] = 0.0  # frame 4, hand 1, joint 6: cameras 0 and 1 only
    sets = np.array([[True] * 4 + [False] * 4, [False] * 4 + [True] * 4, [True] * 8])
    everyone = triangulate(rig, pixels, confidence)
    points, valid = triangulate_camera_sets(rig, pixels, confidence, sets, everyone.points)
    assert points.shape == (3,) + truth.shape and valid.shape == (3,) + truth.shape[:-1]
    np.testing.assert_allclose(points[2], everyone.points, atol=1e-5)  # its weights from its first pass: within 10 um
    for s, members in enumerate(sets[:2]):
        own = triangulate(rig.subset(np.array(rig.names)[members]), pixels[members], confidence[members])
        np.testing.assert_array_equal(valid[s], own.valid)
        np.testing.assert_allclose(points[s][own.valid], own.points[own.valid], atol=1e-5)
    assert not valid[1, 4, 1, 6] and np.all(np.isnan(points[1, 4, 1, 6])) and valid[0, 4, 1, 6]
    assert valid[1].sum() == valid[1].size - 1


def test_camera_sets_of_points_no_two_views_see_are_all_missing():
    """No point seen by 2 views (here: no frame at all, and frames where one view sees each
    point): every set's points are NaN and invalid, not an error."""
    rig = ring_rig(6)
    sets = np.array([[True] * 3 + [False] * 3, [False] * 3 + [True] * 3])
    for frames in (0, 3):
        pixels = np.full((6, frames, 2, 21, 2), 100.0)
        confidence = np.zeros((6, frames, 2, 21))
        confidence[0] = 1.0  # one view only
        points, valid = triangulate_camera_sets(rig, pixels, confidence, sets, np.full((frames, 2, 21, 3), 1.0))
        assert points.shape == (2, frames, 2, 21, 3) and valid.shape == (2, frames, 2, 21)
        assert not valid.any() and np.isnan(points).all()
