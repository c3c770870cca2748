"""Read and write camera rig calibration files.

Formats, chosen by the file extension:

- ``.toml``: the anipose / Pose2Sim / caliscope layout, one table per camera (``[cam_0]``, ...)
  with ``name``, ``size`` [width, height], ``matrix`` (3x3 K), ``distortions``, ``rotation``
  (a Rodrigues vector of 3 or a 3x3 matrix) and ``translation``. A table is a camera if it has
  any of these six keys (:data:`TOML_CAMERA_KEYS`), and then it must have them all but ``name``
  (a misspelt key is an error naming the camera and the missing field, never a dropped camera);
  other tables (caliscope's ``charuco``, ``capture_volume``, anipose's ``metadata``) and
  top-level values are skipped. caliscope cameras with ``ignore = true`` are skipped;
  ``fisheye = true`` is refused (only the pinhole model is supported).
- ``.yaml``, ``.yml``, ``.json``, ``.xml``: OpenCV FileStorage, in one of two layouts:

  * EasyMocap: a ``names`` sequence, and per camera ``K_<name>``, ``dist_<name>``, ``Rot_<name>``
    (3x3) or ``R_<name>`` (Rodrigues), ``T_<name>`` and optionally ``H_<name>``/``W_<name>``.
    Intrinsics and extrinsics may be split over two files (EasyMocap's intri.yml and extri.yml):
    ``read_rig("intri.yml", extrinsics="extri.yml")``.
  * One map per camera: top-level ``<key>: {K, D, R, T, size}``; also accepted are
    ``camera_matrix`` for K, ``dist``/``distortion``/``distortion_coefficients`` for D, ``rvec``
    (Rodrigues) for R, ``t``/``tvec`` for T and ``image_width``/``image_height`` for size. The
    camera name is the map's ``name`` if present, else its key. A map with any of these keys is a
    camera and must have K, D, R and T; other maps are skipped.

  In the EasyMocap layout, a ``K_``/``dist_``/``Rot_``/``R_``/``T_``/``H_``/``W_`` key of a
  camera missing from ``names`` is an error (a camera left out of the list is not dropped).

  Where a FileStorage file gives no image size, the size is taken as
  ``(round(2 * cx + 1), round(2 * cy + 1))``, i.e. the principal point is assumed centred.

Conventions (those of :mod:`handgraph.estimators.camera`): world -> camera ``x_cam = R @ X + t``,
translations in metres (``units="mm"`` reads a rig measured in millimetres and divides by
1000), distortion coefficients in OpenCV order, kept exactly as the file gives them.

Every problem with a file raises one :class:`CalibrationError` whose one-line message names the
file, the camera and the field, e.g.
``calibration.toml: camera 'cam_2': field 'matrix' must have shape (3, 3), got (2, 3)``.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from ..camera import CalibrationError, Camera, Rig
from .atomic import atomic_open, atomic_path

__all__ = ["read_rig", "write_rig_toml", "write_rig_opencv"]

TOML_SUFFIXES = (".toml",)
OPENCV_SUFFIXES = (".yaml", ".yml", ".json", ".xml")
UNITS = {"m": 1.0, "mm": 1000.0}  # file units per metre
ROTATION_FORMATS = ("rodrigues", "matrix")

# A TOML table with any of these keys is a camera (anipose / Pose2Sim / caliscope).
TOML_CAMERA_KEYS = ("name", "size", "matrix", "distortions", "rotation", "translation")

# Per-camera-map layout: Camera field -> accepted keys, first present wins.
_MAP_FIELDS = {
    "matrix": ("K", "camera_matrix"),
    "distortions": ("D", "dist", "distortion", "distortion_coefficients"),
    "rotation": ("R", "rvec"),
    "translation": ("T", "t", "tvec"),
}
# A map with any of these keys is a camera ("name" alone is not: other maps may have one).
_MAP_CAMERA_KEYS = frozenset(key for keys in _MAP_FIELDS.values() for key in keys) | {"size", "image_width", "image_height"}
# EasyMocap's per-camera keys are <prefix><name>.
_EASYMOCAP_PREFIXES = ("K_", "dist_", "Rot_", "R_", "T_", "H_", "W_")


@dataclass(frozen=True)
class _Field:
    """A value read from a file, with where it came from (for error messages)."""

    value: object
    file: Path
    key: str


@dataclass(frozen=True)
class _RawCamera:
    """One camera as read, before validation. ``fields`` is keyed by Camera's field names."""

    name: str
    fields: dict  # "matrix" | "distortions" | "rotation" | "translation" | "size" -> _Field or None
    file: Path


