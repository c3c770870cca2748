"""Every weight and switch of the estimators, in one object with documented defaults.

Units: metres, seconds, pixels. Sigmas are standard deviations of the factor's residual; a
smaller sigma is a stronger term. Load overrides from TOML or JSON with :func:`load_config`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROBUST_KERNELS = ("none", "huber", "cauchy", "tukey", "geman_mcclure", "gnc")
COVARIANCE_KINDS = ("posterior", "sampling", "debiased")
MOTION_MODELS = ("none", "constant_position", "constant_velocity")
TEMPORAL_KERNELS = ("gaussian", "student_t", "mixture")
ASSOCIATION_MODES = ("auto", "always", "never")


@dataclass(frozen=True)
class Range:
    """The finite values a numeric field accepts: ``low`` to ``high``, each end closed unless
    ``open_low`` / ``open_high``; ``off_at_or_below``: values at or below it also pass (they
    switch the term off).

    Real recordings stay well inside every range. The sigmas' bounds are also what keeps the
    solvers working: iSAM2 (no damping) fails with IndeterminantLinearSystem once one term's
    weight outgrows another's on the same joint by about 1e7 to 1e8 (measured on simulated
    4-camera sequences with 30% dropouts: sigma_px 0.01 px, or a 10 m fallback prior, already
    fail); every combination of the sigmas' range ends below was solved by both solvers with
    both motion models."""

    low: float
    high: float
    open_low: bool = False
    open_high: bool = False
    off_at_or_below: float | None = None

    def __contains__(self, value) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False  # (an int is finite, and may be too big for a float)
        if self.off_at_or_below is not None and value <= self.off_at_or_below:
            return True
        above = value > self.low if self.open_low else value >= self.low
        below = value < self.high if self.open_high else value <= self.high
        return above and below

    def __str__(self) -> str:
        text = f"{'(' if self.open_low else '['}{self.low:g}, {self.high:g}{')' if self.open_high else ']'}"
        if self.off_at_or_below is not None:
            text += f" (or <= {self.off_at_or_below:g} to switch it off)"
        return text


def _ranged(default, low: float, high: float, **bounds):
    """A numeric field with its default and the :class:`Range` its value must lie in."""
    return field(default=default, metadata={"range": Range(low, high, **bounds)})


# Frame counts: 10^6 frames is 9 hours at 30 fps; more is a typo, and windows or warm-ups that
# long would only hold memory.
MAX_FRAMES = 1_000_000
# The temporal prior's sigmas where the data cannot tell (and before a stream's first fit).
DEFAULT_SIGMA_VELOCITY = 0.5
DEFAULT_SIGMA_ACCELERATION = 5.0
# The bone-length and palm priors' sigmas (m) where the data cannot tell, and what a stream uses
# for a null one.
DEFAULT_BONE_SIGMA = 0.004
DEFAULT_PALM_SIGMA = 0.004
# A hand's bones are millimetres to centimetres long (the thumb's metacarpal about 5 cm).
BONE_LENGTH_RANGE = Range(1e-3, 1.0)
# A monitored volume's bounds, in rig metres: a room is metres across; beyond 1 km is a typo (or
# millimetres).
VOLUME_BOUND_RANGE = Range(-1000.0, 1000.0)


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field.

    ``field`` is the offending field's name where there is one (the service reports it as a
    field path), None for an error about the whole file.
    """

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


