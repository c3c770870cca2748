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


# ---- non-finite and absurd values, field by field ----------------------------------------------

GOOD = dict(name="cam_7", K=[[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]], dist=[0.0] * 5, R=np.eye(3), t=[0.1, 0.2, 1.5], size=(1280, 720))
# (which field, where in it, as what the file names it)
ENTRIES = {
    "fx": ("K", (0, 0), "matrix"),
    "fy": ("K", (1, 1), "matrix"),
    "skew": ("K", (0, 1), "matrix"),
    "cx": ("K", (0, 2), "matrix"),
    "cy": ("K", (1, 2), "matrix"),
    "k1": ("dist", (0,), "distortions"),
    "r00": ("R", (0, 0), "rotation"),
    "r12": ("R", (1, 2), "rotation"),
    "tx": ("t", (0,), "translation"),
    "tz": ("t", (2,), "translation"),
    "width": ("size", (0,), "size"),
    "height": ("size", (1,), "size"),
}
ABSURD = {
    "fx": [1e300, 1e12, 10.0, -900.0],  # 10 px: a 1280 px image would see 176 degrees
    "fy": [1e300, 1e12, 10.0],
    "skew": [1e12, 1e300, -1e4],
    "cx": [1e300, -2000.0, 4000.0],
    "cy": [1e300, -1000.0, 2200.0],
    "k1": [1e300, -1e5],
    "r00": [1e300, 0.5, 2.0],
    "r12": [1e-3, 1e300],
    "tx": [1e300, 2000.0],  # 2 km: a rig in millimetres read as metres
    "tz": [-1e300, 1001.0],
    "width": [0, 10**6, 10**400],
    "height": [-5, 200_000],
}


def _with(entry, value):
    attr, where, _ = ENTRIES[entry]
    fields = {k: np.array(v, dtype=object if attr == "size" else np.float64) for k, v in GOOD.items() if k != "name"}
    fields[attr][where] = value
    fields["size"] = tuple(fields["size"])
    return Camera(GOOD["name"], **fields)


@pytest.mark.parametrize("entry", sorted(ENTRIES))
def test_non_finite_and_absurd_values_name_camera_and_field(entry):
    file_field = ENTRIES[entry][2]
    values = ABSURD[entry] + ([] if entry in ("width", "height") else [float("nan"), float("inf"), float("-inf")])
    for value in values:
        with pytest.raises(CalibrationError) as info:
            _with(entry, value)
        error = info.value
        assert (error.camera, error.field) == ("cam_7", file_field), (value, str(error))
        assert "cam_7" in str(error) and f"'{file_field}'" in str(error) and len(str(error)) < 300, str(error)


@pytest.mark.parametrize(
    "size, focal, skew, principal",
    [
        ((640, 480), 170.0, 0.0, (320.0, 240.0)),  # a 220 degree fisheye webcam
        ((1280, 720), 894.5, 0.0, (624.0, 361.3)),  # the caliscope rig's webcams
        ((7680, 4320), 60000.0, 0.0, (3840.0, 2160.0)),  # 8K behind a long lens
        ((1920, 1088), 1800.0, 2.5, (-300.0, 1400.0)),  # a crop: principal point off the image
        ((100_000, 100_000), 5_000_000.0, 0.0, (50_000.0, 50_000.0)),  # the largest accepted
    ],
)
def test_real_cameras_stay_within_the_ranges(size, focal, skew, principal):
    K = [[focal, skew, principal[0]], [0.0, focal, principal[1]], [0.0, 0.0, 1.0]]
    cam = Camera("cam", K, DISTORTIONS[8], np.eye(3), [999.0, 0.0, 0.0], size)
    assert cam.size == size and cam.K[0, 0] == focal


@pytest.mark.parametrize("size", [(320, 240), (1280, 960)])
def test_a_rescaled_camera_sees_the_same_image_resized(size):
    """Pixel edges scale, pixel centres sit half a pixel in: (u' + 0.5) = s (u + 0.5)."""
    camera = _camera(dist=[-0.2, 0.05, 0.001, -0.001, 0.01])
    scale = np.array(size) / np.array(camera.size)
    scaled = camera.rescaled(size)
    assert scaled.size == size
    np.testing.assert_array_equal(scaled.dist, camera.dist)
    points = np.random.default_rng(0).uniform([-0.5, -0.5, 3.0], [0.5, 0.5, 4.0], (20, 3))
    np.testing.assert_allclose(scaled.project(points) + 0.5, scale * (camera.project(points) + 0.5), atol=1e-9)


def test_a_camera_with_another_image_size_keeps_its_intrinsics():
    camera = _camera()
    padded = camera.with_size((camera.size[0], camera.size[1] + 8))
    assert padded.size == (camera.size[0], camera.size[1] + 8)
    np.testing.assert_array_equal(padded.K, camera.K)
    np.testing.assert_allclose(padded.R, camera.R, atol=1e-15)
