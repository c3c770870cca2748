"""Reading and writing rig calibration files (handgraph.estimators.io.calibration)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from handgraph.estimators.camera import CalibrationError, Camera, Rig
from handgraph.estimators.io import read_rig, write_rig_opencv, write_rig_toml

CALISCOPE = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "caliscope-4cam"

DIST_14 = (-0.31, 0.11, 0.0012, -0.0021, -0.0037, 0.02, -0.01, 0.003, 1e-4, -2e-4, 3e-5, -4e-5, 0.001, -0.002)


def make_rig(n_dist: int = 5) -> Rig:
    """Three cameras round the origin with awkward (non-round) numbers everywhere."""
    cams = []
    for i, eye in enumerate([(1.3, -0.7, 1.1), (-1.2, -0.9, 0.8), (0.1, 1.4, 1.6)]):
        cam = Camera.look_at(f"cam {i}", eye, (0.01, 0.02, 0.3), focal_px=901.123456789 + i, size=(1280, 720))
        K = cam.K.copy()
        K[0, 2] += 3.3 * i  # principal point off centre, and a skew-free fy != fx
        K[1, 1] *= 1.0001
        dist = np.array(DIST_14[:n_dist]) * (1 + 0.1 * i)
        cams.append(Camera(cam.name, K, dist, cam.R, cam.t, cam.size))
    return Rig(tuple(cams))


def assert_same_rig(a: Rig, b: Rig) -> None:
    assert a.names == b.names
    for x, y in zip(a, b):
        assert x.size == y.size
        np.testing.assert_array_equal(x.K, y.K)
        np.testing.assert_array_equal(x.dist, y.dist)
        np.testing.assert_allclose(x.R, y.R, rtol=0, atol=1e-12)
        np.testing.assert_allclose(x.t, y.t, rtol=1e-13, atol=1e-15)


# -- TOML ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("rotation", ["rodrigues", "matrix"])
@pytest.mark.parametrize("n_dist", [0, 5, 8, 14])
def test_toml_round_trip(tmp_path, rotation, n_dist):
    rig = make_rig(n_dist)
    path = tmp_path / "calibration.toml"
    write_rig_toml(rig, path, rotation=rotation)

    data = tomllib.loads(path.read_text())
    assert data["metadata"] == {"adjusted": False, "error": 0.0}
    assert data["cam_0"]["fisheye"] is False and data["cam_0"]["name"] == "cam 0"
    assert np.shape(data["cam_1"]["rotation"]) == ((3,) if rotation == "rodrigues" else (3, 3))
    assert len(data["cam_2"]["distortions"]) == n_dist

    back = read_rig(path)
    assert_same_rig(rig, back)
    np.testing.assert_array_equal(back[2].t, rig[2].t)  # translations exact, not just close


def test_toml_millimetres(tmp_path):
    rig = make_rig()
    path = tmp_path / "calibration.toml"
    write_rig_toml(rig, path, units="mm")
    data = tomllib.loads(path.read_text())
    np.testing.assert_allclose(data["cam_0"]["translation"], rig[0].t * 1000)

    assert_same_rig(rig, read_rig(path, units="mm"))
    # Read as metres, the cameras are 1000x too far (kilometres): refused, pointing at the units.
    with pytest.raises(CalibrationError, match="units='mm'"):
        read_rig(path)


@pytest.mark.parametrize("units", ["cm", "M", None])
def test_bad_units(tmp_path, units):
    path = tmp_path / "calibration.toml"
    write_rig_toml(make_rig(), path)
    with pytest.raises(CalibrationError, match="units"):
        read_rig(path, units=units)


TOML_HEADER = """\
CreationDate = 2023-05-06T11:12:27
[charuco]
columns = 4
"""


def toml_camera(key="cam_0", **overrides) -> str:
    fields = {
        "size": "[1280, 720]",
        "matrix": "[[900.0, 0.0, 640.0], [0.0, 901.0, 360.0], [0.0, 0.0, 1.0]]",
        "distortions": "[-0.3, 0.1, 0.001, -0.002, -0.004]",
        "rotation": "[0.1, -0.2, 0.3]",
        "translation": "[0.5, -0.1, 2.0]",
    }
    fields.update(overrides)
    body = "\n".join(f"{k} = {v}" for k, v in fields.items() if v is not None)
    return f"[{key}]\n{body}\n"


def test_toml_caliscope_conventions(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text(
        TOML_HEADER
        + toml_camera("cam_0", ignore="false")
        + toml_camera("cam_1", ignore="true", rotation=None)  # ignored cameras need not be complete
        + toml_camera("cam_2", name='"right"', fisheye="false")
        + "[capture_volume]\nstage = 2\n"
    )
    rig = read_rig(path)
    assert rig.names == ("cam_0", "right")
    np.testing.assert_array_equal(rig[0].dist, [-0.3, 0.1, 0.001, -0.002, -0.004])
    np.testing.assert_allclose(rig[0].R, cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))[0], atol=1e-15)


def test_real_caliscope_file():
    path = CALISCOPE / "calibration.toml"
    if not path.is_file():
        pytest.skip(f"caliscope sample rig not found at {path} (the repository's sibling shared/data/)")
    rig = read_rig(path)
    data = tomllib.loads(path.read_text())
    assert rig.names == ("cam_0", "cam_1", "cam_2", "cam_3")
    assert all(cam.size == (1280, 720) for cam in rig)
    assert rig["cam_0"].dist.size == 5
    assert rig["cam_0"].dist[4] == -0.0037489346582201062
    for cam in rig:
        np.testing.assert_array_equal(cam.K, data[cam.name]["matrix"])
        np.testing.assert_array_equal(cam.dist, data[cam.name]["distortions"])
        np.testing.assert_array_equal(cam.t, data[cam.name]["translation"])
        np.testing.assert_allclose(cam.R, data[cam.name]["rotation"], rtol=0, atol=1e-12)


# -- OpenCV FileStorage -----------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".json", ".xml"])
@pytest.mark.parametrize("n_dist", [0, 5, 14])
def test_opencv_round_trip(tmp_path, suffix, n_dist):
    rig = make_rig(n_dist)
    path = tmp_path / f"rig{suffix}"
    write_rig_opencv(rig, path)
    assert_same_rig(rig, read_rig(path))


def test_opencv_millimetres(tmp_path):
    rig = make_rig()
    path = tmp_path / "rig.yaml"
    write_rig_opencv(rig, path, units="mm")
    assert_same_rig(rig, read_rig(path, units="mm"))


def write_storage(path: Path, nodes: dict) -> Path:
    """Write ``nodes`` with cv2.FileStorage; a dict value becomes a map, a list of str a sequence."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    _write_nodes(fs, nodes)
    fs.release()
    return path