# -- public API ------------------------------------------------------------------------------


def read_rig(path: str | os.PathLike, units: str = "m", *, extrinsics: str | os.PathLike | None = None) -> Rig:
    """Read a rig from a TOML or OpenCV FileStorage calibration file; see the module docstring.

    units: "m" or "mm", the unit of the file's translations (the Rig is always in metres).
    extrinsics: an EasyMocap extri.yml to merge with ``path`` as intri.yml (FileStorage only).
    Cameras keep the file's order. Raises CalibrationError for any problem with the file(s).
    """
    path = Path(path)
    scale = _units_scale(units)
    suffix = path.suffix.lower()
    if suffix in TOML_SUFFIXES:
        if extrinsics is not None:
            raise CalibrationError(f"{path}: extrinsics= is only for OpenCV FileStorage files (EasyMocap)")
        raws = _read_toml(path)
    elif suffix in OPENCV_SUFFIXES:
        raws = _read_opencv(path, None if extrinsics is None else Path(extrinsics))
    else:
        raise CalibrationError(f"{path}: unsupported extension {path.suffix!r}, expected one of {TOML_SUFFIXES + OPENCV_SUFFIXES}")
    if not raws:
        raise CalibrationError(f"{path}: no cameras found")
    cameras = [_build_camera(raw, scale) for raw in raws]
    try:
        return Rig(tuple(cameras))
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from None


def write_rig_toml(rig: Rig, path: str | os.PathLike, rotation: str = "rodrigues", *, units: str = "m") -> None:
    """Write the anipose / Pose2Sim TOML layout: ``[cam_0]``, ... and ``[metadata]``.

    rotation: "rodrigues" (a vector of 3, as anipose and Pose2Sim write) or "matrix" (3x3).
    units: "m" or "mm" for the written translations.
    """
    if rotation not in ROTATION_FORMATS:
        raise ValueError(f"rotation must be one of {ROTATION_FORMATS}, got {rotation!r}")
    scale = _units_scale(units)
    document = {}
    for i, cam in enumerate(rig):
        rot = cv2.Rodrigues(cam.R)[0].reshape(3) if rotation == "rodrigues" else cam.R
        document[f"cam_{i}"] = {
            "name": cam.name,
            "size": [int(cam.size[0]), int(cam.size[1])],
            "matrix": cam.K.tolist(),
            "distortions": cam.dist.tolist(),
            "rotation": rot.tolist(),
            "translation": (cam.t * scale).tolist(),
            "fisheye": False,
        }
    document["metadata"] = {"adjusted": False, "error": 0.0}
    with atomic_open(path, "wb") as f:
        tomli_w.dump(document, f)


def write_rig_opencv(rig: Rig, path: str | os.PathLike, *, units: str = "m") -> None:
    """Write an OpenCV FileStorage file (.yaml/.yml/.json/.xml by extension), one map per camera.

    Each camera is ``cam_<i>: {name, K, D (1xN), R (3x3), T (3x1), size [w, h]}``.
    """
    path = Path(path)
    if path.suffix.lower() not in OPENCV_SUFFIXES:
        raise ValueError(f"{path}: extension must be one of {OPENCV_SUFFIXES}")
    scale = _units_scale(units)
    with atomic_path(path) as temporary:
        _write_storage(rig, temporary, scale)