@dataclass
class EstimatorConfig:
    # -- observations ----------------------------------------------------------------------
    min_confidence: float = _ranged(0.1, 0.0, 1.0)
    """Observations under this confidence are dropped (the published method uses 0.1). [0, 1]:
    a confidence."""
    wrist_confidence: float | None = _ranged(None, 0.0, 1.0, open_low=True)
    """If set, every observed wrist gets this confidence (the published method uses 1.0).
    Null or (0, 1]: a confidence (0 would drop every wrist)."""
    sigma_px: float | None = _ranged(None, 0.3, 100.0)
    """Pixel noise (per axis) of an observation of confidence 1; confidence c gives
    sigma_px / sqrt(c). None: estimated from the data, from the robust DLT's inlier residuals
    (so one configuration serves 720p webcams and 4K cameras alike). Null or [0.3, 100]: no hand
    keypoint detector is better than a third of a pixel (the estimate's own floor,
    initialisation.MIN_PIXEL_SIGMA), and the incremental solver fails from 0.01 px (1e-300 makes the weights infinite); 100 px is a hand's width in a 4K image, an
    observation that says nothing."""
    robust_kernel: str = "huber"
    """One of none, huber, cauchy, tukey, geman_mcclure, gnc (gnc: batch only, graduated
    non-convexity with a truncated-least-squares loss; the incremental solver uses
    geman_mcclure, the loss it anneals towards, instead)."""
    robust_threshold: float | None = _ranged(None, 0.01, 100.0)
    """The kernel's parameter in units of sigma; None: the value giving 95% efficiency on
    Gaussian noise (huber 1.345, cauchy 2.385, tukey 4.685, geman_mcclure 2.985). Null or
    [0.01, 100]: below, every residual is an outlier; above, no kernel is robust any more."""
    # -- initialisation ----------------------------------------------------------------------
    outlier_threshold_px: float | None = _ranged(None, 0.1, 1e7)
    """Views further than this from the robust DLT are outliers for initialisation and for the
    reported view counts; None: 4 x the data's robust residual spread, at least 4 px. Null or
    [0.1, 1e7]: the incremental smoother puts its own estimate here, which must always fit
    (detections lie within 1.5 image sizes of the centre of at most 100000 px images, so
    residuals stay under 1e6 px)."""
    gate_factor: float = _ranged(2.0, 0.0, 100.0)
    """Observations further than gate_factor x the outlier threshold from the robust DLT of
    their joint are left out of the factor graph (0 disables): the robust kernel alone still
    lets a 100 px mistake pull with a Huber kernel's constant force. [0, 100]: beyond 100 x the
    outlier threshold nothing is ever gated."""
    fallback_prior_sigma: float = _ranged(0.10, 0.01, 0.3)
    """A weak prior (m) on joints initialised without triangulation (previous frame or the
    canonical hand), so a joint no camera sees cannot make the system singular. [0.01, 0.3]:
    stronger than 1 cm it would hold a joint where its first guess put it; weaker than 30 cm
    (more than a hand's span) says nothing more, and its weight starts to vanish beside the
    cameras' (10 m fails in iSAM2, 1e300 in both solvers)."""
    # -- temporal smoothness -------------------------------------------------------------------
    motion_model: str = "constant_velocity"
    """none, constant_position (a between-factor per joint and frame pair) or
    constant_velocity (a three-frame factor on the second difference)."""
    incremental_motion_model: str | None = "constant_position"
    """The incremental smoother's motion model; None: the same as motion_model. Measured
    (bench/bench_core.py, docs/benchmarks.md): for a causal estimate constant velocity gains
    1-7% MPJPE but costs about 35% more per frame (its three-frame factors double iSAM2's
    root clique), so streams default to constant position."""
    sigma_velocity: float | None = _ranged(None, 1e-3, 10.0)
    """constant_position: m/s; the displacement over dt has sigma sigma_velocity * dt. None (the
    default): learnt per hand from the data (motion_noise.py; a stream fits it after 1, 3 and
    10 x bone_warmup_frames frames, with DEFAULT_SIGMA_VELOCITY until the first fit, then
    freezes it; batch cross-validates it). Null or [0.001, 10]: 1 mm/s already holds the
    hand still (1e-300 makes the weight infinite); a hand never moves at 10 m/s."""
    sigma_acceleration: float | None = _ranged(None, 0.1, 1000.0)
    """constant_velocity: m/s^2; the velocity change over a frame pair has sigma
    sigma_acceleration * (dt1 + dt0) / 2. None (the default): learnt per hand, as
    sigma_velocity (batch: cross-validated, motion_noise.py); within 5% of the best fixed value
    on every simulated level, speed and detector measured, where no fixed value was
    (docs/estimation.md "The motion noise"). Null or
    [0.1, 1000]: the same reasoning as sigma_velocity, one derivative up (a hand's acceleration
    stays within a few hundred m/s^2; 0.001 fails in iSAM2)."""
    temporal_kernel: str = "gaussian"
    """Batch: the temporal factors' noise, scaled by the hand's motion sigma: gaussian, or a
    heavy-tailed kernel that lets a fast reach's large accelerations cost less than their
    square (student_t: 3 degrees of freedom; mixture: two Gaussians fitted to the residuals by
    EM), solved by reweighting the temporal factors from the last solution (temporal_kernel.py;
    docs/estimation.md "A heavy-tailed temporal kernel"). Streams keep gaussian."""
    max_gap_s: float = _ranged(0.5, 0.0, 86_400.0, open_low=True)
    """Frames further apart than this are not linked in time (the hand starts a new segment).
    (0, 86400]: a day."""
    single_view_bridge_frames: int = _ranged(5, 0, MAX_FRAMES)
    """Batch: a hand seen by one view only (too few joints triangulate) still gets an estimate
    in a gap of at most this many frames between two time-linked frames where it is seen by 2
    or more views: the temporal and bone priors fix its depth along the view's rays. Such
    hand-frames are marked single_view (docs/formats.md) and carry a larger covariance along
    the ray. 0: never. [0, MAX_FRAMES]; the default was measured (docs/benchmarks.md,
    "Hands seen by one camera")."""
    single_view_end_frames: int = _ranged(0, 0, MAX_FRAMES)
    """Batch: likewise for a hand seen by one view in the frames just before its track starts
    or after it ends (within this many frames and max_gap_s of the nearest frame seen by 2
    views): only one end fixes its depth, so its covariance grows with the distance. 0: never.
    [0, MAX_FRAMES]; measured as single_view_bridge_frames: 5 adds hand-frames at no cost in
    held-out error on the real recording, but off by default as the simulator's L2 seen by 4
    cameras then scores 0.5 % worse over all its joints (the added ones are harder)."""
    single_view_gate_m: float = _ranged(0.05, 0.005, 1.0)
    """A view bridges a hand-frame only where its detections lie within this (the median over
    the joints, metres at the hand's depth) of where the frames seen by 2 views around it put
    the hand: a single view has no other to outvote a wrong detection (the other hand, a swapped
    label). [0.005, 1]: as association_gate_m; the default was measured as
    single_view_bridge_frames."""
    # -- skeleton --------------------------------------------------------------------------
    bone_sigma: float | None = _ranged(None, 1e-4, 0.1, off_at_or_below=0.0)
    """Bone-length factor sigma (m); 0 or less disables the bone-length factors. None (the
    default): learnt per hand and bone from the spread of the robust DLT's bone-length samples
    (batch: shape_noise.py; docs/estimation.md "The bone-length and palm priors' strength";
    streams use DEFAULT_BONE_SIGMA, 4 mm). Else [0.0001, 0.1]: 0.1 mm is below any bone's
    variation (1e-6 already fails in iSAM2); 10 cm is longer than most of the hand's bones."""
    bone_lengths: list[list[float]] | None = None
    """A hand profile: per hand slot, 20 bone lengths in skeleton.BONES order. None: estimated
    from the data (median of well-triangulated frames; defaults where too few). Each length
    within [0.001, 1] m (BONE_LENGTH_RANGE): a hand's bones are millimetres to centimetres, so
    a length in millimetres (35 for 3.5 cm) is refused."""
    shape_prior: bool = True
    """Fix the distances across the nearly rigid palm (skeleton.PALM_PAIRS): the rotation
    invariant shape-consistency prior."""
    palm_sigma: float | None = _ranged(None, 1e-4, 0.1)
    """Palm shape prior sigma (m). None (the default): learnt per hand and palm distance, as
    bone_sigma (streams: DEFAULT_PALM_SIGMA, 4 mm). Else [0.0001, 0.1] as bone_sigma."""
    joint_limits: bool = False
    """Biomechanical bend-angle limits per finger joint (off: the published ablation found
    them harmful). A slow Python factor, only for experiments."""
    joint_limit_sigma: float = _ranged(0.05, 1e-3, 1.0)
    """Radians beyond the limit that cost one sigma. [0.001, 1]: a thousandth of a radian is
    already a hard wall; beyond a radian (57 degrees) the limits do nothing."""
    min_bone_samples: int = _ranged(10, 1, MAX_FRAMES)
    """Frames needed to estimate a bone's length from the data. [1, MAX_FRAMES]."""
    # -- solvers -------------------------------------------------------------------------------
    max_iterations: int = _ranged(30, 1, 10_000)
    """Levenberg-Marquardt iterations per batch window. [1, 10000]: LM converges in tens;
    GTSAM's setMaxIterations takes a C int (1e18 fails there, in the middle of a smooth)."""
    relative_error_tol: float = _ranged(1e-4, 1e-12, 1.0, open_high=True)
    """Levenberg-Marquardt stops when an iteration lowers the cost by less than this share.
    Measured on simulated L2 (300 frames, bench/bench_eval.py's setting): 1e-4 took 8.3 s for
    1.89 mm, 3e-3 2.6 s for 1.97 mm (the last iterations are mostly rejected trial steps).
    [1e-12, 1): below 1e-12 the cost's own rounding decides; 1 would stop at once."""
    batch_window: int = _ranged(300, 2, MAX_FRAMES)
    """Frames per batch window; long sequences are solved in overlapping windows.
    [2, MAX_FRAMES]."""
    batch_overlap: int = _ranged(30, 0, MAX_FRAMES - 1)
    """Frames shared by consecutive windows; blended linearly. [0, batch_window)."""
    workers: int = _ranged(1, 1, 1024)
    """Processes for batch windows (GTSAM holds the GIL while it solves), used once a recording
    has batch.MIN_PARALLEL_OBSERVATIONS observations (smaller ones cost more to send across
    than they take to solve). [1, 1024]: more processes than any machine's cores only compete."""
    incremental_window: int = _ranged(15, 2, 10_000)
    """Frames kept in the incremental smoother before it re-roots on a marginal prior, which
    keeps its per-frame cost flat however long the stream runs. [2, 10000]: a longer window
    makes each frame slower than real time."""
    relinearize_threshold: float = _ranged(0.002, 1e-9, 1.0)
    """iSAM2 relinearisation threshold (m): a joint whose estimate has moved this far from its
    linearisation point is relinearised. A stream's only nonlinear factors are the bone and
    palm lengths (its projections and time links are linear), whose linearisation error after
    a move d across a bone of length L is about d^2 / 2L: at 2 mm and a 2 cm bone 0.1 mm, a
    fortieth of their 4 mm sigma. So the threshold follows the skeleton, not the motion prior:
    at 0.5 mm a learnt (tighter) motion prior, which moves more of the window with each frame,
    relinearised 2.2x the joints per frame of sigma_velocity 0.5 (docs/benchmarks.md "A
    stream's per-frame work and its motion prior"). [1e-9, 1]: below a nanometre every update
    relinearises everything; above 1 m nothing ever is."""
    bone_warmup_frames: int = _ranged(30, 1, MAX_FRAMES)
    """Incremental: frames over which what the data must tell is estimated, then frozen: the
    bone lengths (refined each frame from the fifth on), the pixel noise and the outlier
    threshold (when those are None); a null motion sigma is fitted after 1, 3 and 10 times this
    many frames. [1, MAX_FRAMES]."""
    interpolate_frames: int = _ranged(10, 0, MAX_FRAMES)
    """A joint without 2 views is still reported valid within this many frames of one with 2.
    [0, MAX_FRAMES]."""
    compute_covariance: bool = False
    """Each joint's marginal 3x3 covariance and its cross-covariances with itself 1 and 2 frames
    before (1 to 4 for the sampling and debiased kinds; Poses.covariance, Poses.lag_covariance),
    batch and incremental (each frame's as it is emitted). Off by default: at L1 they add about a third of batch's solve time
    (docs/estimation.md, "Batch's covariances"), and to incremental's frames one joint marginal
    per hand ("Incremental's covariances")."""
    covariance_kind: str = "posterior"
    """Which covariances compute_covariance gives (docs/estimation.md, "Batch's covariances"):
    "posterior", the inverse of the graph's information at the estimate H^-1 (Laplace's
    approximation, what gtsam.Marginals computes), or "sampling" (batch only, not with
    robust_kernel "gnc"; estimate(method="incremental") refuses it, and a live session's stream
    computes its filter's posterior whatever this says), H^-1 G H^-1 with G the projections' share of H: how the estimate
    would spread over re-drawn keypoints with the priors held, the error model whose roughness
    is the noise's through the smoother rather than the motion prior's (the motion metrics'
    intervals, docs/kinematics.md); or "debiased" (batch only, as "sampling"): batch also
    estimates its own smoothing bias (Poses.smoothing_bias, b = -H^-1 J^T r at the estimate: the
    priors' pull, r their residuals, mostly the temporal factors' -H^-1 Q x), and the covariances
    are those of the debiased estimate joints - b over re-drawn keypoints, (2 H^-1 - H^-1 G H^-1) G (2 H^-1 - H^-1 G H^-1)
    (posterior.debiased_inverse): the motion metrics of high derivatives computed from it are
    nearly unbiased, at the cost of more noise."""
    # -- association (several people: association.py) -------------------------------------------
    association: str = "auto"
    """Which detections go through the cross-view association (multiperson.py) before a
    solver: "auto" those without identities (``Detections.assigned`` False: a file whose hands
    have no track id), "always" every recording, its hand slots then taken as the detector's
    side labels only (a view whose labels are swapped is recovered), "never" none: every slot
    is solved as one hand across views and time, as before the association (for a file
    without track ids whose views list at most one hand of each side, that takes the side
    labels as the identities)."""
    association_gate_m: float = _ranged(0.05, 0.005, 1.0)
    """A view's 2D hand can belong to a 3D hand track when the confidence-weighted mean distance
    of its joints from the track's predicted projection is under this, measured in metres at
    the track's depth (pixels x depth / focal length); the same bound holds two views' rays of
    a new hand together. Metres rather than pixels, so one gate serves a 720p webcam at 2 m and
    a 4K camera at 1 m: the detector's noise (a few mm at the hand) and a frame's prediction
    error (a few mm at 1 m/s) stay far under it, while two hands are rarely within 5 cm joint
    for joint. This is the least gate: the association widens it to 5 times the median matching
    distance of the hands it has matched (up to 0.25 m), since coarse cameras and a real
    detector put 2D hands centimetres off (the real caliscope recording: a median 22 mm), and it
    widens while a track is unseen. [0.005, 1]: under 5 mm the detector's own noise breaks
    matches; beyond 1 m every hand in the room fits."""
    max_people: int = _ranged(4, 1, 100)
    """At most this many people (2 hand tracks each) are tracked at once; more new hands start
    no tracks. [1, 100]."""
    track_confirm_frames: int = _ranged(3, 1, 1000)
    """A new hand track is reported once it has been triangulated in this many consecutive
    frames, so a one-frame phantom (two views' stray hands agreeing by chance) never is; a
    person is tracked within this many frames of being seen by 2 views. [1, 1000]."""
    monitored_volume: list[float] | None = None
    """Where people are tracked: an axis-aligned box [xmin, xmax, ymin, ymax, zmin, zmax] in rig
    metres. A new hand track starts only with its wrist inside it, and a track whose wrist has
    been outside it for longer than max_gap_s ends, so a person outside the monitored area (a
    bystander seen through a door, a nurse at the wall) leaves no lasting track. None: the
    whole room. Each bound within [-1000, 1000] (VOLUME_BOUND_RANGE), each minimum below its
    maximum."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        def check(cond, name, expected):
            if not cond:
                got = repr(getattr(self, name))
                got = got if len(got) <= 60 else got[:57] + "..."
                raise ConfigError(f"config field {name!r} must be {expected}, got {got}", field=name)

        # Types first, from the annotations, so the range checks below compare numbers.
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), str(f.type)
            optional = "None" in kind
            if value is None:
                check(optional, f.name, f"a {kind.split(' |')[0]}")
            elif kind.startswith("bool"):
                check(isinstance(value, bool), f.name, "true or false")
            elif kind.startswith("int"):
                check(isinstance(value, int) and not isinstance(value, bool), f.name, "an integer")
            elif kind.startswith("float"):
                check(isinstance(value, (int, float)) and not isinstance(value, bool), f.name, "a number" + (" or null" if optional else ""))
            elif kind.startswith("str"):
                check(isinstance(value, str), f.name, "a string")

        # Then every number's range (finite, and where the solver cannot be broken).
        for f in dataclasses.fields(self):
            allowed, value = f.metadata.get("range"), getattr(self, f.name)
            if allowed is not None and value is not None:
                check(value in allowed, f.name, ("null or " if "None" in str(f.type) else "") + f"finite within {allowed}")

        check(self.robust_kernel in ROBUST_KERNELS, "robust_kernel", f"one of {ROBUST_KERNELS}")
        check(self.motion_model in MOTION_MODELS, "motion_model", f"one of {MOTION_MODELS}")
        check(self.temporal_kernel in TEMPORAL_KERNELS, "temporal_kernel", f"one of {TEMPORAL_KERNELS}")
        check(self.association in ASSOCIATION_MODES, "association", f"one of {ASSOCIATION_MODES}")
        check(self.covariance_kind in COVARIANCE_KINDS, "covariance_kind", f"one of {COVARIANCE_KINDS}")
        check(
            self.covariance_kind == "posterior" or self.robust_kernel != "gnc",
            "covariance_kind",
            "'posterior' with robust_kernel 'gnc' (GTSAM linearises GNC's graph whole: the projections' share is not apart)",
        )
        check(
            self.incremental_motion_model is None or self.incremental_motion_model in MOTION_MODELS,
            "incremental_motion_model",
            f"null or one of {MOTION_MODELS}",
        )
        check(self.batch_overlap < self.batch_window, "batch_overlap", "within [0, batch_window)")
        if self.bone_lengths is not None:
            ok = isinstance(self.bone_lengths, (list, tuple)) and all(
                isinstance(hand, (list, tuple))
                and len(hand) == 20
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and v in BONE_LENGTH_RANGE for v in hand)
                for hand in self.bone_lengths
            )
            check(ok, "bone_lengths", f"a list per hand slot of 20 lengths (m) within {BONE_LENGTH_RANGE}")
        if self.monitored_volume is not None:
            box = self.monitored_volume
            ok = (
                isinstance(box, (list, tuple))
                and len(box) == 6
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and v in VOLUME_BOUND_RANGE for v in box)
                and all(low < high for low, high in zip(box[0::2], box[1::2]))
            )
            check(ok, "monitored_volume", f"null or [xmin, xmax, ymin, ymax, zmin, zmax] (m) within {VOLUME_BOUND_RANGE}, each minimum below its maximum")

    @property
    def streaming_motion_model(self) -> str:
        """The motion model the incremental smoother uses."""
        return self.incremental_motion_model or self.motion_model

    def replace(self, **changes) -> "EstimatorConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "EstimatorConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown config field(s) {unknown}; known fields: {sorted(known)}", field=unknown[0])
        return cls(**values)


def load_config(path: str | Path) -> EstimatorConfig:
    """An EstimatorConfig from a TOML or JSON file; missing fields keep their defaults."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"{path}: cannot read config file ({error.strerror})") from None
    try:
        values = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as error:
        raise ConfigError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {error}") from None
    if isinstance(values, dict) and "estimator" in values and isinstance(values["estimator"], dict):
        values = values["estimator"]
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: expected a table of config fields")
    try:
        return EstimatorConfig.from_dict(values)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}", field=error.field) from None


__all__ = [
    "EstimatorConfig", "ConfigError", "Range", "load_config", "ROBUST_KERNELS", "MOTION_MODELS", "TEMPORAL_KERNELS", "MAX_FRAMES", "BONE_LENGTH_RANGE", "VOLUME_BOUND_RANGE",
]  # fmt: skip