def _write_nodes(fs, nodes: dict) -> None:
    for key, value in nodes.items():
        if isinstance(value, dict):
            fs.startWriteStruct(key, cv2.FileNode_MAP)
            _write_nodes(fs, value)
            fs.endWriteStruct()
        elif isinstance(value, list):
            fs.startWriteStruct(key, cv2.FileNode_SEQ)
            for item in value:
                fs.write("", item)
            fs.endWriteStruct()
        else:
            fs.write(key, value)


def easymocap_files(tmp_path: Path, rig: Rig, names=("1", "2", "3")) -> tuple[Path, Path]:
    """EasyMocap's intri.yml / extri.yml for ``rig``, renamed to ``names``.

    Camera 1 has both R_ and Rot_ (as EasyMocap writes), camera 2 only R_ (Rodrigues), camera 3 only
    Rot_ and no H_/W_ image size.
    """
    intri, extri = {"names": list(names)}, {"names": list(names)}
    for i, (name, cam) in enumerate(zip(names, rig)):
        intri[f"K_{name}"] = cam.K
        intri[f"dist_{name}"] = cam.dist.reshape(1, -1) if i != 1 else cam.dist.reshape(-1, 1)
        if i != 2:
            intri[f"H_{name}"] = cam.size[1]
            intri[f"W_{name}"] = cam.size[0]
        if i != 2:
            extri[f"R_{name}"] = cv2.Rodrigues(cam.R)[0]
        if i != 1:
            extri[f"Rot_{name}"] = cam.R
        extri[f"T_{name}"] = cam.t.reshape(3, 1)
    return write_storage(tmp_path / "intri.yml", intri), write_storage(tmp_path / "extri.yml", extri)