def _write_storage(rig: Rig, path: Path, scale: float) -> None:
    """The FileStorage layout of :func:`write_rig_opencv`, written to ``path`` by OpenCV itself."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise OSError(f"{path}: cannot open for writing")
    try:
        for i, cam in enumerate(rig):
            fs.startWriteStruct(f"cam_{i}", cv2.FileNode_MAP)
            fs.write("name", cam.name)
            fs.write("K", cam.K)
            fs.write("D", cam.dist.reshape(1, -1))
            fs.write("R", cam.R)
            fs.write("T", (cam.t * scale).reshape(3, 1))
            fs.startWriteStruct("size", cv2.FileNode_SEQ | cv2.FileNode_FLOW)
            for v in cam.size:
                fs.write("", int(v))
            fs.endWriteStruct()
            fs.endWriteStruct()
    finally:
        fs.release()


# -- building cameras --------------------------------------------------------------------------


def _units_scale(units: str) -> float:
    try:
        return UNITS[units]
    except (KeyError, TypeError):
        raise CalibrationError(f"units must be one of {tuple(UNITS)}, got {units!r}") from None


def _fail(raw: _RawCamera, field: _Field, message: str) -> CalibrationError:
    return CalibrationError(f"{field.file}: camera {raw.name!r}: field {field.key!r} {message}")


def _numeric(raw: _RawCamera, field: _Field) -> np.ndarray:
    try:
        return np.asarray(field.value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(raw, field, f"must be numeric, got {_short(field.value)}") from None


def _rotation_matrix(raw: _RawCamera, field: _Field) -> np.ndarray:
    """A Rodrigues vector (3, 3x1 or 1x3) or a 3x3 matrix -> 3x3 matrix, decided by shape."""
    value = _numeric(raw, field)
    if value.shape == (3, 3):
        return value  # Camera checks it is finite and a rotation
    if value.size == 3 and value.ndim <= 2:
        if not np.all(np.isfinite(value)):
            raise _fail(raw, field, "must be finite")
        return cv2.Rodrigues(value.reshape(3, 1))[0]
    raise _fail(raw, field, f"must be a Rodrigues vector of 3 or a 3x3 matrix, got shape {value.shape}")


def _distortions(raw: _RawCamera, field: _Field) -> np.ndarray:
    value = _numeric(raw, field)
    if value.size and sum(n != 1 for n in value.shape) > 1:
        raise _fail(raw, field, f"must be a vector (1xN or Nx1), got shape {value.shape}")
    return value.reshape(-1)  # Camera checks the length and finiteness


def _size(K_field: _Field, field: _Field | None):
    """[width, height] as given, or from the principal point when the file has none."""
    if field is not None:
        value = field.value
        return np.asarray(value).reshape(-1).tolist() if isinstance(value, np.ndarray) else value
    try:
        K = np.asarray(K_field.value, dtype=np.float64)
        return (round(2 * K[0, 2] + 1), round(2 * K[1, 2] + 1))
    except (TypeError, ValueError, IndexError, OverflowError):
        return None  # K is invalid: Camera reports the matrix before the size


def _build_camera(raw: _RawCamera, scale: float) -> Camera:
    f = raw.fields
    K = f["matrix"].value
    dist = _distortions(raw, f["distortions"])
    R = _rotation_matrix(raw, f["rotation"])
    t = _numeric(raw, f["translation"]) / scale
    size = _size(f["matrix"], f.get("size"))
    try:
        return Camera(raw.name, K, dist, R, t, size)
    except CalibrationError as exc:
        raise _locate(raw, exc) from None


def _locate(raw: _RawCamera, exc: CalibrationError) -> CalibrationError:
    """Prefix Camera's message with the file, and name the file's key for the field."""
    message = " ".join(str(exc).split())
    for camera_field, field in raw.fields.items():
        token = f"field {camera_field!r}"
        if field is not None and token in message:
            return CalibrationError(f"{field.file}: {message.replace(token, f'field {field.key!r}')}")
    return CalibrationError(f"{raw.file}: {message}")


def _short(value, limit: int = 60) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


# -- TOML ----------------------------------------------------------------------------------


def _check_file(path: Path) -> None:
    if not path.exists():
        raise CalibrationError(f"{path}: no such file")
    if not path.is_file():
        raise CalibrationError(f"{path}: not a file")


def _load_toml(path: Path) -> dict:
    _check_file(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{path}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError:
        raise CalibrationError(f"{path}: not UTF-8 text") from None
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read: {exc.strerror}") from None


def _toml_flag(path: Path, name: str, table: dict, key: str) -> bool:
    value = table.get(key, False)
    if not isinstance(value, bool):
        raise CalibrationError(f"{path}: camera {name!r}: field {key!r} must be true or false, got {_short(value)}")
    return value


def _read_toml(path: Path) -> list[_RawCamera]:
    raws = []
    for key, table in _load_toml(path).items():
        if not isinstance(table, dict) or not any(k in table for k in TOML_CAMERA_KEYS):
            continue
        name = table.get("name", key)
        if not isinstance(name, str):
            raise CalibrationError(f"{path}: camera {key!r}: field 'name' must be a string, got {_short(name)}")
        if _toml_flag(path, name, table, "ignore"):
            continue
        if _toml_flag(path, name, table, "fisheye"):
            raise CalibrationError(f"{path}: camera {name!r}: field 'fisheye' is true; the fisheye model is not supported")
        fields = {}
        for field in ("matrix", "distortions", "rotation", "translation", "size"):
            if field not in table:
                raise CalibrationError(f"{path}: camera {name!r}: field {field!r} is missing (the table has {', '.join(table)})")
            fields[field] = _Field(table[field], path, field)
        raws.append(_RawCamera(name, fields, path))
    return raws


# -- OpenCV FileStorage --------------------------------------------------------------------------


def _open_storage(path: Path) -> cv2.FileStorage:
    _check_file(path)
    if path.stat().st_size == 0:
        raise CalibrationError(f"{path}: file is empty")
    fs = cv2.FileStorage()
    try:
        opened = fs.open(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CalibrationError(f"{path}: {_cv_parse_message(exc)}") from None
    if not opened:
        raise CalibrationError(f"{path}: cannot open as an OpenCV FileStorage file")
    return fs


def _cv_parse_message(exc: cv2.error) -> str:
    # OpenCV's parser puts "<file>(<line>): <reason>" where the function name usually goes.
    match = re.search(r"\((\d+)\): (.+)$", str(getattr(exc, "func", "")).strip())
    if match:
        return f"syntax error at line {match.group(1)}: {match.group(2)}"
    return f"cannot parse as an OpenCV FileStorage file ({' '.join(str(exc.err).split())})"


def _node_value(node: cv2.FileNode):
    """A FileNode -> float, str, list (sequence), ndarray (opencv-matrix) or None (missing)."""
    if node.empty() or node.isNone():
        return None
    if node.isInt() or node.isReal():
        return node.real()
    if node.isString():
        return node.string()
    if node.isSeq():
        return [_node_value(node.at(i)) for i in range(node.size())]
    if node.isMap() and "data" in node.keys() and ("rows" in node.keys() or "sizes" in node.keys()):
        return _matrix_value(node)
    if node.isMap():
        return {k: _node_value(node.getNode(k)) for k in node.keys()}
    return None


def _matrix_value(node: cv2.FileNode):
    """An opencv-matrix or opencv-nd-matrix node -> ndarray (a dict if OpenCV cannot read it)."""
    try:
        mat = node.mat()
    except cv2.error:
        mat = None
    if mat is not None:
        return np.asarray(mat, dtype=np.float64)
    if node.getNode("data").size() == 0:  # OpenCV reads an empty matrix as None
        return np.zeros((0,))
    return {k: _node_value(node.getNode(k)) for k in node.keys()}


def _read_opencv(path: Path, extrinsics: Path | None) -> list[_RawCamera]:
    intri = _open_storage(path)
    try:
        if not intri.getNode("names").empty():
            extri = intri if extrinsics is None else _open_storage(extrinsics)
            try:
                return _read_easymocap(path, intri, extrinsics if extrinsics is not None else path, extri)
            finally:
                extri.release()
        if extrinsics is not None:
            raise CalibrationError(f"{path}: extrinsics= needs the EasyMocap layout (a 'names' sequence)")
        return _read_camera_maps(path, intri)
    finally:
        intri.release()


def _names(path: Path, fs: cv2.FileStorage) -> list[str]:
    node = fs.getNode("names")
    if not node.isSeq():
        raise CalibrationError(f"{path}: field 'names' must be a sequence of camera names")
    names = []
    for i in range(node.size()):
        item = node.at(i)
        if item.isString():
            names.append(item.string())
        elif item.isInt():
            names.append(str(int(item.real())))
        else:
            raise CalibrationError(f"{path}: field 'names' item {i} must be a string")
    return names


def _lookup(fs: cv2.FileStorage, file: Path, name: str, *keys: str, required: bool = True) -> _Field | None:
    """The first of ``keys`` present in ``fs``, as a _Field."""
    for key in keys:
        value = _node_value(fs.getNode(key))
        if value is not None:
            return _Field(value, file, key)
    if required:
        raise _missing(file, name, keys)
    return None


def _missing(file: Path, name: str, keys) -> CalibrationError:
    also = f" (also accepted: {', '.join(map(repr, keys[1:]))})" if len(keys) > 1 else ""
    return CalibrationError(f"{file}: camera {name!r}: field {keys[0]!r} is missing{also}")


def _read_easymocap(path: Path, intri: cv2.FileStorage, extri_path: Path, extri: cv2.FileStorage) -> list[_RawCamera]:
    """Rot_<name> (3x3) is preferred over R_<name> (Rodrigues) when a file has both, as EasyMocap writes."""
    names = _names(path, intri)
    _check_listed(path, intri, names)
    if extri is not intri:
        _check_listed(extri_path, extri, names)
    raws = []
    for name in names:
        fields = {
            "matrix": _lookup(intri, path, name, f"K_{name}"),
            "distortions": _lookup(intri, path, name, f"dist_{name}"),
            "rotation": _lookup(extri, extri_path, name, f"Rot_{name}", f"R_{name}"),
            "translation": _lookup(extri, extri_path, name, f"T_{name}"),
        }
        width = _lookup(intri, path, name, f"W_{name}", required=False)
        height = _lookup(intri, path, name, f"H_{name}", required=False)
        fields["size"] = _pair_size(name, width, height, path, f"W_{name}", f"H_{name}")
        raws.append(_RawCamera(name, fields, path))
    return raws


def _check_listed(path: Path, fs: cv2.FileStorage, names: list[str]) -> None:
    """Refuse a camera's key (K_<name>, ...) whose camera is not in 'names'."""
    for key in fs.root().keys():
        prefix = next((p for p in _EASYMOCAP_PREFIXES if key.startswith(p)), None)
        if prefix is not None and key[len(prefix) :] not in names:
            raise CalibrationError(
                f"{path}: camera {key[len(prefix):]!r}: field {key!r} is given but the camera is not in 'names' ({', '.join(names)})"
            )


