"""The temporal prior's strength learnt from the data: the motion noise of each hand.

The factor graph's motion model says that a joint's k-th difference over time is Gaussian: the
displacement over dt has sigma ``sigma_velocity * dt`` (constant position, k = 1), the velocity
change over a frame pair sigma ``sigma_acceleration * (dt0 + dt1) / 2`` (constant velocity,
k = 2). Its sigma is learnt here per hand by maximising the marginal likelihood of that model
on the hand's robust-DLT tracks: each joint and axis is a linear-Gaussian state-space series
(the motion prior) observed through the DLT with a noise of its own, a nuisance learnt jointly.
The DLT's noise is exactly what makes a naive estimate (the spread of the DLT's own second
differences) useless at 30 fps, where it dominates; the marginal likelihood separates the two
from how the differences grow with the lag. Per series the posterior precision is banded (k
off-diagonals), and a hand's series concatenate into one banded system, so a likelihood costs
one banded Cholesky: about a millisecond for a hand's 300 frames. The DLT noise's scale has a
closed form given the ratio of the two sigmas, so the fit searches that ratio alone (about 20
likelihoods). Measured effect and cost: docs/estimation.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded
from scipy.optimize import minimize

from .config import DEFAULT_SIGMA_ACCELERATION, DEFAULT_SIGMA_VELOCITY, EstimatorConfig
from .skeleton import NUM_JOINTS

# The difference order of each motion model's prior (its null space: k free values per series).
MODEL_ORDER = {"constant_position": 1, "constant_velocity": 2}
# Each motion model's config field and the value it takes where the data cannot tell.
SIGMA_FIELD = {"constant_position": "sigma_velocity", "constant_velocity": "sigma_acceleration"}
DEFAULT_SIGMA = {"constant_position": DEFAULT_SIGMA_VELOCITY, "constant_velocity": DEFAULT_SIGMA_ACCELERATION}
# The DLT noise (m, per axis) the fit starts from and the range it may take: far below a
# millimetre, no detector; beyond 10 cm, no hand.
_START_DLT_SIGMA = 0.003
_DLT_SIGMA_BOUNDS = (1e-5, 0.1)
# A joint's series in a segment counts only with this many observed frames beyond the prior's
# null space: fewer say nothing about the noise.
MIN_OBSERVED_BEYOND_ORDER = 3
# The DLT's noise is a Student-t of this many degrees of freedom, fitted in this many EM rounds:
# occluded views and gross detections put outliers in the DLT that a Gaussian makes the motion
# explain (its sigma came out twice the best on L2).
STUDENT_DOF = 3.0
ROBUST_ROUNDS = 3
# Cross-validation: folds, and the grid of motion sigmas it compares, in ratios to the
# likelihood's (which overestimates on moving scenes: docs/estimation.md).
CV_FOLDS = 10
CV_RANGE = (1.0 / 8.0, 2.0)
CV_STEP = np.sqrt(2.0)
# How far the held-out score must vary across the grid, in its standard errors, before its
# minimum is trusted: below the first, not at all (the likelihood's value stands), from the
# second, fully, in between a geometric blend of the two values, so the learnt sigma is
# continuous in the data. Measured: 0.03-0.1 where the DLT noise fits at its bound (every sigma
# predicts the held-out points alike), 4.5 or more on every hand of bench_motion_noise.py's
# scenes (docs/estimation.md).
CV_TRUSTED_SPREAD = (1.0, 4.0)
# Fewer observed values than this in a hand (joints x frames) and its motion noise stays the default.
MIN_SAMPLES = 200


@dataclass(frozen=True)
class _Series:
    """Every joint series of a hand, one after the other: one banded system, block diagonal.

    prior_band: D'D [order + 1, N] in upper banded form (unscaled by the sigma), each series'
    block after the last; observed [N]; values [N, 3] (0 where unobserved); free: the rows of
    D summed over the series (the prior's rank); segments: (first value, joints, times [n]) of
    each time segment, whose joints' series lie one after the other from that value on."""

    prior_band: np.ndarray
    observed: np.ndarray
    values: np.ndarray
    free: int
    segments: tuple[tuple[int, int, np.ndarray], ...]


def _prior_band(times: np.ndarray, order: int) -> np.ndarray:
    """D'D in upper banded form [order + 1, n], D the motion model's differences of a segment
    at ``times`` [n], each row whitened by its time scale (so the prior is D'D / sigma^2)."""
    dt = np.diff(times)
    if order == 1:
        rows = np.stack([-1.0 / dt, 1.0 / dt], axis=1)
    else:
        dt0, dt1 = dt[:-1], dt[1:]
        scale = (dt0 + dt1) / 2.0
        rows = np.stack([1.0 / dt0, -(1.0 / dt0 + 1.0 / dt1), 1.0 / dt1], axis=1) / scale[:, None]
    n = len(times)
    band = np.zeros((order + 1, n))
    for i, row in enumerate(rows):  # row i touches columns i .. i + order
        for a in range(order + 1):
            for b in range(a, order + 1):
                band[order + a - b, i + b] += row[a] * row[b]
    return band


def _segments(links: np.ndarray) -> list[np.ndarray]:
    """Frame indices [n] of each chain of time links (``links`` [T]: the frame each one links
    back to, -1 for none; absent frames link nowhere and nothing links to them)."""
    chains: list[list[int]] = []
    chain_of: dict[int, int] = {}
    for t, prev in enumerate(links.tolist()):
        if prev >= 0 and prev in chain_of:
            chain_of[t] = chain_of.pop(prev)
            chains[chain_of[t]].append(t)
        else:
            chain_of[t] = len(chains)
            chains.append([t])
    return [np.array(c) for c in chains]


def _series(points, valid, times, links, present, order: int) -> _Series | None:
    bands, observed, values, free, segments, offset = [], [], [], 0, [], 0
    for segment in _segments(np.where(present, links, -2)):
        segment = segment[present[segment]]
        if len(segment) < order + MIN_OBSERVED_BEYOND_ORDER:
            continue
        band = _prior_band(times[segment], order)
        joints = 0
        for j in range(NUM_JOINTS):
            seen = valid[segment, j]
            if seen.sum() >= order + MIN_OBSERVED_BEYOND_ORDER:
                # A block's band holds zeros above its first columns, so blocks concatenate.
                bands.append(band)
                observed.append(seen.astype(np.float64))
                values.append(np.where(seen[:, None], points[segment, j], 0.0))
                free += len(segment) - order
                joints += 1
        if joints:
            segments.append((offset, joints, times[segment]))
            offset += joints * len(segment)
    if not bands:
        return None
    return _Series(np.concatenate(bands, axis=1), np.concatenate(observed), np.concatenate(values), free, tuple(segments))


def _negative_log_likelihood(log_sigmas: np.ndarray, series: _Series, order: int, weights: np.ndarray) -> float:
    """-log p(DLT tracks | motion sigma, DLT sigma), up to a constant, summed over the series
    and the three axes (which share one precision matrix); ``weights`` [N] scale each observed
    value's precision (the Student-t noise's current weights, 0 where unobserved)."""
    motion_precision, dlt_precision = np.exp(-2.0 * log_sigmas)
    band = motion_precision * series.prior_band
    band[order] += dlt_precision * weights
    try:
        factor = cholesky_banded(band)
    except np.linalg.LinAlgError:
        return np.inf
    rhs = dlt_precision * weights[:, None] * series.values
    fitted = cho_solve_banded((factor, False), rhs)
    log_det = 2.0 * np.log(factor[order]).sum()
    quadratic = dlt_precision * np.sum(weights[:, None] * series.values**2) - np.sum(rhs * fitted)
    log_likelihood = 1.5 * (series.free * np.log(motion_precision) + series.observed.sum() * np.log(dlt_precision) - log_det)
    return -(log_likelihood - 0.5 * quadratic)


def _smoothed(series: _Series, order: int, motion_sigma: float, dlt_sigma: float, weights: np.ndarray) -> np.ndarray:
    """[N, 3] the posterior mean of every series given both sigmas and the values' weights [N]."""
    band = series.prior_band / motion_sigma**2
    band[order] += weights / dlt_sigma**2
    return cho_solve_banded((cholesky_banded(band), False), weights[:, None] * series.values / dlt_sigma**2)


def _profiled_likelihood(log_ratio: float, series: _Series, order: int, weights: np.ndarray) -> tuple[float, float]:
    """-log p(DLT tracks | motion sigma / DLT sigma = exp(log_ratio), best DLT sigma), as
    :func:`_negative_log_likelihood`, and that log DLT sigma.

    At a fixed ratio the precision matrix is the DLT precision p times a fixed B (the prior's
    band over the ratio squared plus the weights), so the likelihood in p is
    1.5 c log p - p Q / 2 (c = free + observed - values, Q the fitted quadratic form): best at
    p = 3 c / Q, clipped to the DLT noise's range (exactly the best within it: the likelihood
    is concave in log p). One banded Cholesky per ratio, and a search in one dimension."""
    ratio_precision = np.exp(-2.0 * log_ratio)  # motion precision / DLT precision
    band = ratio_precision * series.prior_band
    band[order] += weights
    try:
        factor = cholesky_banded(band)
    except np.linalg.LinAlgError:
        return np.inf, np.log(_START_DLT_SIGMA)
    rhs = weights[:, None] * series.values
    quadratic = np.sum(rhs * series.values) - np.sum(rhs * cho_solve_banded((factor, False), rhs))
    count = series.free + series.observed.sum() - series.observed.size
    if not quadratic > 0.0:  # the tracks fitted exactly (or a numerical breakdown): no noise to tell
        return np.inf, np.log(_START_DLT_SIGMA)
    log_dlt_sigma = float(np.clip(-0.5 * np.log(3.0 * count / quadratic), *np.log(_DLT_SIGMA_BOUNDS)))
    dlt_precision = np.exp(-2.0 * log_dlt_sigma)
    log_det = 2.0 * np.log(factor[order]).sum()
    log_likelihood = 1.5 * (series.free * np.log(ratio_precision) + count * np.log(dlt_precision) - log_det)
    return -(log_likelihood - 0.5 * dlt_precision * quadratic), log_dlt_sigma


def _likelihood_fit(series: _Series, order: int, start: np.ndarray, limits, rounds: int) -> tuple[float, float, np.ndarray] | None:
    """The maximum-likelihood motion sigma and the DLT's noise (its scale, m, and each value's
    weight [N]): Gaussian for ``rounds`` 1, else a Student-t fitted by EM in that many rounds.

    Each round maximises the marginal likelihood of both sigmas given the weights (Nelder-Mead
    in their log ratio, from the last round's, the DLT sigma profiled out; in both log-sigmas
    where the motion sigma's best is beyond its limits), then reweights each value by its
    residual from the posterior mean. None when a likelihood is not finite."""
    weights = series.observed.copy()
    # Per observed value, so the tolerances mean the same for any length; Nelder-Mead needs
    # no gradient: about 20 likelihoods in one dimension, 40 in two (L-BFGS-B's numeric
    # gradient took 75).
    scale = 1.0 / series.observed.sum()
    (motion_low, motion_high), (dlt_low, dlt_high) = limits
    x = start
    for _ in range(rounds):
        profiled = lambda r: scale * _profiled_likelihood(r[0], series, order, weights)[0]  # noqa: E731
        ratio_limits = [(motion_low - dlt_high, motion_high - dlt_low)]
        result = minimize(profiled, [x[0] - x[1]], method="Nelder-Mead", bounds=ratio_limits, options={"xatol": 1e-3, "fatol": 1e-3})
        if not np.isfinite(result.fun):
            return None
        log_dlt_sigma = _profiled_likelihood(result.x[0], series, order, weights)[1]
        x = np.array([result.x[0] + log_dlt_sigma, log_dlt_sigma])
        if not motion_low <= x[0] <= motion_high:
            objective = lambda z: scale * _negative_log_likelihood(z, series, order, weights)  # noqa: E731
            x[0] = np.clip(x[0], motion_low, motion_high)
            result = minimize(objective, x, method="Nelder-Mead", bounds=limits, options={"xatol": 1e-3, "fatol": 1e-3})
            if not np.isfinite(result.fun):
                return None
            x = result.x
        if rounds == 1:
            break
        motion_sigma, dlt_sigma = np.exp(x)
        residual2 = np.sum((series.values - _smoothed(series, order, motion_sigma, dlt_sigma, weights)) ** 2, axis=1)
        weights = series.observed * (STUDENT_DOF + 3.0) / (STUDENT_DOF + residual2 / dlt_sigma**2)
    motion_sigma, dlt_sigma = np.exp(x)
    return float(motion_sigma), float(dlt_sigma), weights


def _held_out_errors(series: _Series, order: int, motion_sigmas: np.ndarray, dlt_sigma: float, weights: np.ndarray) -> np.ndarray:
    """[G, F] for each motion sigma of ``motion_sigmas`` [G] and each of the CV_FOLDS folds, the
    weighted squared error of the fold's values predicted with the fold held out (every
    CV_FOLDS-th value of each series is one fold's).

    Each time segment's systems (motion precision x D'D + diag(data precision)) x = rhs, one per
    sigma, fold and joint [G, F, J], are solved at once: a banded Cholesky along time, each step
    vectorised over the systems, the held-out errors summed as the back substitution reaches
    them: one pass instead of a LAPACK banded solve per sigma and fold (docs/benchmarks.md
    "The motion-noise learner's cost")."""
    errors = np.zeros((len(motion_sigmas), CV_FOLDS))
    precision = (1.0 / np.asarray(motion_sigmas) ** 2)[:, None, None]  # [G, 1, 1]
    for offset, joints, times in series.segments:
        n = len(times)
        band = series.prior_band[:, offset : offset + n]  # D'D, alike for the segment's joints
        block = slice(offset, offset + joints * n)
        values = np.ascontiguousarray(series.values[block].reshape(joints, n, 3).transpose(1, 0, 2))  # [n, J, 3]
        weight = weights[block].reshape(joints, n).T  # [n, J]
        fold = np.arange(offset, offset + joints * n).reshape(joints, n).T % CV_FOLDS  # [n, J]
        held = (fold[:, None, :] == np.arange(CV_FOLDS)[:, None]) & (series.observed[block].reshape(joints, n).T > 0)[:, None, :]  # [n, F, J]
        kept = np.where(held, 0.0, weight[:, None, :]) / dlt_sigma**2  # [n, F, J]
        root = np.empty((n,) + precision.shape[:1] + kept.shape[1:])  # L[t, t] [n, G, F, J]
        lower = np.zeros((order + 1,) + root.shape)  # lower[d, t] = L[t, t - d]
        z = np.empty(root.shape + (3,))
        for t in range(n):
            for d in range(min(order, t), 0, -1):
                entry = precision * band[order - d, t]
                for m in range(d + 1, min(order, t) + 1):
                    entry = entry - lower[m, t] * lower[m - d, t - d]
                lower[d, t] = entry / root[t - d]
            root[t] = np.sqrt(precision * band[order, t] + kept[t] - np.sum(lower[1:, t] ** 2, axis=0))
            entry = (kept[t][..., None] * values[t]) - sum(lower[d, t][..., None] * z[t - d] for d in range(1, min(order, t) + 1))
            z[t] = entry / root[t][..., None]
        x = z  # overwritten from the end: x[t] needs z[t] and the x after it only
        for t in range(n - 1, -1, -1):
            entry = z[t] - sum(lower[d, t + d][..., None] * x[t + d] for d in range(1, min(order, n - 1 - t) + 1))
            x[t] = entry / root[t][..., None]
            squared = np.sum((values[t] - x[t]) ** 2, axis=-1)  # [G, F, J]
            errors += np.sum(np.where(held[t], weight[t] * squared, 0.0), axis=2)
    return errors


def _prepared(points, valid, times, links, present, model, start, bounds):
    """A hand's series and the likelihood's starting point and limits, or None when its tracks
    are too short to tell."""
    prepared = motion_series(points, valid, times, links, present, model)
    if prepared is None:
        return None
    series, order = prepared
    x0 = np.log([np.clip(start, *bounds), _START_DLT_SIGMA])
    limits = [tuple(np.log(bounds)), tuple(np.log(_DLT_SIGMA_BOUNDS))]
    return series, order, x0, limits


@dataclass
class MotionSigmaSearch:
    """The stream's fit of one hand's motion sigma, resumable: a golden-section search for the
    maximum of the profiled marginal likelihood (Gaussian DLT noise) in the log ratio of the
    motion sigma to the DLT's, then one likelihood above it for the upper end of the motion
    sigma's likelihood interval (:meth:`result`), one likelihood per :meth:`step`, so that a
    stream may spread a fit over several frames (at 300 frames a likelihood takes about 0.75 ms,
    the whole fit about 24). Its state is a few floats (a checkpoint keeps it); the series it
    searches on is rebuilt from the tracks when not at hand (:func:`motion_series`).

    frames: how many of the hand's warm-up frames it fits on; low, high: the bracket; inner:
    [(log ratio, -log likelihood or None before it is evaluated, log DLT sigma)] of the two
    inner points, lower first; probe: -log likelihood UPPER_PROBE above the maximum's log motion
    sigma (the DLT sigma the maximum's), None before it is evaluated."""

    frames: int
    low: float
    high: float
    inner: list
    probe: float | None = None

    @classmethod
    def start(cls, frames: int, bounds: tuple[float, float]) -> "MotionSigmaSearch":
        """A search over every ratio the bounds of the motion sigma (``bounds``, the config
        field's) and of the DLT's noise allow."""
        (motion_low, motion_high), (dlt_low, dlt_high) = np.log(bounds), np.log(_DLT_SIGMA_BOUNDS)
        low, high = motion_low - dlt_high, motion_high - dlt_low
        search = cls(frames, float(low), float(high), [])
        search.inner = [[search._point(0), None, None], [search._point(1), None, None]]
        return search

    def _point(self, side: int) -> float:
        step = _INVERSE_GOLDEN * (self.high - self.low)
        return float(self.high - step if side == 0 else self.low + step)

    @property
    def _bracketed(self) -> bool:
        return self.high - self.low <= _SEARCH_TOLERANCE and all(p[1] is not None for p in self.inner)

    @property
    def done(self) -> bool:
        return self._bracketed and self.probe is not None

    def step(self, series: _Series, order: int) -> None:
        """One likelihood more: an inner point not yet evaluated, else shrink the bracket
        towards the better inner point and evaluate the new one; once bracketed, the probe."""
        if self._bracketed:
            ratio, _, log_dlt_sigma = self._maximum()
            log_sigmas = np.array([ratio + log_dlt_sigma + UPPER_PROBE, log_dlt_sigma])
            self.probe = float(_negative_log_likelihood(log_sigmas, series, order, series.observed))
            return
        pending = next((p for p in self.inner if p[1] is None), None)
        if pending is None:
            (c, fc, lc), (d, fd, ld) = self.inner
            if fc < fd:
                self.high = d
                self.inner = [[self._point(0), None, None], [c, fc, lc]]
            else:
                self.low = c
                self.inner = [[d, fd, ld], [self._point(1), None, None]]
            pending = next(p for p in self.inner if p[1] is None)
        value, log_dlt_sigma = _profiled_likelihood(pending[0], series, order, series.observed)
        pending[1], pending[2] = float(value), float(log_dlt_sigma)

    def _maximum(self) -> list:
        return min(self.inner, key=lambda p: p[1])

    def maximum_likelihood(self, bounds: tuple[float, float]) -> float | None:
        """The maximum-likelihood motion sigma, within ``bounds``; None when no likelihood was
        finite."""
        ratio, value, log_dlt_sigma = self._maximum()
        if not np.isfinite(value):
            return None
        return float(np.clip(np.exp(ratio + log_dlt_sigma), *bounds))

    def result(self, bounds: tuple[float, float], joints: float) -> float | None:
        """The fitted motion sigma, within ``bounds``: the upper end of its likelihood interval,
        where the hand's likelihood has dropped by half from its maximum (the quadratic in log
        sigma through the maximum and the probe, the DLT sigma held at the maximum's); the
        maximum-likelihood sigma where the probe's likelihood is not finite or not below the
        maximum's; None when no likelihood was finite. The hand's likelihood is the joints'
        divided by ``joints``, the joints per segment (:func:`joints_per_segment`): a hand's
        joints repeat one motion, which their product counts that many times, so the interval
        is the hand motion's and not that of 21 independent series. A stream's sigma errs
        towards too large since a too-small one costs it much more (its estimate lags), most
        where the fit is uncertain, on the early frames; the interval narrows as the frames
        grow, so the result converges to the maximum-likelihood value."""
        likeliest = self.maximum_likelihood(bounds)
        rise = self.probe - self._maximum()[1]
        if likeliest is None or not (np.isfinite(rise) and rise > 0.0):
            return likeliest
        ratio, _, log_dlt_sigma = self._maximum()
        upper = ratio + log_dlt_sigma + UPPER_PROBE * np.sqrt(0.5 * joints / rise)
        return float(np.clip(np.exp(upper), *bounds))


def joints_per_segment(series: _Series) -> float:
    """The joint series per time segment of a hand's ``series`` (21 where every joint is seen
    often enough): how many times its likelihood counts the hand's motion."""
    return sum(joints for _, joints, _ in series.segments) / len(series.segments)


_INVERSE_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
# The bracket's width (log ratio) at which the search ends: 0.1%, as the batch fit's Nelder-Mead
# tolerance; about 23 likelihoods from the whole range.
_SEARCH_TOLERANCE = 1e-3
# How far above the maximum (log motion sigma) the likelihood interval's probe lies: of the order
# of the interval's half-width on a fit of a few tens of frames, where the interval matters, so
# the quadratic through it is good there.
UPPER_PROBE = 0.25


def motion_series(points, valid, times, links, present, model) -> tuple[_Series, int] | None:
    """A hand's series for :class:`MotionSigmaSearch` and the model's order, or None when its
    tracks are too short to tell (arguments as :func:`learn_motion_sigma`'s)."""
    order = MODEL_ORDER[model]
    series = _series(points, valid, times, links, present, order)
    if series is None or series.observed.sum() < MIN_SAMPLES:
        return None
    return series, order


def learn_motion_sigma(
    points: np.ndarray,
    valid: np.ndarray,
    times: np.ndarray,
    links: np.ndarray,
    present: np.ndarray,
    model: str,
    start: float,
    bounds: tuple[float, float],
) -> float | None:
    """The sigma of ``model``'s prior for one hand that a stream takes, the upper end of the
    marginal likelihood's interval (Gaussian DLT noise), or None when its tracks are too short
    to tell: a :class:`MotionSigmaSearch` run to its end, as a stream fits over its warm-up.

    points [T, 21, 3] and valid [T, 21]: the hand's robust DLT; times [T]; links [T] (the frame
    each frame links back to, -1 none: :func:`prepare.time_links`); present [T]. ``start``:
    unused since the search brackets every ratio the bounds allow (it was a local search's
    starting point; kept for the callers); ``bounds``: the range the result is clipped to
    (the config field's).
    """
    prepared = motion_series(points, valid, times, links, present, model)
    if prepared is None:
        return None
    search = MotionSigmaSearch.start(len(times), bounds)
    while not search.done:
        search.step(*prepared)
    return search.result(bounds, joints_per_segment(prepared[0]))


def cross_validated_motion_sigma(
    points: np.ndarray,
    valid: np.ndarray,
    times: np.ndarray,
    links: np.ndarray,
    present: np.ndarray,
    model: str,
    start: float,
    bounds: tuple[float, float],
) -> float | None:
    """The sigma of ``model``'s prior for one hand that best predicts held-out DLT points, or
    None when its tracks are too short to tell. What batch uses; arguments as
    :func:`learn_motion_sigma`'s.

    First the DLT's noise, a Student-t, by EM on the marginal likelihood; then the motion sigma
    by CV_FOLDS-fold cross-validation on a grid of CV_RANGE around the likelihood's own value
    (which is up to twice the best on moving scenes: docs/estimation.md), never above it, and
    trusted as far as the held-out score resolves the grid's sigmas (:func:`_trusted_share`).
    Continuous in the data: no threshold flips the answer.
    """
    prepared = _prepared(points, valid, times, links, present, model, start, bounds)
    if prepared is None:
        return None
    series, order = prepared[:2]
    fit = _likelihood_fit(*prepared, rounds=ROBUST_ROUNDS)
    if fit is None:
        return None
    return validated_motion_sigma(series, order, *fit, bounds)


def validated_motion_sigma(series: _Series, order: int, likelihood_sigma: float, dlt_sigma: float, weights: np.ndarray, bounds: tuple[float, float]) -> float:
    """The cross-validated motion sigma of a hand's ``series`` given the likelihood's fit (its
    motion sigma, the DLT noise's scale and each value's Student-t weight [N]), within
    ``bounds``: :func:`cross_validated_motion_sigma`'s second step, continuous in all of them."""
    likelihood = float(np.clip(likelihood_sigma, *bounds))
    # The whole grid, even beyond the bounds (only the answer is clipped): a grid cut at a bound
    # would change its points, and the answer, by a step as the likelihood's value crosses it.
    steps = np.arange(np.log(CV_RANGE[0]) / np.log(CV_STEP), np.log(CV_RANGE[1]) / np.log(CV_STEP) + 0.5)
    grid = likelihood_sigma * CV_STEP**steps
    errors = _held_out_errors(series, order, grid, dlt_sigma, weights)  # [G, F]
    at_likelihood = int(np.argmin(np.abs(steps)))
    share = _trusted_share(errors, at_likelihood)
    # Never above the likelihood's: its value errs high on smooth motion (above), so a held-out
    # score that asks for more is its flat noise (L2 at twice its speed: docs/estimation.md).
    validated = min(_grid_minimum(grid, errors.sum(axis=1), bounds), likelihood)
    return validated if share >= 1.0 else likelihood * (validated / likelihood) ** share


def _trusted_share(errors: np.ndarray, at_likelihood: int) -> float:
    """How far the cross-validated sigma is trusted over the likelihood's, 0 to 1, from the
    held-out errors [G, F] (grid x folds): the spread of the score (summed over the folds)
    across the grid, in standard errors of the score at the likelihood's value
    (``at_likelihood``, its grid index; the folds' spread), mapped linearly from
    CV_TRUSTED_SPREAD's first to its second to 0-1. Where the fitted DLT noise is tiny every
    sigma predicts the held-out points alike: the score is flat within its standard error and
    its minimum says nothing."""
    score = errors.sum(axis=1)
    standard_error = np.sqrt(errors.shape[1]) * np.std(errors[at_likelihood], ddof=1)
    if not standard_error > 0.0:  # folds all alike: any spread is infinitely many standard errors
        return 1.0 if score.max() > score.min() else 0.0
    spread = (score.max() - score.min()) / standard_error
    low, high = CV_TRUSTED_SPREAD
    return float(np.clip((spread - low) / (high - low), 0.0, 1.0))


def _grid_minimum(grid: np.ndarray, errors: np.ndarray, bounds: tuple[float, float]) -> float:
    """The sigma of least error on a grid [G] of CV_STEP steps: the vertex of the parabola in
    log sigma through the best and its neighbours (the grid's first or last three where the best
    is an end), kept within the grid and the bounds; the grid's end where that parabola has no
    minimum inside. Continuous in the errors: where two grid values tie for the best, the
    parabolas on either side put their vertex at the same point, halfway between."""
    best = int(np.argmin(errors))
    centre = min(max(best, 1), len(grid) - 2)
    e0, e1, e2 = errors[centre - 1 : centre + 2]
    curvature = e0 - 2.0 * e1 + e2
    if curvature > 0.0:
        offset = np.clip(0.5 * (e0 - e2) / curvature, -1.0, 1.0)  # in grid steps from the centre
    else:  # a straight or concave run at an end (the best is interior only with a convex one)
        offset = -1.0 if e0 <= e2 else 1.0
    return float(np.clip(grid[centre] * CV_STEP**offset, *bounds))


def configured_sigma(config: EstimatorConfig, model: str) -> float | None:
    """The sigma ``config`` gives ``model``'s prior; None: learn it (or no motion model)."""
    return getattr(config, SIGMA_FIELD[model]) if model in SIGMA_FIELD else None


def sigma_bounds(model: str) -> tuple[float, float]:
    """The range ``model``'s sigma field accepts, which a learnt value also keeps to."""
    allowed = next(f for f in dataclasses.fields(EstimatorConfig) if f.name == SIGMA_FIELD[model]).metadata["range"]
    return allowed.low, allowed.high


def hand_motion_sigmas(
    points: np.ndarray, valid: np.ndarray, times: np.ndarray, links: np.ndarray, present: np.ndarray,
    model: str, config: EstimatorConfig,
) -> np.ndarray:
    """[H] the sigma of ``model``'s prior per hand: the configured value if there is one, else
    learnt from the hand's robust DLT (points [T, H, 21, 3], valid [T, H, 21], times [T], links
    and present [T, H]), the default where the data cannot tell. NaN for no motion model."""
    H = present.shape[1]
    if model not in SIGMA_FIELD:
        return np.full(H, np.nan)
    fixed = configured_sigma(config, model)
    if fixed is not None:
        return np.full(H, float(fixed))
    learnt = [
        cross_validated_motion_sigma(points[:, h], valid[:, h], times, links[:, h], present[:, h], model, DEFAULT_SIGMA[model], sigma_bounds(model))
        for h in range(H)
    ]
    return np.array([DEFAULT_SIGMA[model] if sigma is None else sigma for sigma in learnt])


__all__ = ["learn_motion_sigma", "MotionSigmaSearch", "joints_per_segment", "motion_series", "cross_validated_motion_sigma", "hand_motion_sigmas", "configured_sigma", "sigma_bounds", "MODEL_ORDER", "SIGMA_FIELD", "DEFAULT_SIGMA", "MIN_SAMPLES"]
