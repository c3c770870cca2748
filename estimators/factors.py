"""Factor builders: one Point3 variable per (frame slot, hand slot, joint).

Every term of the model is a native GTSAM factor, built in bulk from numpy masks:
- projection: TriangulationFactorCal3_S2 on undistorted pixels (the camera is fixed), noise
  sigma_px / sqrt(confidence) (sigma_px given or estimated from the data), wrapped in the configured robust kernel;
- temporal: BetweenFactorPoint3 (constant position) or a linear three-frame factor on the
  second difference (constant velocity), both scaled by the real time step, with each hand's
  sigma (configured or learnt: motion_noise.py);
- skeleton: RangeFactor3 per bone, and per pair across the rigid palm (the shape prior);
- weak PriorFactorPoint3 on joints initialised without triangulation.
The optional joint-angle limits are the only Python CustomFactor (slow; off by default).
"""

from __future__ import annotations

from typing import NamedTuple

import gtsam
import numpy as np

from .camera import Rig
from .config import DEFAULT_BONE_SIGMA, DEFAULT_PALM_SIGMA, EstimatorConfig
from .skeleton import BEND_LIMITS, BONES, FINGERS, NUM_JOINTS, PALM_PAIRS

# Default kernel parameters in units of sigma: 95% asymptotic efficiency on Gaussian noise.
KERNEL_DEFAULTS = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851, "geman_mcclure": 2.9846, "gnc": 3.0}

# Confidences are quantised to this many levels so a few hundred noise models serve every
# observation: building a noise model per factor would double the graph construction time.
_CONFIDENCE_LEVELS = 100
# Time-step pairs whose constant-velocity terms a builder keeps (a steady frame rate needs a few).
MAX_CACHED_TIME_STEPS = 256


class ProjectionErrors(NamedTuple):
    """Projection factors' errors at a point (FactorBuilder.projection_errors). Per factor in
    front of its camera, grouped by joint: the joint's index [M], the camera's [M], the point
    in camera coordinates [M, 3], the pixel sigma [M], the whitened error (projected -
    measured) / sigma [M, 2]; per factor behind its camera: the camera [B], the pixel sigma [B]."""

    js: np.ndarray
    cs: np.ndarray
    camera: np.ndarray
    sigma: np.ndarray
    whitened: np.ndarray
    behind: np.ndarray
    behind_sigma: np.ndarray


def joint_key(slot: int, hand: int, joint: int, n_hands: int) -> int:
    """The integer GTSAM key of a joint variable."""
    return (slot * n_hands + hand) * NUM_JOINTS + joint


def gtsam_cameras(rig: Rig) -> list[gtsam.PinholeCameraCal3_S2]:
    """Undistorted pinhole cameras (world pose = camera -> world)."""
    cameras = []
    for c in rig.cameras:
        pose = gtsam.Pose3(gtsam.Rot3(c.R.T), c.center)
        K = gtsam.Cal3_S2(c.K[0, 0], c.K[1, 1], c.K[0, 1], c.K[0, 2], c.K[1, 2])
        cameras.append(gtsam.PinholeCameraCal3_S2(pose, K))
    return cameras


def _kernel(name: str, threshold: float):
    m = gtsam.noiseModel.mEstimator
    return {
        "huber": m.Huber.Create,
        "cauchy": m.Cauchy.Create,
        "tukey": m.Tukey.Create,
        "geman_mcclure": m.GemanMcClure.Create,
    }[name](threshold)


