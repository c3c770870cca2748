"""Confidence intervals of the motion metrics, by Monte Carlo propagation of the estimator's
measurement noise: each metric is recomputed on ``config.resamples`` draws of the joints, and its
interval is the spread of those draws placed around the estimate.

The noise of each joint at each frame is drawn
- from the marginal covariance of that joint at that frame, where the Poses carries it (the
  factor graph's, EstimatorConfig.compute_covariance), and, where it also carries the lag
  covariances (each joint's cross-covariance with itself 1 to L frames earlier), correlated
  across frames as they say: the Gaussian Markov process of order L with those moments
  (:func:`markov_chain`); or
- without covariances, from white Gaussian noise of the size that the joint's own trajectory
  shows: the Savitzky-Golay residual, corrected for the fit's share of the noise
  (trajectory.estimated_noise_sigma), one sigma per hand and joint, independent across frames.

Why correlated draws: a smoothed estimate's error is strongly correlated in time, and white
draws of its marginals put their noise at high frequencies where the estimate has none, so the
intervals of path length, speed and jerk miss the truth (docs/kinematics.md, "Confidence
intervals"). The posterior of a smoother with a second-difference (constant-velocity) prior has
a precision that is banded, two frames either side, for one joint: it is exactly Markov of
order 2 in time, so a chain that matches lags 0, 1 and 2 reproduces its whole correlation; its
sampling covariance's precision is banded four frames either side, hence batch's 4 lags for
that kind and the debiased one (docs/estimation.md, "How many lags").

Interval: the basic bootstrap [2 v - q_hi, 2 v - q_lo], v the estimate and q_lo, q_hi the
(1 -/+ confidence)/2 quantiles of the draws (Davison & Hinkley, Bootstrap Methods 1997, eq. 5.6).
Noise biases metrics such as path length and peak speed upwards; the draws add the same bias a
second time, so reflecting them about the estimate removes it to first order. Reflected on the
metric's own scale it can leave the metric's range (a negative path length, a share below 0);
there it is taken on a scale where that range is unbounded and mapped back (:class:`Range`,
:func:`ranged_interval`; Davison & Hinkley 1997, section 5.2.1, on transformed basic intervals). Caveats: metrics
of high derivatives (rms_jerk, ldlj) at millimetre noise are dominated by a bias that is not
linear in the noise and no interval corrects; and a smoother's own bias (its error is not
zero-mean where the motion's acceleration is large against its prior) is in no draw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from .config import KinematicsConfig
from .trajectory import estimated_noise_sigma


# A conditional covariance whose smallest eigenvalue lies below -PSD_TOLERANCE times the trace of
# the joint's marginal is not rounding: that step falls back to a lower order.
PSD_TOLERANCE = 1e-6


@dataclass(frozen=True)
class MarkovChain:
    """Draws of e_n given the L positions before it: e_n = gain[n] (e_{n-L}, ..., e_{n-1}) +
    factor[n] z_n, z_n standard normal. gain: [N, H, J, 3, 3 L] (zero on the positions a lower
    order leaves out, the oldest); factor: [N, H, J, 3, 3] of the conditional covariance; order:
    [N, H, J] 0 to L (the previous grid positions each step conditions on)."""

    gain: np.ndarray
    factor: np.ndarray
    order: np.ndarray

    def draw(self, normals: np.ndarray) -> np.ndarray:
        """[R, N, H, J, 3] the chain driven by ``normals`` [R, N, H, J, 3] (overwritten)."""
        draws = normals
        past = np.zeros((*normals.shape[:1], *normals.shape[2:-1], self.gain.shape[-1]))  # [R, H, J, 3 L], oldest first
        for n in range(draws.shape[1]):
            drawn = np.einsum("hjab,rhjb->rhja", self.gain[n], past) + np.einsum("hjab,rhjb->rhja", self.factor[n], draws[:, n])
            draws[:, n] = drawn
            past = np.concatenate([past[..., 3:], drawn], axis=-1)
        return draws


def _symmetric(matrix: np.ndarray) -> np.ndarray:
    return (matrix + np.swapaxes(matrix, -1, -2)) / 2


def _earlier(values: np.ndarray, fill, by: int = 1) -> np.ndarray:
    """``values`` [N, ...] shifted ``by`` grid positions later: out[n] = values[n - by], ``fill``
    before."""
    out = np.empty_like(values)
    out[:by] = fill
    out[by:] = values[: len(values) - by]
    return out


def _conditional(past: np.ndarray, cross: np.ndarray, marginal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gaussian conditional of e given the past: gain = cross past^+, covariance = marginal -
    gain cross^T, and its factor; over any leading dimensions [...]. past: [..., d, d] the
    covariance of the past p; cross: [..., 3, d] = E[e p^T]; marginal: [..., 3, 3]. Returns gain
    [..., 3, d], factor [..., 3, 3] and whether the past's and the conditional covariances are
    PSD [...] (up to PSD_TOLERANCE; the small negative eigenvalues of rounding are clipped)."""
    values, vectors = np.linalg.eigh(_symmetric(past))
    # The pseudo-inverse: a smoothed estimate's errors one frame apart are nearly collinear.
    cutoff = 1e-12 * np.max(np.abs(values), axis=-1, keepdims=True)
    inverse_values = np.where(values > cutoff, 1.0 / np.where(values > cutoff, values, 1.0), 0.0)
    gain = cross @ (vectors * inverse_values[..., None, :]) @ np.swapaxes(vectors, -1, -2)
    covariance = _symmetric(marginal - gain @ np.swapaxes(cross, -1, -2))
    c_values, c_vectors = np.linalg.eigh(covariance)
    scale = np.trace(marginal, axis1=-2, axis2=-1)
    psd = (c_values[..., 0] >= -PSD_TOLERANCE * scale) & np.all(values >= -PSD_TOLERANCE * scale[..., None], axis=-1)
    return gain, c_vectors * np.sqrt(np.clip(c_values, 0.0, None))[..., None, :], psd