def test_easymocap_intri_extri(tmp_path):
    rig = make_rig()
    intri, extri = easymocap_files(tmp_path, rig)
    back = read_rig(intri, extrinsics=extri)
    assert back.names == ("1", "2", "3")
    for x, y in zip(rig, back):
        np.testing.assert_array_equal(x.K, y.K)
        np.testing.assert_array_equal(x.dist, y.dist)
        np.testing.assert_allclose(x.R, y.R, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(x.t, y.t)
    assert back["1"].size == (1280, 720)
    cx, cy = rig[2].K[0, 2], rig[2].K[1, 2]
    assert back["3"].size == (round(2 * cx + 1), round(2 * cy + 1))  # no H_/W_: from the principal point


def test_easymocap_single_file(tmp_path):
    rig = make_rig()
    nodes = {"names": ["a", "b"]}
    for name, cam in zip("ab", rig):
        nodes.update({f"K_{name}": cam.K, f"dist_{name}": cam.dist.reshape(1, -1),
                      f"R_{name}": cv2.Rodrigues(cam.R)[0], f"T_{name}": cam.t.reshape(3, 1)})
    back = read_rig(write_storage(tmp_path / "camera.yaml", nodes))
    assert back.names == ("a", "b")
    np.testing.assert_allclose(back["b"].R, rig[1].R, rtol=0, atol=1e-12)


def test_camera_maps_aliases(tmp_path):
    cam = make_rig()[0]
    nodes = {
        "version": 3,
        "left": {
            "camera_matrix": cam.K,
            "distortion_coefficients": cam.dist,
            "rvec": cv2.Rodrigues(cam.R)[0],
            "tvec": cam.t * 1000,
            "image_width": 640,
            "image_height": 480,
        },
    }
    back = read_rig(write_storage(tmp_path / "stereo.json", nodes), units="mm")
    assert back.names == ("left",)
    assert back[0].size == (640, 480)
    np.testing.assert_allclose(back[0].t, cam.t, rtol=1e-15)
    np.testing.assert_array_equal(back[0].dist, cam.dist)


# -- bad files ---------------------------------------------------------------------------------------

# (camera table overrides, camera, field, words in the message)
TOML_BAD = {
    "matrix shape": (dict(matrix="[[900.0, 0.0, 640.0], [0.0, 901.0, 360.0]]"), "matrix", "(3, 3), got (2, 3)"),
    "matrix text": (dict(matrix='"K"'), "matrix", "numeric"),
    "matrix nan": (dict(matrix="[[nan, 0.0, 640.0], [0.0, 901.0, 360.0], [0.0, 0.0, 1.0]]"), "matrix", "finite"),
    "distortions text": (dict(distortions='[-0.3, "k2", 0.0, 0.0, 0.0]'), "distortions", "numeric"),
    "distortions 6": (dict(distortions="[0.1, 0.2, 0.0, 0.0, 0.0, 0.0]"), "distortions", "coefficients, got 6"),
    "distortions inf": (dict(distortions="[inf, 0.0, 0.0, 0.0, 0.0]"), "distortions", "finite"),
    "rotation missing": (dict(rotation=None), "rotation", "missing"),
    "rotation shape": (dict(rotation="[0.1, 0.2, 0.3, 0.4]"), "rotation", "shape (4,)"),
    "rotation nan": (dict(rotation="[0.1, nan, 0.3]"), "rotation", "finite"),
    "not a rotation": (dict(rotation="[[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]"), "rotation", "rotation matrix"),
    "reflection": (dict(rotation="[[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]"), "rotation", "rotation matrix"),
    "translation missing": (dict(translation=None), "translation", "missing"),
    "translation length": (dict(translation="[0.5, -0.1]"), "translation", "shape (3,)"),
    "translation text": (dict(translation='["x", 0.0, 1.0]'), "translation", "numeric"),
    "translation table": (dict(translation="{x = 1.0}"), "translation", "numeric"),
    "size missing": (dict(size=None), "size", "missing"),
    "size text": (dict(size='"1280x720"'), "size", "width, height"),
    "size negative": (dict(size="[1280, -720]"), "size", "positive"),
    "fisheye": (dict(fisheye="true"), "fisheye", "not supported"),
    "ignore not bool": (dict(ignore='"no"'), "ignore", "true or false"),
    "name not str": (dict(name="7"), "name", "string"),
}


def assert_one_line_error(excinfo, *words):
    message = str(excinfo.value)
    assert "\n" not in message, message
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"
    error = excinfo.value  # no chained KeyError/TypeError traceback behind it
    assert error.__cause__ is None and (error.__context__ is None or error.__suppress_context__)


@pytest.mark.parametrize("case", list(TOML_BAD), ids=list(TOML_BAD))
def test_bad_toml_camera(tmp_path, case):
    overrides, field, words = TOML_BAD[case]
    path = tmp_path / "calibration.toml"
    path.write_text(TOML_HEADER + toml_camera("cam_0") + toml_camera("cam_2", **overrides) + "[metadata]\nerror = 0.0\n")
    with pytest.raises(CalibrationError) as excinfo:
        read_rig(path)
    assert_one_line_error(excinfo, "calibration.toml: ", "camera 'cam_2'", f"field '{field}'", words)


def test_bad_toml_message_format(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text(toml_camera("cam_2", matrix="[[900.0, 0.0, 640.0], [0.0, 901.0, 360.0]]"))
    with pytest.raises(CalibrationError) as excinfo:
        read_rig(path)
    assert str(excinfo.value) == f"{path}: camera 'cam_2': field 'matrix' must have shape (3, 3), got (2, 3)"


# A table that looks like a camera (any camera key) but lacks a field, or has it misspelt: an
# error naming the camera and the field, never a camera dropped (which shifts the videos of
# `handgraph run` onto the wrong cameras, and blames the detections for the rig's fault).
INCOMPLETE_TOML = {
    "matrix missing": (dict(matrix=None), "matrix"),
    "matrix misspelt": (dict(matrix=None, matirx="[[900.0, 0.0, 640.0], [0.0, 901.0, 360.0], [0.0, 0.0, 1.0]]"), "matrix"),
    "only a name": (dict(size=None, matrix=None, distortions=None, rotation=None, translation=None, name='"cam_9"'), "matrix"),
    "only a translation": (dict(size=None, matrix=None, distortions=None, rotation=None), "matrix"),
}


@pytest.mark.parametrize("case", list(INCOMPLETE_TOML), ids=list(INCOMPLETE_TOML))
def test_incomplete_toml_camera_is_an_error(tmp_path, case):
    overrides, field = INCOMPLETE_TOML[case]
    path = tmp_path / "calibration.toml"
    path.write_text(TOML_HEADER + toml_camera("cam_0") + toml_camera("cam_2", **overrides) + toml_camera("cam_3"))
    with pytest.raises(CalibrationError) as excinfo:
        read_rig(path)
    camera = "cam_9" if case == "only a name" else "cam_2"
    assert_one_line_error(excinfo, "calibration.toml: ", f"camera '{camera}'", f"field '{field}' is missing")


def test_toml_tables_that_are_not_cameras_are_skipped(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text(
        TOML_HEADER  # caliscope's [charuco]
        + toml_camera("cam_0")
        + "[capture_volume]\nstage = 2\n[metadata]\nadjusted = false\nerror = 0.0\n"
        + "[board]\nrows = 5\ncolumns = 4\nunits = \"inch\"\n"
    )
    assert read_rig(path).names == ("cam_0",)


def test_opencv_map_with_misspelt_matrix_is_an_error(tmp_path):
    cam = make_rig()[0]
    good = _good_map(cam)
    misspelt = {"k": good["K"], "D": good["D"], "R": good["R"], "T": good["T"]}
    path = write_storage(tmp_path / "rig.yaml", {"version": 1, "board": {"rows": 5}, "cam_0": good, "cam_1": misspelt})
    with pytest.raises(CalibrationError) as excinfo:
        read_rig(path)
    assert_one_line_error(excinfo, "rig.yaml: ", "camera 'cam_1'", "field 'K' is missing")


def rewrite_storage(path: Path, names: list[str], drop_suffix: str | None = None) -> None:
    """Rewrite an EasyMocap file with another 'names' list, without the keys ending in drop_suffix."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    nodes: dict = {"names": names}
    for k in fs.root().keys():
        if k != "names" and not (drop_suffix and k.endswith(drop_suffix)):
            node = fs.getNode(k)
            nodes[k] = node.mat() if node.isMap() else int(node.real())
    fs.release()
    write_storage(path, nodes)


@pytest.mark.parametrize("which", ["intri", "extri"])
def test_easymocap_camera_missing_from_names_is_an_error(tmp_path, which):
    """Camera "3" left out of intri.yml's 'names', its keys still in one of the two files."""
    intri, extri = easymocap_files(tmp_path, make_rig())
    rewrite_storage(intri, ["1", "2"], drop_suffix=None if which == "intri" else "_3")
    with pytest.raises(CalibrationError) as excinfo:
        read_rig(intri, extrinsics=extri)
    key = "K_3" if which == "intri" else "Rot_3"
    assert_one_line_error(excinfo, f"{which}.yml: ", "camera '3'", f"field '{key}' is given but the camera is not in 'names'")


def _good_map(cam: Camera) -> dict:
    return {"K": cam.K, "D": cam.dist.reshape(1, -1), "R": cam.R, "T": cam.t.reshape(3, 1)}


# (node changes for camera "cam_1" in a per-camera-map file, field, words)
OPENCV_BAD = {
    "K missing": ({"K": None}, "K", "missing (also accepted: 'camera_matrix')"),  # D, R, T: a camera, never dropped
    "K shape": ({"K": np.eye(2)}, "K", "shape (3, 3), got (2, 2)"),
    "K text": ({"K": "eye"}, "K", "numeric"),
    "D missing": ({"D": None}, "D", "missing"),
    "D matrix": ({"D": np.zeros((2, 7))}, "D", "vector"),
    "D nan": ({"D": np.full((1, 5), np.nan)}, "D", "finite"),
    "R missing": ({"R": None}, "R", "missing (also accepted: 'rvec')"),
    "R not rotation": ({"R": np.diag([1.0, 1.0, 3.0])}, "R", "rotation matrix"),
    "T missing": ({"T": None}, "T", "missing"),
    "T shape": ({"T": np.zeros((2, 1))}, "T", "shape (3,)"),
    "T inf": ({"T": np.array([[0.0], [np.inf], [1.0]])}, "T", "finite"),
    "width only": ({"image_width": 1280}, "image_height", "missing ('image_width' is given)"),
    "size bad": ({"size": [1280]}, "size", "width, height"),
}


@pytest.mark.parametrize("case", list(OPENCV_BAD), ids=list(OPENCV_BAD))
@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_bad_opencv_camera(tmp_path, case, suffix):
    changes, field, words = OPENCV_BAD[case]
    rig = make_rig()
    bad = {k: v for k, v in {**_good_map(rig[1]), **changes}.items() if v is not None}
    path = write_storage(tmp_path / f"rig{suffix}", {"cam_0": _good_map(rig[0]), "cam_1": bad})
    with pytest.raises(CalibrationError) as excinfo:
        read_rig(path)
    assert_one_line_error(excinfo, f"rig{suffix}: ", "camera 'cam_1'", f"field '{field}'", words)


EASYMOCAP_BAD = {
    "K_2 missing": ("intri", "K_2", None, "intri.yml: ", "field 'K_2' is missing"),
    "T_3 missing": ("extri", "T_3", None, "extri.yml: ", "field 'T_3' is missing"),
    "Rot_3 missing": ("extri", "Rot_3", None, "extri.yml: ", "field 'Rot_3' is missing (also accepted: 'R_3')"),
    "R_2 shape": ("extri", "R_2", np.zeros((4, 1)), "extri.yml: ", "field 'R_2' must be a Rodrigues vector"),
    "Rot_1 not rotation": ("extri", "Rot_1", 2 * np.eye(3), "extri.yml: ", "field 'Rot_1' is not a proper rotation"),
    "dist_1 length": ("intri", "dist_1", np.zeros((1, 3)), "intri.yml: ", "field 'dist_1' must have one of"),
    "K_3 not K": ("intri", "K_3", np.ones((3, 3)), "intri.yml: ", "field 'K_3' must be [[fx, s, cx]"),
}


@pytest.mark.parametrize("case", list(EASYMOCAP_BAD), ids=list(EASYMOCAP_BAD))
def test_bad_easymocap(tmp_path, case):
    which, key, value, file, words = EASYMOCAP_BAD[case]
    intri, extri = easymocap_files(tmp_path, make_rig())
    # Rewrite one file with the key removed or replaced.
    target = intri if which == "intri" else extri
    fs = cv2.FileStorage(str(target), cv2.FILE_STORAGE_READ)
    nodes = {"names": [fs.getNode("names").at(i).string() for i in range(fs.getNode("names").size())]}
    for k in fs.root().keys():
        node = fs.getNode(k)
        if k != "names":
            nodes[k] = node.mat() if node.isMap() else int(node.real())
    fs.release()
    if value is None:
        del nodes[key]
    else:
        nodes[key] = value
    write_storage(target, nodes)
    with pytest.raises(CalibrationError) as excinfo:
        read_rig(intri, extrinsics=extri)
    camera = key.rsplit("_", 1)[1]
    assert_one_line_error(excinfo, file, f"camera '{camera}'", words)


def test_bad_files(tmp_path):
    """File-level problems: one line, naming the file."""
    cases = []

    missing = tmp_path / "nowhere.toml"
    cases.append((missing, {}, ["nowhere.toml", "no such file"]))

    syntax = tmp_path / "syntax.toml"
    syntax.write_text("[cam_0]\nmatrix = [1, 2,\nsize = 3\n")
    cases.append((syntax, {}, ["syntax.toml", "TOML syntax error", "line 3"]))

    empty = tmp_path / "empty.toml"
    empty.write_text(TOML_HEADER + "[metadata]\nerror = 0.0\n")
    cases.append((empty, {}, ["empty.toml", "no cameras"]))

    all_ignored = tmp_path / "ignored.toml"
    all_ignored.write_text(toml_camera("cam_0", ignore="true"))
    cases.append((all_ignored, {}, ["ignored.toml", "no cameras"]))

    duplicate = tmp_path / "duplicate.toml"
    duplicate.write_text(toml_camera("cam_0", name='"a"') + toml_camera("cam_1", name='"a"'))
    cases.append((duplicate, {}, ["duplicate.toml", "unique", "'a'"]))

    fisheye_toml = tmp_path / "pose2sim.toml"
    fisheye_toml.write_text(toml_camera("int_cam01_img", name='"cam01"', fisheye="true"))
    cases.append((fisheye_toml, {}, ["pose2sim.toml", "camera 'cam01'", "field 'fisheye'"]))

    yaml_syntax = tmp_path / "syntax.yaml"
    yaml_syntax.write_text("%YAML:1.0\n---\ncam_0:\n   K: [1, 2\n   x: : 3\n")
    cases.append((yaml_syntax, {}, ["syntax.yaml", "line 5"]))

    yaml_empty = tmp_path / "blank.yml"
    yaml_empty.write_text("")
    cases.append((yaml_empty, {}, ["blank.yml", "empty"]))

    no_cams_yaml = write_storage(tmp_path / "nocams.yaml", {"version": 1, "board": {"rows": 5}})
    cases.append((no_cams_yaml, {}, ["nocams.yaml", "no cameras"]))

    wrong_ext = tmp_path / "rig.txt"
    wrong_ext.write_text("")
    cases.append((wrong_ext, {}, ["rig.txt", "extension"]))

    toml_with_extri = tmp_path / "calibration.toml"
    toml_with_extri.write_text(toml_camera())
    cases.append((toml_with_extri, {"extrinsics": tmp_path / "extri.yml"}, ["calibration.toml", "extrinsics"]))

    maps = tmp_path / "maps.yaml"
    write_rig_opencv(make_rig(), maps)
    cases.append((maps, {"extrinsics": maps}, ["maps.yaml", "EasyMocap"]))

    missing_extri = tmp_path / "intri.yml"
    easymocap_files(tmp_path, make_rig())
    cases.append((missing_extri, {"extrinsics": tmp_path / "gone.yml"}, ["gone.yml", "no such file"]))

    for path, kwargs, words in cases:
        with pytest.raises(CalibrationError) as excinfo:
            read_rig(path, **kwargs)
        assert_one_line_error(excinfo, *words)


def test_writer_arguments(tmp_path):
    rig = make_rig()
    with pytest.raises(ValueError, match="rotation"):
        write_rig_toml(rig, tmp_path / "a.toml", rotation="quaternion")
    with pytest.raises(ValueError, match="extension"):
        write_rig_opencv(rig, tmp_path / "a.toml")