class FactorBuilder:
    """Adds the model's factors for a rig, a configuration and a number of hand slots."""

    def __init__(self, rig: Rig, config: EstimatorConfig, n_hands: int, sigma_px: float, *, incremental: bool = False):
        self.rig = rig
        self.config = config
        self.n_hands = n_hands
        self.sigma_px = float(sigma_px)
        self.cameras = gtsam_cameras(rig)
        kernel = config.robust_kernel
        if kernel == "gnc" and incremental:
            kernel = "geman_mcclure"  # iSAM2 cannot anneal; use the loss GNC converges to
        self.kernel = kernel
        self.kernel_threshold = (
            config.robust_threshold if config.robust_threshold is not None else KERNEL_DEFAULTS[kernel]
        ) if kernel != "none" else None
        # Caches in plain dicts, not lru_cache of bound methods: those would refer back to the
        # builder, a cycle that keeps its GTSAM objects alive until a full garbage collection.
        self._noise_by_level: dict[int, object] = {}
        self._velocity_terms_by_dts: dict[tuple[float, float, float], tuple] = {}
        self._fallback_noise = gtsam.noiseModel.Isotropic.Sigma(3, config.fallback_prior_sigma)
        # The skeleton factors' noise models by sigma: a hand's learnt sigmas are a few dozen.
        self._range_noise: dict[float, object] = {}
        self._zeros = np.zeros(3)
        self._unit_by_rows: dict[int, object] = {}
        # The undistorted pinhole cameras as arrays, for linearising projections in bulk.
        self._R = np.stack([c.R for c in rig.cameras])  # [C, 3, 3]
        self._R_T = self._R.transpose(0, 2, 1).copy()
        self._t = np.stack([c.t for c in rig.cameras])  # [C, 3]
        self._K2 = np.stack([c.K[:2, :2] for c in rig.cameras])  # [C, 2, 2] focal lengths and skew
        self._principal = np.stack([c.K[:2, 2] for c in rig.cameras])  # [C, 2]

    def set_pixel_sigma(self, sigma_px: float) -> None:
        """Use a new pixel noise for the factors built from now on."""
        if sigma_px != self.sigma_px:
            self.sigma_px = float(sigma_px)
            self._noise_by_level.clear()

    def key(self, slot: int, hand: int, joint: int) -> int:
        return joint_key(slot, hand, joint, self.n_hands)

    # -- projection ------------------------------------------------------------------------

    def _noise_for_level(self, level: int):
        noise = self._noise_by_level.get(level)
        if noise is None:
            noise = self._noise_by_level[level] = self._projection_noise(level)
        return noise

    def _projection_noise(self, level: int):
        sigma = self.sigma_px / np.sqrt(level / _CONFIDENCE_LEVELS)
        base = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
        if self.kernel in ("none", "gnc"):
            return base  # GNC weighs the plain factors itself
        return gtsam.noiseModel.Robust.Create(_kernel(self.kernel, self.kernel_threshold), base)

    def add_projections(self, graph, slot: int, pixels: np.ndarray, confidence: np.ndarray, hands: np.ndarray) -> int:
        """Projection factors of one frame: undistorted pixels [C, H, 21, 2], confidence
        [C, H, 21] (already thresholded: 0 = unused), hands [H] bool = hand has variables.
        Returns the number of factors added."""
        usable = (confidence > 0) & hands[None, :, None]
        cams, hs, js = np.nonzero(usable)
        levels = np.clip(np.rint(confidence[cams, hs, js] * _CONFIDENCE_LEVELS), 1, _CONFIDENCE_LEVELS).astype(int)
        measured = pixels[cams, hs, js]
        keys = (slot * self.n_hands + hs) * NUM_JOINTS + js
        cameras, noise, factor = self.cameras, self._noise_for_level, gtsam.TriangulationFactorCal3_S2
        for c, level, uv, key in zip(cams.tolist(), levels.tolist(), measured, keys.tolist()):
            graph.add(factor(cameras[c], uv, noise(level), key))
        return len(keys)

    def add_linearised_projections(
        self, graph, slot: int, hand: int, pixels: np.ndarray, confidence: np.ndarray, point: np.ndarray, origin: gtsam.Values,
        rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> int:
        """One hand's projection factors of one frame, linearised at ``point`` [21, 3] (where
        the joints' variables start): per joint one linear factor stacking the whitened,
        kernel-weighted rows of all its views, exactly the system iSAM2 builds from the
        :meth:`add_projections` factors at that point, but one factor per joint instead of one
        per view (the per-factor cost of iSAM2 and of building factors from Python was most of
        a streamed frame's time). iSAM2 only ever moves it as a quadratic: the Jacobians and the
        kernel weights stay those of ``point``, a difference measured as none on the streams'
        accuracy (docs/benchmarks.md, "A stream's cost"). pixels: [C, 21, 2] undistorted;
        confidence: [C, 21] (0 = unused); origin: holds ``point``'s values under their keys;
        rows: this hand's :meth:`projection_rows`, where computed together with other hands'
        (the same numbers), else computed here. Returns the number of views used."""
        js, rows_a, rows_b = rows if rows is not None else self.projection_rows(pixels, confidence, point)
        bounds = np.searchsorted(js, np.arange(NUM_JOINTS + 1)).tolist()
        for j in np.unique(js).tolist():
            a, b = rows_a[bounds[j] : bounds[j + 1]].reshape(-1, 3), rows_b[bounds[j] : bounds[j + 1]].reshape(-1)
            linear = gtsam.JacobianFactor(self.key(slot, hand, j), a, b, self._unit_noise(len(b)))
            graph.add(gtsam.LinearContainerFactor(linear, origin))
        return len(js)

    def projection_rows(
        self, pixels: np.ndarray, confidence: np.ndarray, points: np.ndarray, errors: ProjectionErrors | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whitened, kernel-weighted projection rows of N joints (of one hand or several:
        21 per hand, in order) linearised at ``points`` [N, 3]: pixels [C, N, 2] undistorted,
        confidence [C, N] (0 = unused); errors: :meth:`projection_errors` of these, where
        already computed. Returns, per usable (joint, view) grouped by joint: the
        joint's index [M] (ascending), the rows' Jacobians [M, 2, 3] and right-hand sides
        [M, 2]. Several hands in one call cost about what one does (numpy's per-call cost is
        most of it); each hand's numbers are the ones its own call gives, bit for bit."""
        errors = errors if errors is not None else self.projection_errors(pixels, confidence, points)
        js, cs, sigma, whitened = errors.js, errors.cs, errors.sigma, errors.whitened
        x, y, z = errors.camera.T
        # d(pixel) / d(point) = K2 [[1/z, 0, -x/z^2], [0, 1/z, -y/z^2]] R
        normalised = np.zeros((len(cs), 2, 3))
        normalised[:, 0, 0] = normalised[:, 1, 1] = 1.0 / z
        normalised[:, 0, 2], normalised[:, 1, 2] = -x / z**2, -y / z**2
        jacobian = self._K2[cs] @ normalised @ self._R[cs]  # [M, 2, 3]
        # The whitened system's rows: GTSAM's Robust noise scales a factor's rows by the square
        # root of its kernel weight.
        root_weight = np.sqrt(self._kernel_weight(np.sqrt(np.einsum("ni,ni->n", whitened, whitened))))
        return js, jacobian * (root_weight / sigma)[:, None, None], -whitened * root_weight[:, None]

    def projection_cost(self, errors: ProjectionErrors) -> float:
        """The summed error (GTSAM's ``graph.error``) of the :meth:`add_projections` factors
        whose :meth:`projection_errors` these are. A point behind a camera costs what GTSAM's
        TriangulationFactor charges for it: an error of 2 fx in both coordinates."""
        cost = self._kernel_loss(np.sqrt(np.einsum("ni,ni->n", errors.whitened, errors.whitened))).sum()
        if len(errors.behind):
            cost += self._kernel_loss(np.sqrt(2.0) * 2.0 * self._K2[errors.behind, 0, 0] / errors.behind_sigma).sum()
        return float(cost)

    def projection_errors(self, pixels: np.ndarray, confidence: np.ndarray, points: np.ndarray) -> ProjectionErrors:
        """The projection factors' errors of N joints (21 per hand, in order) at ``points``
        [N, 3]: pixels [C, N, 2] undistorted, confidence [C, N] (0 = unused)."""
        # Camera coordinates a hand at a time: a matrix product's rounding may follow its size.
        camera = np.concatenate([p @ self._R_T + self._t[:, None] for p in np.split(points, len(points) // NUM_JOINTS)], axis=1)
        used = confidence > 0
        usable = used & (camera[..., 2] > 0)  # GTSAM's camera refuses a point behind it
        js, cs = np.nonzero(usable.T)  # grouped by joint
        in_camera = camera[cs, js]
        x, y, z = in_camera.T
        projected = (self._K2[cs] @ np.stack([x / z, y / z], axis=-1)[..., None])[..., 0] + self._principal[cs]
        sigma = self._sigma(confidence[cs, js])
        behind_cs, behind_js = np.nonzero(used & ~usable)
        return ProjectionErrors(
            js, cs, in_camera, sigma, (projected - pixels[cs, js]) / sigma[:, None], behind_cs, self._sigma(confidence[behind_cs, behind_js])
        )

    def _sigma(self, confidence: np.ndarray) -> np.ndarray:
        """Pixel sigmas of observations of these confidences (quantised as the factors' are)."""
        levels = np.clip(np.rint(confidence * _CONFIDENCE_LEVELS), 1, _CONFIDENCE_LEVELS)
        return self.sigma_px / np.sqrt(levels / _CONFIDENCE_LEVELS)

    def hands_projection_rows(self, pixels: np.ndarray, confidence: np.ndarray, points: np.ndarray) -> list[tuple]:
        """:meth:`projection_rows` of K hands in one call, split per hand (joints 0-20 each):
        pixels [C, K, 21, 2] undistorted, confidence [C, K, 21], points [K, 21, 3]."""
        C, K = confidence.shape[:2]
        js, rows_a, rows_b = self.projection_rows(
            pixels.reshape(C, K * NUM_JOINTS, 2), confidence.reshape(C, K * NUM_JOINTS), points.reshape(-1, 3)
        )
        bounds = np.searchsorted(js, np.arange(K + 1) * NUM_JOINTS).tolist()
        return [(js[lo:hi] - k * NUM_JOINTS, rows_a[lo:hi], rows_b[lo:hi]) for k, (lo, hi) in enumerate(zip(bounds, bounds[1:]))]

    def _kernel_weight(self, error: np.ndarray) -> np.ndarray:
        """The configured kernel's weight of whitened errors (GTSAM's mEstimator weight)."""
        k = self.kernel_threshold
        if self.kernel == "huber":
            return np.where(error <= k, 1.0, k / np.maximum(error, k))
        if self.kernel == "cauchy":
            return 1.0 / (1.0 + (error / k) ** 2)
        if self.kernel == "tukey":
            return np.where(error <= k, (1.0 - (error / k) ** 2) ** 2, 0.0)
        if self.kernel == "geman_mcclure":
            return k**4 / (k**2 + error**2) ** 2
        return np.ones_like(error)

    def _kernel_loss(self, error: np.ndarray) -> np.ndarray:
        """The configured kernel's loss of whitened errors (GTSAM's mEstimator loss; 0.5 e^2
        without a kernel, and under GNC, whose factors are plain)."""
        k = self.kernel_threshold
        if self.kernel == "huber":
            return np.where(error <= k, 0.5 * error**2, k * error - 0.5 * k**2)
        if self.kernel == "cauchy":
            return 0.5 * k**2 * np.log1p((error / k) ** 2)
        if self.kernel == "tukey":
            return np.where(error <= k, k**2 / 6.0 * (1.0 - (1.0 - (error / k) ** 2) ** 3), k**2 / 6.0)
        if self.kernel == "geman_mcclure":
            return 0.5 * k**2 * error**2 / (k**2 + error**2)
        return 0.5 * error**2

    def _unit_noise(self, rows: int):
        noise = self._unit_by_rows.get(rows)
        if noise is None:
            noise = self._unit_by_rows[rows] = gtsam.noiseModel.Unit.Create(rows)
        return noise

    # -- time --------------------------------------------------------------------------------

    def add_constant_position(self, graph, slot_prev: int, slot: int, hand: int, dt: float, sigma) -> None:
        """x1 - x0 = 0 with sigma ``sigma`` (the hand's sigma_velocity; or one per joint [21])
        * dt."""
        if np.ndim(sigma) == 0:
            noises = [gtsam.noiseModel.Isotropic.Sigma(3, sigma * dt)] * NUM_JOINTS
        else:
            noises = [gtsam.noiseModel.Isotropic.Sigma(3, s * dt) for s in sigma.tolist()]
        for j, noise in enumerate(noises):
            graph.add(gtsam.BetweenFactorPoint3(self.key(slot_prev, hand, j), self.key(slot, hand, j), self._zeros, noise))

    def add_constant_velocity(
        self, graph, slots: tuple[int, int, int], hand: int, dts: tuple[float, float], sigma,
        origin: gtsam.Values | None = None,
    ) -> None:
        """(x2 - x1) / dt1 - (x1 - x0) / dt0 = 0 with sigma ``sigma`` (the hand's
        sigma_acceleration; or one per joint [21], a reweighted kernel's) * (dt0 + dt1) / 2.

        The residual is linear in the positions, so a linear factor linearised at the origin is
        exact everywhere. ``origin``: zeros for (at least) these keys; pass one Values for a
        whole window to avoid building one per factor.
        """
        if np.ndim(sigma) == 0:
            a0, a1, a2, noise = self._constant_velocity_terms(float(dts[0]), float(dts[1]), float(sigma))
            noises = [noise] * NUM_JOINTS
        else:  # per joint: few repeat, so past the cache
            a0, a1, a2, _ = self._constant_velocity_terms(float(dts[0]), float(dts[1]), 1.0)
            noises = [gtsam.noiseModel.Isotropic.Sigma(3, s * (dts[0] + dts[1]) / 2.0) for s in sigma.tolist()]
        keys = [[self.key(s, hand, j) for s in slots] for j in range(NUM_JOINTS)]
        if origin is None:
            origin = gtsam.Values()
            for triple in keys:
                for k in triple:
                    origin.insert(k, self._zeros)
        for (k0, k1, k2), noise in zip(keys, noises):
            linear = gtsam.JacobianFactor(k0, a0, k1, a1, k2, a2, self._zeros, noise)
            graph.add(gtsam.LinearContainerFactor(linear, origin))

    def _constant_velocity_terms(self, dt0: float, dt1: float, sigma: float):
        """A0, A1, A2 [3, 3] and the noise of one constant-velocity factor, cached: a steady
        frame rate and a hand's one sigma reuse the same few."""
        terms = self._velocity_terms_by_dts.get((dt0, dt1, sigma))
        if terms is None:
            if len(self._velocity_terms_by_dts) >= MAX_CACHED_TIME_STEPS:
                self._velocity_terms_by_dts.pop(next(iter(self._velocity_terms_by_dts)))  # the oldest
            terms = self._velocity_terms_by_dts[(dt0, dt1, sigma)] = self._constant_velocity_terms_uncached(dt0, dt1, sigma)
        return terms

    def _constant_velocity_terms_uncached(self, dt0: float, dt1: float, sigma: float):
        noise = gtsam.noiseModel.Isotropic.Sigma(3, sigma * (dt0 + dt1) / 2.0)
        eye = np.eye(3)
        return eye / dt0, -(1.0 / dt0 + 1.0 / dt1) * eye, eye / dt1, noise

    # -- skeleton ------------------------------------------------------------------------------

    def add_skeleton(
        self, graph, slot: int, hand: int, bone_lengths: np.ndarray, palm_distances: np.ndarray,
        bone_sigmas: np.ndarray | None = None, palm_sigmas: np.ndarray | None = None,
    ) -> None:
        """Bone-length factors [20] and, with the shape prior on, palm-distance factors [6], with
        their sigmas [20] and [6] (m; None: the config's, its default where it has none)."""
        cfg = self.config
        if cfg.bone_sigma is None or cfg.bone_sigma > 0:
            if bone_sigmas is None:
                bone_sigmas = np.full(len(BONES), DEFAULT_BONE_SIGMA if cfg.bone_sigma is None else cfg.bone_sigma)
            for (parent, child), length, sigma in zip(BONES.tolist(), bone_lengths.tolist(), bone_sigmas.tolist()):
                graph.add(gtsam.RangeFactor3(self.key(slot, hand, parent), self.key(slot, hand, child), length, self._range_noise_for(sigma)))
        if cfg.shape_prior:
            if palm_sigmas is None:
                palm_sigmas = np.full(len(PALM_PAIRS), DEFAULT_PALM_SIGMA if cfg.palm_sigma is None else cfg.palm_sigma)
            for (a, b), distance, sigma in zip(PALM_PAIRS.tolist(), palm_distances.tolist(), palm_sigmas.tolist()):
                graph.add(gtsam.RangeFactor3(self.key(slot, hand, a), self.key(slot, hand, b), distance, self._range_noise_for(sigma)))
        if self.config.joint_limits:
            self.add_joint_limits(graph, slot, hand)

    def _range_noise_for(self, sigma: float):
        noise = self._range_noise.get(sigma)
        if noise is None:
            noise = self._range_noise[sigma] = gtsam.noiseModel.Isotropic.Sigma(1, sigma)
        return noise

    def add_joint_limits(self, graph, slot: int, hand: int) -> None:
        noise = gtsam.noiseModel.Isotropic.Sigma(1, self.config.joint_limit_sigma)
        for finger, chain in FINGERS.items():
            limits = BEND_LIMITS["thumb" if finger == "thumb" else "other"]
            joints = (0,) + chain
            for k in range(3):
                keys = [self.key(slot, hand, j) for j in joints[k : k + 3]]
                graph.add(gtsam.CustomFactor(noise, keys, _bend_limit_error(limits[k])))

    def add_fallback_prior(self, graph, slot: int, hand: int, joint: int, position: np.ndarray) -> None:
        graph.add(gtsam.PriorFactorPoint3(self.key(slot, hand, joint), position, self._fallback_noise))


def _bend_angle(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    u, v = b - a, c - b
    cos = u @ v / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-12)
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def _bend_limit_error(limit: float):
    """CustomFactor error: max(0, bend angle at the middle joint - limit), numeric Jacobians."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians):
        points = [values.atPoint3(k) for k in this.keys()]
        excess = max(0.0, _bend_angle(*points) - limit)
        if jacobians is not None:
            eps = 1e-6
            for i in range(3):
                J = np.zeros((1, 3))
                for d in range(3):
                    shifted = [p.copy() for p in points]
                    shifted[i][d] += eps
                    J[0, d] = (max(0.0, _bend_angle(*shifted) - limit) - excess) / eps
                jacobians[i] = J
        return np.array([excess])

    return error