def markov_chain(covariance: np.ndarray, lag_covariance: np.ndarray, usable: np.ndarray, factor: np.ndarray) -> MarkovChain:
    """The Gaussian Markov chain of order L whose lag 0 to L moments are the given ones.

    covariance: [N, H, J, 3, 3] m^2; lag_covariance: [N, H, J, L, 3, 3] m^2, [n, h, j, l - 1] =
    E[e_n e_{n-l}^T] on the grid (NaN where unknown); usable: [N, H, J] the positions drawn from
    their covariance; factor: [N, H, J, 3, 3] the marginal draw of each position (order 0).

    A step conditions on the previous k grid positions, k as large as L allows: where they are
    usable and the lags 1 to k are known (fewer at a gap, a grid position without a frame, whose
    previous row is not the previous grid position so that its lags are not ours, or a chain
    start, where it restarts at 0). Order k also needs the previous step to have used order
    k - 1 or more: only then do the draws of the k positions before have the joint covariance
    that the conditional assumes. Where the conditional covariance is not PSD (inconsistent
    moments, e.g. at the seams of blended windows) the step falls back to a lower order."""
    L = lag_covariance.shape[-3]
    marginal = _symmetric(np.where(usable[..., None, None], covariance, 0.0))
    finite = lambda array: np.all(np.isfinite(array), axis=(-2, -1))  # noqa: E731
    # known[k - 1]: positions whose lags 1..k are known and whose k previous positions are usable
    known, lags = [], []
    reach = usable.copy()
    for k in range(1, L + 1):
        reach = reach & _earlier(usable, False, k) & finite(lag_covariance[..., k - 1, :, :])
        known.append(reach)
        lags.append(np.where(reach[..., None, None], lag_covariance[..., k - 1, :, :], 0.0))

    def moment(later: int, earlier: int) -> np.ndarray:  # E[e_{n-later} e_{n-earlier}^T], later <= earlier
        if later == earlier:
            return _earlier(marginal, 0.0, later)
        return _earlier(lags[earlier - later - 1], 0.0, later)

    gains, factors, possible = [], [], []
    for k in range(1, L + 1):
        ages = range(k, 0, -1)  # the past (e_{n-k}, ..., e_{n-1}), oldest first
        past = np.concatenate(
            [np.concatenate([moment(a, b) if a <= b else np.swapaxes(moment(b, a), -1, -2) for b in ages], axis=-1) for a in ages], axis=-2
        )  # fmt: skip
        cross = np.concatenate([lags[a - 1] for a in ages], axis=-1)  # E[e_n e_{n-a}^T]
        gain, conditional_factor, psd = _conditional(past, cross, marginal)
        gains.append(gain)
        factors.append(conditional_factor)
        possible.append(known[k - 1] & psd)
    order = np.zeros(usable.shape, dtype=np.int8)
    for n in range(len(order)):
        previous = order[n - 1] if n > 0 else np.zeros_like(order[0])
        for k in range(1, L + 1):
            order[n] = np.where(possible[k - 1][n] & (previous >= k - 1), k, order[n])
    gain = np.zeros((*usable.shape, 3, 3 * L))
    chosen = factor.copy()
    for k in range(1, L + 1):
        at = (order == k)[..., None, None]
        gain[..., 3 * (L - k) :] = np.where(at, gains[k - 1], gain[..., 3 * (L - k) :])
        chosen = np.where(at, factors[k - 1], chosen)
    return MarkovChain(gain, chosen, order)


