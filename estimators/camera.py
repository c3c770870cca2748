"""Cameras and rigs in the OpenCV convention.

World -> camera is ``x_cam = R @ X + t``; pixel (0, 0) is the centre of the top-left pixel. Lens
distortion is OpenCV's full model (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tx, ty]]]]).
GTSAM's Cal3DS2 has no k3, so the estimators undistort each observation once
(:meth:`Camera.undistort_points`) and work with undistorted pinhole cameras from then on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import cv2
import numpy as np

# OpenCV's accepted distortion vector lengths, in coefficient order.
DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tx", "ty")

# cv2.undistortPoints' default (5 fixed iterations) leaves up to 2 px of error at the corners of
# a 1280x720 image with k1 = -0.34 (measured on the caliscope rig); 100 iterations converge to
# 1e-12 px.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


# What a real camera can be; anything beyond is a unit or a typing mistake, and beyond it the
# solver breaks (fx = fy = 1e300, a skew of 1e12 or a translation of 1e300 make GTSAM's
# factorisation fail with IndeterminantLinearSystem). The bounds:
# - image sides up to 100000 px: 8K is 7680, a gigapixel mosaic 40000;
MAX_IMAGE_SIDE = 100_000
# - focal lengths from 0.05 to 100 image sides: a 220 degree fisheye has f ~ 0.26 x its width,
#   100 x is a 0.6 degree telephoto;
FOCAL_RANGE = (0.05, 100.0)
# - skew at most fx (the pixel axes 45 degrees apart): real sensors have none;
# - the principal point within one image size beyond each edge (a crop moves it off centre,
#   never further than the image it was cut from);
PRINCIPAL_POINT_MARGIN = 1.0
# - translations within 1 km of the world origin: a rig in millimetres is read with
#   units="mm" and divided before it gets here, so 1000 is a rig in mm read as metres;
MAX_TRANSLATION_M = 1000.0
# - detections: a little outside the image happens (distortion, a hand cut by the edge); a
#   pixel more than FAR_OUTSIDE_IMAGE image sizes from the image's centre is a broken detector
#   or client, and would only poison the DLT (see far_outside_image);
FAR_OUTSIDE_IMAGE = 1.5
# - distortion coefficients within 1e4: rational-model fits reach tens to hundreds; 1e300
#   makes undistorted pixels overflow.
MAX_DISTORTION = 1e4


class CalibrationError(ValueError):
    """A camera or rig description is invalid; the message names the camera and the field.

    ``camera`` and ``field`` (the calibration file's key: matrix, distortions, rotation,
    translation, size, name) say which, where there is one (the service turns them into a
    field path).
    """

    def __init__(self, message: str, camera: str | None = None, field: str | None = None):
        super().__init__(message)
        self.camera = camera
        self.field = field


def far_outside_image(pixels, size: tuple[int, int] = (MAX_IMAGE_SIDE, MAX_IMAGE_SIDE)) -> np.ndarray:
    """[..., 2] pixels -> [...] True where a pixel is more than FAR_OUTSIDE_IMAGE image sizes
    from the centre of a ``size`` = (width, height) image (infinity is; NaN, missing, is not).

    The service holds each detection to its camera's image; a file read without image sizes is
    held to the largest image a camera may have (the default).
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    width, height = size
    return (np.abs(pixels[..., 0] - width / 2) > FAR_OUTSIDE_IMAGE * width) | (
        np.abs(pixels[..., 1] - height / 2) > FAR_OUTSIDE_IMAGE * height
    )


def _short(value, limit: int = 60) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _invalid(camera: str, field_name: str, expected: str) -> CalibrationError:
    return CalibrationError(f"camera {camera!r}: field {field_name!r} {expected}", camera=camera, field=field_name)


