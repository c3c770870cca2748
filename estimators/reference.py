"""The published method, kept faithfully as a reference to compare the factor graph against.

Per frame and hand, L-BFGS-B (scipy) minimises

    w_reproj * L_reproj + w_smooth * L_smooth + w_shape * L_shape + w_biomech * L_biomech

with the published weights 1, 20, 50 and 0 (its ablation used 5 for the biomechanical term):

- L_reproj: sum over views and joints of confidence x squared pinhole reprojection error
  (px^2) against the undistorted observations;
- L_smooth: sum over joints of the squared displacement from the previous frame's result;
- L_shape: squared Frobenius norm of R* P_t - P_{t-1}, P the wrist-centred pose [21, 3] and R*
  the proper rotation best aligning P_t to P_{t-1} (orthogonal Procrustes by SVD);
- L_biomech: bone-length ranges and finger bend-angle limits after Spurr et al. (2020).

3D terms are in millimetres (the weights are relative to a px^2 term; in metres they would be
a million times weaker). Frames are processed in 50-frame windows overlapping by 25; each
window is an independent chain started from a canonical hand at the triangulated wrist. Every
decision the description leaves open is in docs/reference_method.md. Gradients are analytic and
vectorised over views and joints.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import minimize

from .batch import window_bounds
from .camera import Rig
from .config import ConfigError
from .geometry import procrustes_rotation
from .initialisation import place_canonical_hand
from .prepare import Observations
from .skeleton import BEND_LIMITS, BONES, DEFAULT_BONE_LENGTHS, FINGERS, NUM_JOINTS
from .triangulation import Triangulation

UNITS = {"mm": 1e-3, "m": 1.0}  # the 3D terms' length unit, in metres

# Points closer than this to a camera's image plane (m) are projected as if at this depth, so a
# wild line-search step cannot divide by zero; the cost there is huge and the search backs off.
_MIN_DEPTH_M = 1e-3

# Bend-angle triples (parent, joint, child) per finger joint and their upper limits (radians):
# the limits the factor graph's optional joint-limit factors use (skeleton.BEND_LIMITS).
_BEND_TRIPLES = np.array([((0,) + chain)[k : k + 3] for chain in FINGERS.values() for k in range(3)])
_BEND_MAX = np.array([BEND_LIMITS["thumb" if finger == "thumb" else "other"][k] for finger in FINGERS for k in range(3)])
# One-hot selections [rows, 21]: gradients are scattered back to the joints by a small matmul.
_BONE_INCIDENCE_T = (np.eye(NUM_JOINTS)[BONES[:, 1]] - np.eye(NUM_JOINTS)[BONES[:, 0]]).T  # [21, 20]
_BEND_SELECT = [np.eye(NUM_JOINTS)[_BEND_TRIPLES[:, k]] for k in range(3)]


@dataclass
class ReferenceConfig:
    """The published method's settings; the ablation is a change of weights (see :meth:`ablation`)."""

    w_reproj: float = 1.0
    w_smooth: float = 20.0
    w_shape: float = 50.0
    w_biomech: float = 0.0
    """The published default is 0; its ablation used 5."""
    window: int = 50
    overlap: int = 25
    max_iter: int = 100
    tol: float = 1e-5
    """L-BFGS-B ftol and gtol, as ``scipy.optimize.minimize(..., tol=tol)`` sets them."""
    units: str = "mm"
    """Length unit of the 3D terms (mm or m); the weights are relative to a px^2 term."""
    joint_average: bool = True
    """L_smooth and L_shape averaged over the 21 joints (the reprojection term stays a sum).
    False is the literal all-sums reading, under which each frame trails the truth by 1.5-3
    frames of motion (docs/reference_method.md); of the readings measured, averaging serves
    the published method best, so it is the one we compare against."""
    bone_range: tuple[float, float] = (0.75, 1.25)
    """L_biomech bone-length range, as fractions of skeleton.DEFAULT_BONE_LENGTHS."""

    def __post_init__(self):
        for name in ("w_reproj", "w_smooth", "w_shape", "w_biomech"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ConfigError(f"reference field {name!r} must be a finite number >= 0, got {getattr(self, name)!r}")
        if self.w_reproj <= 0:
            raise ConfigError("reference field 'w_reproj' must be > 0 (without it nothing ties the hand to the images)")
        if not (isinstance(self.window, int) and self.window >= 2):
            raise ConfigError(f"reference field 'window' must be an integer >= 2, got {self.window!r}")
        if not (isinstance(self.overlap, int) and 0 <= self.overlap < self.window):
            raise ConfigError(f"reference field 'overlap' must be an integer within [0, window), got {self.overlap!r}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ConfigError(f"reference field 'max_iter' must be an integer >= 1, got {self.max_iter!r}")
        if not self.tol > 0:
            raise ConfigError(f"reference field 'tol' must be > 0, got {self.tol!r}")
        if self.units not in UNITS:
            raise ConfigError(f"reference field 'units' must be one of {sorted(UNITS)}, got {self.units!r}")
        low, high = self.bone_range
        if not 0 < low <= 1 <= high:
            raise ConfigError(f"reference field 'bone_range' must be (low, high) with 0 < low <= 1 <= high, got {self.bone_range!r}")

    def replace(self, **changes) -> "ReferenceConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def ablation(cls) -> dict[str, "ReferenceConfig"]:
        """The published ablation's rows, each adding one term to the row before."""
        return {
            "reprojection": cls(w_smooth=0.0, w_shape=0.0, w_biomech=0.0),
            "+ smoothness": cls(w_smooth=20.0, w_shape=0.0, w_biomech=0.0),
            "+ shape (published)": cls(),
            "+ biomechanics": cls(w_biomech=5.0),
        }


# -- the terms: value and analytic gradient, X [21, 3] in the configured unit -------------------


class RigArrays:
    """Per-camera arrays for vectorised pinhole projection: R [C, 3, 3], t [C, 3], K2 [C, 2, 2]
    (the intrinsics' upper-left block), c [C, 2] (principal point)."""

    def __init__(self, rig: Rig):
        self.R = np.stack([cam.R for cam in rig.cameras])
        self.t = np.stack([cam.t for cam in rig.cameras])
        self.K2 = np.stack([cam.K[:2, :2] for cam in rig.cameras])
        self.c = np.stack([cam.K[:2, 2] for cam in rig.cameras])
        self.RT = np.ascontiguousarray(self.R.transpose(0, 2, 1))
        self.K2T = np.ascontiguousarray(self.K2.transpose(0, 2, 1))


def reprojection_term(X: np.ndarray, geom: RigArrays, pixels: np.ndarray, weights: np.ndarray, scale: float) -> tuple[float, np.ndarray]:
    """sum_c,j w_cj |pi_c(X_j) - u_cj|^2 (px^2) and its gradient [21, 3] per unit of X.

    pixels: [C, 21, 2] undistorted (any finite value where the weight is 0); weights [C, 21].
    scale: metres per unit of X.
    """
    cam = np.matmul(X * scale, geom.RT) + geom.t[:, None]  # [C, J, 3]
    z = cam[..., 2]
    near = z < _MIN_DEPTH_M
    zc = np.where(near, _MIN_DEPTH_M, z)
    xy = cam[..., :2] / zc[..., None]
    residual = np.matmul(xy, geom.K2T) + geom.c[:, None] - pixels
    weighted = weights[..., None] * residual
    value = float(np.sum(weighted * residual))
    g_xy = 2.0 * np.matmul(weighted, geom.K2)  # rows of K2^T (2 w r)
    g_cam = np.empty_like(cam)
    g_cam[..., :2] = g_xy / zc[..., None]
    g_cam[..., 2] = np.where(near, 0.0, -np.sum(g_xy * xy, axis=-1) / zc)
    return value, np.matmul(g_cam, geom.R).sum(axis=0) * scale


def smoothness_term(X: np.ndarray, previous: np.ndarray) -> tuple[float, np.ndarray]:
    """sum_j |X_j - X_prev_j|^2 and its gradient."""
    d = X - previous
    return float(np.sum(d * d)), 2.0 * d


def shape_term(X: np.ndarray, previous: np.ndarray) -> tuple[float, np.ndarray]:
    """|R* P_t - P_{t-1}|_F^2 over wrist-centred poses, and its gradient.

    By the envelope theorem the gradient treats R* as fixed at its optimum (R* minimises the
    term over SO(3), a set that does not depend on X).
    """
    P = X - X[0]
    Q = previous - previous[0]
    R = procrustes_rotation(P, Q)
    residual = P @ R.T - Q
    G = 2.0 * residual @ R  # d/dP
    grad = G.copy()
    grad[0] -= G.sum(axis=0)  # P_j = X_j - X_0
    return float(np.sum(residual * residual)), grad


def biomech_term(X: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[float, np.ndarray]:
    """Bone-length ranges and bend-angle limits (Spurr et al. 2020), and the gradient.

    Bones: sum of squared excursions outside [lower, upper] [20]. Angles: per finger joint, the
    bend beyond its limit expressed as an arc length at the distal joint (child bone length x
    excess angle), squared; so the term is in the same squared length unit as the others.
    """
    # Bone lengths.
    d = X[BONES[:, 1]] - X[BONES[:, 0]]
    length = np.linalg.norm(d, axis=-1)
    short = np.maximum(lower - length, 0.0)
    long = np.maximum(length - upper, 0.0)
    value = float(np.sum(short**2) + np.sum(long**2))
    g_len = 2.0 * (long - short)
    g_d = (g_len / np.maximum(length, 1e-12))[:, None] * d
    grad = _BONE_INCIDENCE_T @ g_d
    # Bend angles.
    a, b, c = (X[_BEND_TRIPLES[:, k]] for k in range(3))
    u, v = b - a, c - b
    nu = np.maximum(np.linalg.norm(u, axis=-1), 1e-12)
    nv = np.maximum(np.linalg.norm(v, axis=-1), 1e-12)
    cos = np.clip(np.sum(u * v, axis=-1) / (nu * nv), -1.0, 1.0)
    theta = np.arccos(cos)
    excess = np.maximum(theta - _BEND_MAX, 0.0)
    active = excess > 0
    if np.any(active):
        r = nv * excess
        value += float(np.sum(r**2))
        sin = np.maximum(np.sqrt(1.0 - cos**2), 1e-9)
        dcos_du = v / (nu * nv)[:, None] - (cos / nu**2)[:, None] * u
        dcos_dv = u / (nu * nv)[:, None] - (cos / nv**2)[:, None] * v
        dtheta_du = -dcos_du / sin[:, None]
        dtheta_dv = -dcos_dv / sin[:, None]
        g_u = np.where(active[:, None], (2.0 * r * nv)[:, None] * dtheta_du, 0.0)
        g_v = np.where(active[:, None], (2.0 * r)[:, None] * (excess[:, None] * v / nv[:, None] + nv[:, None] * dtheta_dv), 0.0)
        grad = grad - _BEND_SELECT[0].T @ g_u + _BEND_SELECT[1].T @ (g_u - g_v) + _BEND_SELECT[2].T @ g_v
    return value, grad


@dataclass(eq=False)
class FrameObjective:
    """One frame and hand's weighted cost; ``previous`` None for the first frame of a chain
    (no smoothness or shape term). Lengths in the config's unit."""

    geom: RigArrays
    pixels: np.ndarray  # [C, 21, 2] undistorted, 0 where unused
    weights: np.ndarray  # [C, 21] effective confidence
    previous: np.ndarray | None
    reference: ReferenceConfig
    bone_lower: np.ndarray
    bone_upper: np.ndarray

    @property
    def scale(self) -> float:
        return UNITS[self.reference.units]

    def terms(self, X: np.ndarray) -> dict[str, tuple[float, np.ndarray]]:
        """Each active term's unweighted (value, gradient)."""
        ref = self.reference
        out = {"reproj": reprojection_term(X, self.geom, self.pixels, self.weights, self.scale)}
        if self.previous is not None and ref.w_smooth > 0:
            out["smooth"] = smoothness_term(X, self.previous)
        if self.previous is not None and ref.w_shape > 0:
            out["shape"] = shape_term(X, self.previous)
        if ref.w_biomech > 0:
            out["biomech"] = biomech_term(X, self.bone_lower, self.bone_upper)
        return out

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        X = x.reshape(NUM_JOINTS, 3)
        ref = self.reference
        value, grad = 0.0, np.zeros_like(X)
        for name, (v, g) in self.terms(X).items():
            w = getattr(ref, f"w_{name}")
            if ref.joint_average and name in ("smooth", "shape"):
                w /= NUM_JOINTS
            value += w * v
            grad += w * g
        return value, grad.ravel()

    def solve(self, start: np.ndarray):
        """scipy's OptimizeResult of L-BFGS-B from ``start`` [21, 3]."""
        ref = self.reference
        return minimize(
            self, start.ravel(), jac=True, method="L-BFGS-B",
            options={"maxiter": ref.max_iter, "ftol": ref.tol, "gtol": ref.tol},
        )  # fmt: skip


# -- windows and chains ----------------------------------------------------------------------


def window_owners(n_frames: int, window: int, overlap: int) -> tuple[list[tuple[int, int]], np.ndarray]:
    """The windows [(start, stop)] and, per frame, the index of the window whose result is
    reported: each shared stretch is split in the middle, the earlier window keeping its first
    half (rounded down) and the later window taking the rest."""
    bounds = window_bounds(n_frames, window, overlap)
    owners = np.zeros(n_frames, dtype=np.int64)
    for i, (start, _) in enumerate(bounds):
        if i == 0:
            continue
        shared = bounds[i - 1][1] - start
        owners[start + max(shared, 0) // 2 :] = i
    return bounds, owners


@dataclass
class _ChainFigures:
    problems: int = 0
    iterations: int = 0
    evaluations: int = 0
    max_iterations: int = 0
    hit_max_iter: int = 0
    failed: int = 0
    carried: int = 0
    chains: int = 0

    def add(self, result, max_iter: int) -> None:
        self.problems += 1
        self.iterations += int(result.nit)
        self.evaluations += int(result.nfev)
        self.max_iterations = max(self.max_iterations, int(result.nit))
        self.hit_max_iter += int(result.nit >= max_iter)
        self.failed += int(not result.success and result.nit < max_iter)

    def merge(self, other: "_ChainFigures") -> None:
        for f in dataclasses.fields(self):
            if f.name == "max_iterations":
                self.max_iterations = max(self.max_iterations, other.max_iterations)
            else:
                setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


def solve_window(
    geom: RigArrays,
    pixels: np.ndarray,
    confidence: np.ndarray,
    times: np.ndarray,
    wrist: np.ndarray,
    wrist_valid: np.ndarray,
    sides: tuple[str, ...],
    reference: ReferenceConfig,
    max_gap_s: float,
) -> tuple[np.ndarray, np.ndarray, _ChainFigures]:
    """One window's chains: joints [W, H, 21, 3] in metres (NaN where no chain runs), present
    [W, H] and figures.

    pixels [W, C, H, 21, 2] undistorted; confidence [W, C, H, 21]; wrist [W, H, 3] robust DLT
    wrist (m) and wrist_valid [W, H]. A chain starts at the first frame whose wrist triangulates,
    from the canonical hand at that wrist; a frame with no observation of the hand carries the
    previous result (the optimum of the smoothness and shape terms alone); a hand unobserved for
    more than max_gap_s ends its chain, and a new one starts at the next triangulated wrist.
    """
    W, _, H = pixels.shape[:3]
    scale = UNITS[reference.units]
    lower = DEFAULT_BONE_LENGTHS * reference.bone_range[0] / scale
    upper = DEFAULT_BONE_LENGTHS * reference.bone_range[1] / scale
    out = np.full((W, H, NUM_JOINTS, 3), np.nan)
    present = np.zeros((W, H), dtype=bool)
    figures = _ChainFigures()
    wrist_only = np.zeros(NUM_JOINTS, dtype=bool)
    wrist_only[0] = True
    for h in range(H):
        previous, last_seen = None, -np.inf
        for t in range(W):
            weights = confidence[t, :, h]
            observed = bool(np.any(weights > 0))
            if previous is not None and times[t] - last_seen > max_gap_s:
                previous = None  # too long unobserved: the chain ends
            if previous is None:
                if not wrist_valid[t, h]:
                    continue
                points = np.zeros((NUM_JOINTS, 3))
                points[0] = wrist[t, h]
                start = place_canonical_hand(points, wrist_only, sides[h]) / scale
                figures.chains += 1
            else:
                start = previous
            if observed:
                problem = FrameObjective(
                    geom, np.where(weights[..., None] > 0, pixels[t, :, h], 0.0), weights, previous, reference, lower, upper
                )
                result = problem.solve(start)
                figures.add(result, reference.max_iter)
                solution = result.x.reshape(NUM_JOINTS, 3)
                last_seen = times[t]
            else:
                solution = start
                figures.carried += 1
            out[t, h] = solution * scale
            present[t, h] = True
            previous = solution
    return out, present, figures


def solve_recording(
    rig: Rig,
    observations: Observations,
    triangulation: Triangulation,
    reference: ReferenceConfig,
    max_gap_s: float,
    progress: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """The published method over a recording, window by window: joints [T, H, 21, 3] in metres
    (NaN where no chain runs), present [T, H] and the solver's figures.

    observations: with the wrist's confidence 1.0, as the method sets it. triangulation: their
    robust DLT (its wrists start the chains). progress, if given, is called with the number of
    frames newly finished after each window.
    """
    geom = RigArrays(rig)
    times = observations.detections.times
    sides = tuple(slot.side for slot in observations.detections.hands)
    T, H = len(times), len(sides)
    joints = np.full((T, H, NUM_JOINTS, 3), np.nan)
    present = np.zeros((T, H), dtype=bool)
    figures = _ChainFigures()
    bounds, owners = window_owners(T, reference.window, reference.overlap) if T else ([], np.zeros(0, int))
    done = 0
    for i, (a, b) in enumerate(bounds):
        solution, alive, window_figures = solve_window(
            geom, observations.pixels[a:b], observations.confidence[a:b], times[a:b],
            triangulation.points[a:b, :, 0], triangulation.valid[a:b, :, 0], sides, reference, max_gap_s,
        )  # fmt: skip
        mine = owners[a:b] == i
        joints[a:b][mine] = solution[mine]
        present[a:b][mine] = alive[mine]
        figures.merge(window_figures)
        if progress:
            progress(b - done)
        done = b
    return joints, present, {
        "windows": len(bounds),
        "window_bounds": [list(map(int, w)) for w in bounds],
        "problems": figures.problems,
        "chains": figures.chains,
        "carried_frames": figures.carried,
        "iterations_total": figures.iterations,
        "iterations_mean": figures.iterations / figures.problems if figures.problems else None,
        "iterations_max": figures.max_iterations,
        "hit_max_iter": figures.hit_max_iter,
        "line_search_failures": figures.failed,
        "evaluations_total": figures.evaluations,
    }


__all__ = [
    "ReferenceConfig",
    "solve_recording",
    "reprojection_term",
    "smoothness_term",
    "shape_term",
    "biomech_term",
    "procrustes_rotation",
    "window_owners",
    "solve_window",
    "FrameObjective",
    "RigArrays",
]