def _pair_size(name: str, width: _Field | None, height: _Field | None, path: Path, w_key: str, h_key: str):
    """Separate width and height fields -> one size field (None when both are absent)."""
    if width is None and height is None:
        return None
    if width is None or height is None:
        missing, given = (w_key, h_key) if width is None else (h_key, w_key)
        raise CalibrationError(f"{path}: camera {name!r}: field {missing!r} is missing ({given!r} is given)")
    return _Field((width.value, height.value), path, f"{w_key}/{h_key}")


def _read_camera_maps(path: Path, fs: cv2.FileStorage) -> list[_RawCamera]:
    raws = []
    root = fs.root()
    for key in root.keys():
        node = root.getNode(key)
        if not node.isMap() or not _MAP_CAMERA_KEYS & set(node.keys()):
            continue
        values = {k: _node_value(node.getNode(k)) for k in node.keys()}
        name = values.get("name", key)
        if not isinstance(name, str):
            raise CalibrationError(f"{path}: camera {key!r}: field 'name' must be a string, got {_short(name)}")
        fields = {}
        for field, aliases in _MAP_FIELDS.items():
            present = [k for k in aliases if values.get(k) is not None]
            if not present:
                raise _missing(path, name, aliases)
            fields[field] = _Field(values[present[0]], path, present[0])
        if values.get("size") is not None:
            fields["size"] = _Field(values["size"], path, "size")
        else:
            width, height = (
                None if values.get(k) is None else _Field(values[k], path, k) for k in ("image_width", "image_height")
            )
            fields["size"] = _pair_size(name, width, height, path, "image_width", "image_height")
        raws.append(_RawCamera(name, fields, path))
    return raws