def noise_draws(
    joints: np.ndarray, measured: np.ndarray, covariance: np.ndarray | None, dt: float, config: KinematicsConfig,
    lag_covariance: np.ndarray | None = None,
) -> tuple[list[np.ndarray], str]:  # fmt: skip
    """``config.resamples`` noise arrays [N, H, J, 3] m (J joints, 21), and one line saying where
    they come from. joints: [N, H, J, 3]; measured: [N, H, J]; covariance: [N, H, J, 3, 3] m^2 or
    None; lag_covariance: [N, H, J, 2, 3, 3] m^2, [n, h, j, l - 1] = E[e_n e_{n-l}^T], or None
    (draws independent across frames)."""
    rng = np.random.default_rng(config.seed)
    N, H, J, _ = joints.shape
    factor = np.zeros((N, H, J, 3, 3))
    from_covariance = np.zeros((N, H, J), dtype=bool)
    if covariance is not None:
        usable = measured & np.all(np.isfinite(covariance), axis=(-2, -1))
        if np.any(usable):
            eigenvalues, eigenvectors = np.linalg.eigh(covariance[usable])
            factor[usable] = eigenvectors * np.sqrt(np.clip(eigenvalues, 0.0, None))[..., None, :]
            from_covariance = usable
    fallback = measured & ~from_covariance
    for h, j in zip(*np.nonzero(np.any(fallback, axis=0))):
        sigma = estimated_noise_sigma(joints[:, h, j], measured[:, h, j], dt, config)
        factor[fallback[:, h, j], h, j] = sigma * np.eye(3)
    chain = None
    if lag_covariance is not None and np.any(from_covariance) and config.resamples > 0:
        chain = markov_chain(covariance, lag_covariance, from_covariance, factor)
        chain = chain if np.any(chain.order > 0) else None
    if chain is None:
        draws = [np.einsum("nhjab,nhjb->nhja", factor, rng.standard_normal((N, H, J, 3))) for _ in range(config.resamples)]
    else:
        normals = np.empty((config.resamples, N, H, J, 3))
        for r in range(config.resamples):  # in place, the white draws' stream: no second copy of every draw
            rng.standard_normal(out=normals[r])
        draws = list(chain.draw(normals))
    source = "the marginal covariances"
    if chain is not None:
        source += ", correlated across frames as their lag covariances say"
    if config.resamples == 0:
        how = "no confidence intervals (resamples = 0)"
    elif covariance is None:
        how = (
            f"confidence intervals from {config.resamples} draws of white noise of the size of each joint's "
            "Savitzky-Golay residual (the file has no covariances): about right for a filtered stream (incremental), "
            "too narrow for a smoothed estimate (batch), whose error is far larger than its residual; for batch, write "
            "its covariances (`smooth --covariance debiased`)"
        )
    elif np.all(from_covariance == measured):
        how = f"confidence intervals from {config.resamples} draws of {source}"
    else:
        how = f"confidence intervals from {config.resamples} draws of {source}, and of the residual's noise where a joint has none"
    return draws, how


@dataclass(frozen=True)
class Range:
    """The values a metric can take, [low, high] (either end may be infinite), integers only
    where ``integer`` (counts). Its interval is reflected on the scale g(x) that maps the open
    range (low, high) onto the whole line (:meth:`scale`)."""

    low: float = -np.inf
    high: float = np.inf
    integer: bool = False

    @property
    def bounded(self) -> bool:
        return bool(np.isfinite(self.low) or np.isfinite(self.high))

    def inside(self, x: float) -> bool:
        """Whether x lies strictly inside the range, where g is finite."""
        return bool(self.low < x < self.high)

    def scale(self, x: float) -> float:
        """g(x), increasing: logit((x - low) / (high - low)) on a finite range (for a correlation
        in [-1, 1] that is 2 atanh x), log(x - low) above a lower bound alone (log for a
        non-negative quantity, log(x - 1) for economy of motion), -log(high - x) below an upper
        bound alone, x itself where unbounded."""
        if np.isfinite(self.low) and np.isfinite(self.high):
            share = (x - self.low) / (self.high - self.low)
            return float(np.log(share) - np.log1p(-share))
        if np.isfinite(self.low):
            return float(np.log(x - self.low))
        if np.isfinite(self.high):
            return float(-np.log(self.high - x))
        return float(x)

    def unscale(self, y: float) -> float:
        """g^-1(y), which maps -inf and inf to the bounds."""
        if np.isfinite(self.low) and np.isfinite(self.high):
            return float(self.low + (self.high - self.low) * expit(y))
        if np.isfinite(self.low):
            return float(self.low + np.exp(y))
        if np.isfinite(self.high):
            return float(self.high - np.exp(-y))
        return float(y)

    def clip(self, low: float, high: float) -> tuple[float, float]:
        """(low, high) inside the range, rounded outwards to integers where the metric counts."""
        # Each end into the range: a plain interval wholly past a bound becomes that bound.
        low, high = (float(np.clip(end, self.low, self.high)) for end in (low, high))
        if self.integer:  # outwards, but not past an integer that rounding error only grazes
            low, high = float(np.floor(low + INTEGER_TOLERANCE)), float(np.ceil(high - INTEGER_TOLERANCE))
        return low, high


