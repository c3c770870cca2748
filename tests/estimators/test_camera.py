import numpy as np
import pytest

from handgraph.estimators.camera import CalibrationError, Camera, Rig

DISTORTIONS = {
    5: [-0.33, 0.097, -0.0013, 0.0031, -0.0037],
    8: [0.19, -0.25, 0.0028, -0.0052, 0.11, 0.01, -0.02, 0.05],
    12: [0.19, -0.25, 0.0028, -0.0052, 0.11, 0.01, -0.02, 0.05, 0.001, -0.002, 0.0005, 0.001],
    14: [0.19, -0.25, 0.0028, -0.0052, 0.11, 0.01, -0.02, 0.05, 0.001, -0.002, 0.0005, 0.001, 0.01, -0.005],
}


def _camera(dist=()):
    return Camera.look_at("cam", (1.0, -1.2, 1.5), (0, 0, 1.0), focal_px=900.0, size=(1280, 720), dist=dist)


def test_look_at_centres_the_target():
    cam = _camera()
    pixel = cam.project(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(pixel, [(1280 - 1) / 2, (720 - 1) / 2], atol=1e-9)
    np.testing.assert_allclose(cam.center, [1.0, -1.2, 1.5], atol=1e-12)


@pytest.mark.parametrize("n", sorted(DISTORTIONS))
def test_undistort_inverts_distorted_projection(n):
    cam = _camera(DISTORTIONS[n])
    rng = np.random.default_rng(n)
    points = rng.normal([0, 0, 1.0], 0.15, size=(200, 3))
    distorted = cam.project(points)
    undistorted = cam.undistort_points(distorted)
    np.testing.assert_allclose(undistorted, cam.project_undistorted(points), atol=1e-6)
    # The distortion is real: without it the pixels would be elsewhere.
    assert np.max(np.abs(distorted - cam.project_undistorted(points))) > 0.5


def test_nan_and_points_behind_the_camera():
    cam = _camera(DISTORTIONS[5])
    behind = cam.center + (cam.center - np.array([0, 0, 1.0]))
    out = cam.project(np.array([[np.nan, 0, 0], behind, [0, 0, 1.0]]))
    assert np.all(np.isnan(out[:2])) and np.all(np.isfinite(out[2]))
    assert np.all(np.isnan(cam.undistort_points(np.array([[np.nan, 3.0]]))))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"K": np.eye(2)}, "matrix"),
        ({"dist": np.zeros(6)}, "distortions"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, "rotation"),
        ({"t": [0.0, 1.0]}, "translation"),
        ({"size": (0, 720)}, "size"),
    ],
)
def test_bad_camera_names_the_field(kwargs, field):
    base = dict(name="cam_7", K=np.diag([900.0, 900.0, 1.0]), dist=np.zeros(5), R=np.eye(3), t=np.zeros(3), size=(1280, 720))
    base.update(kwargs)
    with pytest.raises(CalibrationError) as info:
        Camera(**base)
    assert "cam_7" in str(info.value) and field in str(info.value)


def test_rig_lookup_and_duplicates():
    a, b = _camera().with_name("a"), _camera().with_name("b")
    rig = Rig((a, b))
    assert rig.names == ("a", "b") and rig["b"] is b and rig.index("b") == 1
    assert rig.project(np.zeros((4, 3))).shape == (2, 4, 2)
    with pytest.raises(CalibrationError, match="unique"):
        Rig((a, a))
    with pytest.raises(KeyError, match="not in the rig"):
        rig.index("c")