def _as_matrix(value, shape, camera: str, field_name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise _invalid(camera, field_name, f"must be numeric, got {_short(value)}") from None
    if array.shape != shape:
        raise _invalid(camera, field_name, f"must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise _invalid(camera, field_name, "must be finite")
    return array


def _check_intrinsics(camera: str, K: np.ndarray, width: int, height: int) -> None:
    """K within the ranges above for a width x height image; the first problem raises."""
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    low, high = FOCAL_RANGE
    side = max(width, height)  # a 16:9 image's fy is measured against its width too
    for name, f in (("fx", fx), ("fy", fy)):
        if not low * side <= f <= high * side:
            raise _invalid(camera, "matrix", f"{name} = {f:.6g} px is not within [{low}, {high}] x the image's larger side ({side} px)")
    if abs(s) > fx:
        raise _invalid(camera, "matrix", f"skew = {s:.6g} px must be at most fx = {fx:.6g} px in size")
    m = PRINCIPAL_POINT_MARGIN
    for name, c, side in (("cx", cx, width), ("cy", cy, height)):
        if not -m * side <= c <= (1 + m) * side:
            raise _invalid(camera, "matrix", f"{name} = {c:.6g} px is more than {m:g} image size outside the {width}x{height} image")


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    K: [3, 3] intrinsics. dist: [D] OpenCV distortion, D in (0, 4, 5, 8, 12, 14).
    R: [3, 3] rotation world -> camera. t: [3] translation in metres. size: (width, height) px.
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]

    def __post_init__(self):
        name = str(self.name)
        if not name:
            raise CalibrationError("camera name must not be empty", field="name")
        K = _as_matrix(self.K, (3, 3), name, "matrix")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
            raise _invalid(name, "matrix", "must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        dist = _as_matrix(np.asarray(self.dist).reshape(-1), (np.size(self.dist),), name, "distortions")
        if dist.size not in DISTORTION_LENGTHS:
            raise _invalid(name, "distortions", f"must have one of {DISTORTION_LENGTHS} coefficients, got {dist.size}")
        if np.any(np.abs(dist) > MAX_DISTORTION):
            raise _invalid(name, "distortions", f"must be within +-{MAX_DISTORTION:g}, got {np.abs(dist).max():.6g}")
        R = _as_matrix(self.R, (3, 3), name, "rotation")
        # (A rotation's entries are within [-1, 1]: checked first, R R^T of 1e300 overflows.)
        if np.abs(R).max() > 1 + 1e-5 or not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
            raise _invalid(name, "rotation", "is not a proper rotation matrix")
        # Re-orthonormalise: calibration files round to ~16 digits, GTSAM's Rot3 expects exact.
        u, _, vt = np.linalg.svd(R)
        R = u @ vt
        t = _as_matrix(np.asarray(self.t, dtype=np.float64).reshape(-1), (3,), name, "translation")
        if np.abs(t).max() > MAX_TRANSLATION_M or np.linalg.norm(t) > MAX_TRANSLATION_M:
            raise _invalid(
                name, "translation",
                f"must be within {MAX_TRANSLATION_M:g} m of the origin, got {_short(t.tolist())} (a rig in millimetres needs units='mm')",
            )
        try:
            width, height = (int(v) for v in self.size)
        except (TypeError, ValueError, OverflowError):
            raise _invalid(name, "size", "must be [width, height]") from None
        if width <= 0 or height <= 0:
            raise _invalid(name, "size", f"must be positive, got {_short(self.size)}")
        if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE:
            raise _invalid(name, "size", f"must be at most {MAX_IMAGE_SIDE} px a side, got {_short(self.size)}")
        _check_intrinsics(name, K, width, height)
        for attr, value in (("name", name), ("K", K), ("dist", dist), ("R", R), ("t", t), ("size", (width, height))):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, attr, value)

    # -- geometry ---------------------------------------------------------------------------

    @property
    def center(self) -> np.ndarray:
        """[3] camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def projection_matrix(self) -> np.ndarray:
        """[3, 4] undistorted pinhole projection K [R | t]."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def has_distortion(self) -> bool:
        return bool(self.dist.size and np.any(self.dist != 0))

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """[..., 3] world points -> [..., 3] camera coordinates."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> np.ndarray:
        """[..., 3] world points -> [..., 2] distorted pixels; NaN in, NaN out.

        Points behind the camera project to NaN rather than to a mirrored pixel.
        """
        points = np.asarray(points, dtype=np.float64)
        flat = points.reshape(-1, 3)
        out = np.full((flat.shape[0], 2), np.nan)
        cam = self.to_camera(flat)
        ok = np.all(np.isfinite(flat), axis=1) & (cam[:, 2] > 1e-9)
        if np.any(ok):
            if self.has_distortion:
                rvec, _ = cv2.Rodrigues(self.R)
                pix, _ = cv2.projectPoints(flat[ok].reshape(-1, 1, 3), rvec, self.t, self.K, self.dist)
                out[ok] = pix.reshape(-1, 2)
            else:
                out[ok] = _pinhole(self.K, cam[ok])
        return out.reshape(points.shape[:-1] + (2,))

    def project_undistorted(self, points: np.ndarray) -> np.ndarray:
        """[..., 3] world points -> [..., 2] undistorted pinhole pixels (NaN behind the camera)."""
        points = np.asarray(points, dtype=np.float64)
        cam = self.to_camera(points)
        with np.errstate(invalid="ignore", divide="ignore"):
            pix = _pinhole(self.K, cam)
        pix[cam[..., 2] <= 1e-9] = np.nan
        return pix

    def undistort_points(self, pixels: np.ndarray) -> np.ndarray:
        """[..., 2] distorted pixels -> [..., 2] undistorted pixels in the same K; NaN preserved."""
        pixels = np.asarray(pixels, dtype=np.float64)
        if not self.has_distortion:
            return pixels.copy()
        flat = pixels.reshape(-1, 2)
        out = np.full_like(flat, np.nan)
        ok = np.all(np.isfinite(flat), axis=1)
        if np.any(ok):
            und = cv2.undistortPoints(flat[ok].reshape(-1, 1, 2), self.K, self.dist, None, None, self.K, _UNDISTORT_CRITERIA)
            out[ok] = und.reshape(-1, 2)
        return out.reshape(pixels.shape)

    def with_name(self, name: str) -> "Camera":
        return Camera(name, self.K, self.dist, self.R, self.t, self.size)

    def rescaled(self, size: tuple[int, int]) -> "Camera":
        """The same camera recording images resized to ``size`` = (width, height).

        fx, skew and cx scale with the width, fy and cy with the height; the principal point
        scales about the image's corner edge, not pixel (0, 0)'s centre (pixel-centre
        convention: u' + 0.5 = s (u + 0.5)). Distortion acts on normalised coordinates, so it
        holds as it is.
        """
        width, height = (int(v) for v in size)
        sx, sy = width / self.size[0], height / self.size[1]
        K = self.K.copy()
        K[0, :2] *= sx
        K[1, 1] *= sy
        K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
        K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
        return Camera(self.name, K, self.dist, self.R, self.t, (width, height))

    def with_size(self, size: tuple[int, int]) -> "Camera":
        """The same camera and intrinsics, its images ``size`` = (width, height) (codec padding
        or cropping at the right and bottom edges leaves every pixel where it was)."""
        return Camera(self.name, self.K, self.dist, self.R, self.t, tuple(size))

    @classmethod
    def look_at(
        cls, name: str, eye, target, up=(0.0, 0.0, 1.0), *, focal_px: float, size: tuple[int, int], dist=()
    ) -> "Camera":
        """A camera at ``eye`` looking at ``target`` with image-up as close to ``up`` as possible."""
        eye = np.asarray(eye, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(up, dtype=np.float64))
        if np.linalg.norm(right) < 1e-9:  # looking straight along `up`
            right = np.cross(forward, [1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R = np.stack([right, down, forward])  # rows: camera x (right), y (down), z (forward)
        width, height = size
        K = np.array([[focal_px, 0.0, (width - 1) / 2.0], [0.0, focal_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls(name, K, np.asarray(dist, dtype=np.float64), R, -R @ eye, (width, height))


def _pinhole(K: np.ndarray, cam: np.ndarray) -> np.ndarray:
    xy = cam[..., :2] / cam[..., 2:3]
    return xy @ K[:2, :2].T + K[:2, 2]


@dataclass(frozen=True, eq=False)
class Rig:
    """An ordered set of cameras with unique names."""

    cameras: tuple[Camera, ...]
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        cameras = tuple(self.cameras)
        if not cameras:
            raise CalibrationError("a rig needs at least one camera")
        names = [c.name for c in cameras]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise CalibrationError(f"camera names must be unique; repeated: {duplicates}")
        object.__setattr__(self, "cameras", cameras)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            return self.cameras[self.index(key)]
        return self.cameras[key]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"camera {name!r} is not in the rig (cameras: {list(self.names)})") from None

    def subset(self, names: Iterable[str]) -> "Rig":
        return Rig(tuple(self[n] for n in names))

    @property
    def projection_matrices(self) -> np.ndarray:
        """[C, 3, 4] undistorted pinhole projection matrices."""
        return np.stack([c.projection_matrix for c in self.cameras])

    def project(self, points: np.ndarray) -> np.ndarray:
        """[..., 3] world points -> [C, ..., 2] distorted pixels."""
        return np.stack([c.project(points) for c in self.cameras])

    def project_undistorted(self, points: np.ndarray) -> np.ndarray:
        """[..., 3] world points -> [C, ..., 2] undistorted pixels."""
        return np.stack([c.project_undistorted(points) for c in self.cameras])

    def undistort(self, pixels: np.ndarray, camera_axis: int = 0) -> np.ndarray:
        """Undistort pixels [..., C, ..., 2] whose ``camera_axis`` runs over the rig's cameras."""
        pixels = np.asarray(pixels, dtype=np.float64)
        moved = np.moveaxis(pixels, camera_axis, 0)
        if moved.shape[0] != len(self):
            raise ValueError(f"axis {camera_axis} has {moved.shape[0]} entries, the rig {len(self)} cameras")
        out = np.stack([cam.undistort_points(moved[i]) for i, cam in enumerate(self.cameras)])
        return np.moveaxis(out, 0, camera_axis)

    def depths(self, points: np.ndarray) -> np.ndarray:
        """[..., 3] world points -> [C, ...] depth along each camera's optical axis."""
        return np.stack([c.to_camera(points)[..., 2] for c in self.cameras])