UNBOUNDED = Range()
INTEGER_TOLERANCE = 1e-9  # a count's interval end within this of an integer is that integer


def basic_interval(value: float, q_low: float, q_high: float) -> tuple[float, float]:
    """The basic bootstrap interval [2 v - q_hi, 2 v - q_lo] on the metric's own scale."""
    return 2 * value - q_high, 2 * value - q_low


def transformed_interval(value: float, q_low: float, q_high: float, bounds: Range) -> tuple[float, float]:
    """The basic interval on the scale of ``bounds``, mapped back: g^-1(2 g(v) - g(q_hi)) ..
    g^-1(2 g(v) - g(q_lo)), within the range (the basic interval itself for an unbounded metric).
    Where v or a quantile is on a bound (or past it), g is infinite there: then the plain basic
    interval with each end clipped into the range (an idle time of 0 whose draws are 0 and above
    gets [0, 0]; one of 0.05 s whose draws reach 0 keeps its plain interval, cut at 0). Counts'
    ends are rounded outwards to integers."""
    if not bounds.bounded:
        return basic_interval(value, q_low, q_high)
    if bounds.inside(value) and bounds.inside(q_low) and bounds.inside(q_high):
        # A quantile equal to v reflects onto v exactly (a duration's draws all are), not v's round trip through g.
        reflect = lambda q: value if q == value else bounds.unscale(2 * bounds.scale(value) - bounds.scale(q))  # noqa: E731
        low, high = reflect(q_high), reflect(q_low)
    else:
        low, high = basic_interval(value, q_low, q_high)
    return bounds.clip(low, high)


def ranged_interval(value: float, q_low: float, q_high: float, bounds: Range) -> tuple[float, float]:
    """The interval a metric reports: the basic interval where it lies within the range (a
    count's ends rounded outwards to integers), else :func:`transformed_interval`. Measured on
    the simulator, taking the transformed scale everywhere lowers the coverage of flexion_range,
    idle_time and both_moving_time by 1-5 points, and taking it only where needed lowers no
    metric's by more than 0.4 (docs/benchmarks.md, "Motion metrics: intervals within each
    metric's range")."""
    basic = basic_interval(value, q_low, q_high)
    if bounds.low <= basic[0] and basic[1] <= bounds.high:
        return bounds.clip(*basic)
    return transformed_interval(value, q_low, q_high, bounds)


def draw_quantiles(estimate: dict, samples: list[dict], confidence: float) -> dict:
    """{key: (q_lo, q_hi)}, the (1 -/+ confidence)/2 quantiles of each key's finite draws, for the
    keys of ``estimate`` with a finite value and at least 2 finite draws."""
    q = (1 - confidence) / 2
    quantiles = {}
    for key, value in estimate.items():
        drawn = np.array([s.get(key, np.nan) for s in samples], dtype=np.float64)
        drawn = drawn[np.isfinite(drawn)]
        if np.isfinite(value) and len(drawn) >= 2:
            low, high = np.quantile(drawn, [q, 1 - q])
            quantiles[key] = (float(low), float(high))
    return quantiles


def confidence_intervals(estimate: dict, samples: list[dict], confidence: float, ranges: dict | None = None) -> dict:
    """{key: (low, high)} for each key of ``estimate`` (NaN, NaN without draws or a finite value):
    :func:`ranged_interval` in ``ranges[key]`` (a :class:`Range`; unbounded where absent)."""
    ranges = ranges or {}
    quantiles = draw_quantiles(estimate, samples, confidence)
    return {
        key: ranged_interval(value, *quantiles[key], ranges.get(key, UNBOUNDED)) if key in quantiles else (float("nan"), float("nan"))
        for key, value in estimate.items()
    }
