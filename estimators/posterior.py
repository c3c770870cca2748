"""The posterior covariance of a window's estimate, read off its banded Gauss-Newton system.

The batch's window system H (bulk_lm.BandedSystem: the information at the solution) is banded
in its hand-major, frame-major order. Its inverse is the estimate's covariance (Laplace's
approximation, what gtsam.Marginals computes). The joints' marginal covariances and their
cross-covariances with the same joint up to four frames earlier (KIND_LAGS) all lie within a
band about 4 x 63 wide, and the entries of H^-1 within a band follow from H's banded Cholesky
factor alone (Takahashi, Fagan and Chen 1973, "Formation of a sparse bus impedance matrix and its
application to short circuit study"): with H = U^T U, for i <= j,

    U_ii S_ij = delta_ij / U_ii - sum_{k = i+1 .. i+w} U_ik S_kj,

row by row from the last. Here it runs in blocks of at least the band's width, where U is block
upper bidiagonal and the recursion reads, from the last block up,

    S_I,I+k = -U_II^-1 U_I,I+1 S_I+1,I+k   (k = 1 .. as far right as asked),
    S_II = U_II^-1 U_II^-T + (U_II^-1 U_I,I+1) S_I+1,I+1 (U_II^-1 U_I,I+1)^T,

so the Python loop runs once per block and the work is in triangular solves and products of
blocks: O(n w^2) for n variables, against one sparse elimination per key for GTSAM's
Marginals.marginalCovariance. A window's covariances read their 3x3 blocks off the dense blocks
as the recursion passes (:func:`selected_blocks`); :func:`selected_inverse` and its sampling and
debiased forms return the whole band in LAPACK's storage instead (the tests check the finite
differences on it against dense matrices).

The sampling covariance H^-1 G H^-1 (G the projections' share of H: how the estimate spreads
over re-drawn keypoints with the priors held, the sandwich of M-estimation) has no banded
factor of its own, but it is a derivative of the same inverse: d/db (H + b G)^-1 = -(H + b G)^-1
G (H + b G)^-1, so its band is the central difference of two selected inverses (H -/+ h G),
accurate to O(h^2) (:func:`sampling_inverse`).

The smoother's own bias and the debiased estimate. In the window's linearised model the
estimate is x_hat = H^-1 (G x + noise) about the priors' own targets, so its bias is the
priors' pull, -H^-1 J^T r(x), r the priors' whitened residuals and J their Jacobian (Q = J^T J
= H - G their information): the motion prior pulls a fast movement towards constant velocity,
the bone ranges a bone towards the profile's length. Its plug-in at the estimate,
b = -H^-1 J^T r(x_hat) (for the temporal factors, which are linear, -H^-1 Q_t x_hat;
:func:`smoothing_bias`), is what batch reports as Poses.smoothing_bias, and x_tilde = x_hat - b
is the debiased estimate: as a function of x_hat it is (I + H^-1 Q) x_hat to first order, so its
bias is -(H^-1 Q)^2 times the truth's pull, second order (docs/benchmarks.md, "Batch's smoothing
bias: estimated and removed"). Its spread over re-drawn keypoints is M G M^T with M =
(I + H^-1 Q) H^-1 = 2 H^-1 - H^-1 G H^-1, that is
4 S_1 - 4 S_2 + S_3 with S_k = H^-1 (G H^-1)^k, and S_k is (-1)^k / k! times the k-th
derivative of f(b) = (H + b G)^-1 at 0: its band follows from five selected inverses at
b = 0, +/-h, +/-2h (:func:`debiased_inverse`).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import linalg
from scipy.linalg import lapack

from .bulk_lm import BandedSystem
from .skeleton import NUM_JOINTS
from .types import COVARIANCE_LAGS


def _inverse_rows(band: np.ndarray, reach: int, block: int):
    """The recursion of :func:`selected_inverse`, from the last block row up: yields (start,
    blocks), blocks the dense S_I,I .. S_I,I+reach of the block row starting at ``start`` (fewer
    near the end). band: H [w + 1, n] in upper banded storage; block: rows per step, at least w."""
    n = band.shape[1]
    U = linalg.cholesky_banded(band, lower=False, check_finite=False)
    below: list[np.ndarray] = []  # the row of S below the current one: S_I+1,I+1 .. S_I+1,I+reach
    for start in range(((n - 1) // block) * block, -1, -block):
        stop = min(start + block, n)
        diagonal = _dense_block(U, start, stop - start, start, stop - start)
        diagonal_inverse, _ = lapack.dtrtri(diagonal, lower=0)  # nonsingular: Cholesky's diagonal is positive
        S = diagonal_inverse @ diagonal_inverse.T
        row = []
        if below:
            coupling = _dense_block(U, start, stop - start, stop, len(below[0]))
            coupling = linalg.solve_triangular(diagonal, coupling, check_finite=False)
            row = [-coupling @ later for later in below[:reach]]  # S_I,I+1 .. S_I,I+reach
            S -= row[0] @ coupling.T
        below = [S, *row]
        yield start, below


def _block_size(band: np.ndarray, block: int | None) -> int:
    """Rows per step of the recursion: ``block``, or H's half bandwidth w; never below w, where U
    would not be block bidiagonal."""
    w = band.shape[0] - 1
    block = max(w, 1) if block is None else block
    if block < max(w, 1):
        raise ValueError(f"block must be at least the band's width ({w}), got {block}")
    return block


def selected_inverse(band: np.ndarray, width: int | None = None, block: int | None = None) -> np.ndarray:
    """The entries of H^-1 within ``width`` of the diagonal, in LAPACK's upper banded storage
    [width + 1, n] (entry (i, j), i <= j, at [width + i - j, j]).

    band: [w + 1, n] H, symmetric positive definite, in the same storage (w its half
    bandwidth). width: the band of the inverse to return, any size (default w): entries beyond
    H's band follow from those within. block: rows per step of the recursion, at least w (the
    default): U is then block upper bidiagonal, and a block row of S reaches ceil(width / block)
    blocks right of its diagonal, each S_I,I+k = -(U_II^-1 U_I,I+1) S_I+1,I+k from the row below,
    so a band twice H's costs one more product per block rather than blocks twice as large
    (8 times the work)."""
    width = band.shape[0] - 1 if width is None else width
    block = _block_size(band, block)
    inverse = np.zeros((width + 1, band.shape[1]))
    for start, blocks in _inverse_rows(band, max(-(-width // block), 1), block):
        column = start
        for values in blocks:
            _store(inverse, values, start, column)
            column += values.shape[1]
    return inverse


def selected_blocks(band: np.ndarray, rows: np.ndarray, cols: np.ndarray, block: int | None = None) -> np.ndarray:
    """The 3x3 blocks H^-1[rows_k : rows_k + 3, cols_k : cols_k + 3] [K, 3, 3], by the recursion
    of :func:`selected_inverse`, read off its dense blocks as they pass: what a window's
    covariances need, without the banded storage's scatter (most of their cost when they were
    read from it). band, block: as selected_inverse's; any distance from the diagonal."""
    block = _block_size(band, block)
    i = np.asarray(rows)[:, None, None] + np.arange(3)[:, None]
    j = np.asarray(cols)[:, None, None] + np.arange(3)[None, :]
    low, high = np.broadcast_arrays(np.minimum(i, j), np.maximum(i, j))  # S is symmetric: read on or above the diagonal
    low, high = low.ravel(), high.ravel()
    row_of = low // block
    right = high // block - row_of  # which block right of the diagonal one
    order = np.argsort(row_of, kind="stable")
    bounds = np.searchsorted(row_of[order], np.arange(-(-band.shape[1] // block) + 1))
    out = np.empty(low.size)
    for start, blocks in _inverse_rows(band, max(int(right.max()) if right.size else 0, 1), block):
        I = start // block
        mine = order[bounds[I] : bounds[I + 1]]
        for k, values in enumerate(blocks):
            at = mine[right[mine] == k]
            out[at] = values[low[at] - start, high[at] - (I + k) * block]
    return out.reshape(-1, 3, 3)


# The central difference's step in sampling_inverse, relative to G: its error is O(h^2), about
# 1e-6 of the entries (tests/estimators/test_posterior.py), and its rounding O(eps / h).
SAMPLING_STEP = 1e-3


def sampling_inverse(band: np.ndarray, data_band: np.ndarray, width: int | None = None) -> np.ndarray:
    """The entries of H^-1 G H^-1 within ``width`` of the diagonal, in the storage of
    :func:`selected_inverse`. band: H [w + 1, n]; data_band: G [w + 1, n] in the same storage,
    positive semidefinite and part of H (H - G positive semidefinite, so H - h G stays positive
    definite)."""
    return _sampling(lambda b: selected_inverse(band + b * data_band, width))


def _sampling(f):
    """H^-1 G H^-1 = -f'(0), f(b) = (H + b G)^-1 read some way (its band, some of its blocks),
    by the central difference."""
    h = SAMPLING_STEP
    return (f(-h) - f(h)) / (2 * h)


# The finite differences' step in debiased_inverse, relative to G. The third derivative's stencil
# is accurate to O(h^2): about 5 h^2 = 2e-5 of the entries (its fifth-derivative term, S_5 <= the
# result), and its rounding grows as eps / h^3 (tests/estimators/test_posterior.py).
DEBIASED_STEP = 2e-3


def debiased_inverse(band: np.ndarray, data_band: np.ndarray, width: int | None = None) -> np.ndarray:
    """The entries of M G M^T, M = 2 H^-1 - H^-1 G H^-1 (the debiased estimate's sampling
    covariance), within ``width`` of the diagonal, in the storage of :func:`selected_inverse`.
    band, data_band: H and G as :func:`sampling_inverse`'s (H - 2 h G stays positive definite)."""
    return _debiased(lambda b: selected_inverse(band + b * data_band, width))


def _debiased(f):
    """M G M^T = 4 S_1 - 4 S_2 + S_3 from f(b) = (H + b G)^-1 read some way, its first three
    derivatives at 0 by finite differences over b = 0, +/-h, +/-2h."""
    h = DEBIASED_STEP
    f = {k: f(k * h) for k in (-2, -1, 0, 1, 2)}
    first = (f[-2] - 8 * f[-1] + 8 * f[1] - f[2]) / (12 * h)  # O(h^4)
    second = (-f[-2] + 16 * f[-1] - 30 * f[0] + 16 * f[1] - f[2]) / (12 * h**2)  # O(h^4)
    third = (-f[-2] + 2 * f[-1] - 2 * f[1] + f[2]) / (2 * h**3)  # O(h^2)
    return -4 * first - 2 * second - third / 6  # the first three derivatives are -S_1, 2 S_2, -6 S_3


def smoothing_bias(system: BandedSystem) -> np.ndarray:
    """b = -H^-1 J^T r [N, 3] (key order, m): the window's estimated smoothing bias, the pull of
    every prior (the temporal factors, the bone and palm ranges, the fallback priors and joint
    limits: r their whitened residuals, J their Jacobian) at the estimate the ``system`` is
    loaded at (undamped; H its band). Every prior, not the temporal factors alone, so that the
    debiased estimate's noise is (I + H^-1 (H - G)) H^-1 times the keypoints', whose spread
    :func:`debiased_inverse` gives."""
    U = linalg.cholesky_banded(system.band, lower=False, check_finite=False)
    # system.b holds the priors' whitened residuals negated (GTSAM's b = -error).
    return system.in_key_order(linalg.cho_solve_banded((U, False), system.J.T @ system.b, check_finite=False))


def inverse_blocks(inverse: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """The 3x3 blocks S[rows_k : rows_k + 3, cols_k : cols_k + 3] [K, 3, 3] of a symmetric matrix
    kept in upper banded storage ``inverse`` (:func:`selected_inverse`); rows, cols [K] first
    indices, each block within the band (|rows_k - cols_k| + 2 at most its width)."""
    width = inverse.shape[0] - 1
    i = np.asarray(rows)[:, None, None] + np.arange(3)[:, None]
    j = np.asarray(cols)[:, None, None] + np.arange(3)[None, :]
    low, high = np.minimum(i, j), np.maximum(i, j)
    if np.any(high - low > width):
        raise ValueError(f"a block reaches {int((high - low).max())} off the diagonal, beyond the band's {width}")
    return inverse[width + low - high, high]


# The lags (frames back) of each kind's lag covariances. The posterior's precision H couples a
# hand's joints with the two frames either side, so its error is a Gauss-Markov process of order 2
# and lags 1 and 2 carry its whole correlation in time. The sampling covariance's precision,
# H G^-1 H where G is invertible, couples four frames either side, and the debiased estimate's
# reaches further still: the kinematics' chain of order 2 from their lags 1 and 2 gives the
# spread of a recording's means 0.68-0.96 of the true one, of order 4 0.97-1.00 (docs/estimation.md,
# "How many lags"). A wider band costs one more block product per block (selected_inverse).
KIND_LAGS = {"posterior": COVARIANCE_LAGS, "sampling": (1, 2, 3, 4), "debiased": (1, 2, 3, 4)}


def window_covariances(system: BandedSystem, present: np.ndarray, kind: str = "posterior") -> tuple[np.ndarray, np.ndarray]:
    """A window's covariances from its loaded, undamped ``system`` (band not None; its
    variables the window's joints in key order: present (frame, hand) pairs row-major, then
    joints). present: [W, H] the hands solved per frame. kind: "posterior" (H^-1), "sampling"
    (H^-1 G H^-1, G the system's projections) or "debiased" (:func:`debiased_inverse`, the
    debiased estimate's): EstimatorConfig.covariance_kind.

    -> each joint's marginal covariance [W, H, 21, 3, 3] and its cross-covariances
    E[e_t e_{t-l}^T] with itself l frames before, l in KIND_LAGS[kind], [W, H, 21, L, 3, 3] (m^2,
    NaN where the hand is absent at t or at t - l, or t - l < 0)."""
    W, H = present.shape
    rank = np.full((W, H), -1)
    rank[present] = np.arange(np.count_nonzero(present))
    joints = np.arange(NUM_JOINTS)

    def positions(ts, hs):  # [K, 21] each joint's first index in the band's order
        return system.position[rank[ts, hs][:, None] * NUM_JOINTS + joints]

    pairs = []  # (rows at t, rows at t - l, (t, h) of the entries, lag index)
    lags = KIND_LAGS[kind]
    for index, lag in enumerate(lags):
        ts, hs = np.nonzero(present[lag:] & present[:-lag])
        pairs.append((positions(ts + lag, hs), positions(ts, hs), ts + lag, hs, index))
    ts, hs = np.nonzero(present)
    own = positions(ts, hs).ravel()
    rows = np.concatenate([own] + [later.ravel() for later, *_ in pairs])
    cols = np.concatenate([own] + [earlier.ravel() for _, earlier, *_ in pairs])
    if kind == "posterior":
        blocks = selected_blocks(system.band, rows, cols)
    else:
        data_band = system.projection_band()
        read = lambda b: selected_blocks(system.band + b * data_band, rows, cols)  # noqa: E731
        blocks = _sampling(read) if kind == "sampling" else _debiased(read)

    covariance = np.full((W, H, NUM_JOINTS, 3, 3), np.nan)
    covariance[ts, hs] = blocks[: own.size].reshape(-1, NUM_JOINTS, 3, 3)
    lagged = np.full((W, H, NUM_JOINTS, len(lags), 3, 3), np.nan)
    taken = own.size
    for later, earlier, ts, hs, index in pairs:
        lagged[ts, hs, :, index] = blocks[taken : taken + later.size].reshape(-1, NUM_JOINTS, 3, 3)
        taken += later.size
    return covariance, lagged


@functools.lru_cache(maxsize=64)  # every block but the last has the same few
def _band_pattern(rows: int, cols: int, shift: int, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a block [rows, cols] whose first column is ``shift`` right of its first row meets
    a band of half width ``width`` (on or above the diagonal): the entries' flat indices in
    the block, their rows in banded storage and their columns from the block's first."""
    i = np.arange(rows)[:, None]
    j = np.arange(cols)[None, :]
    offset = shift + j - i
    inside = ((offset >= 0) & (offset <= width)).ravel()
    return np.flatnonzero(inside), (width - offset).ravel()[inside], np.broadcast_to(j, offset.shape).ravel()[inside]


def _dense_block(U: np.ndarray, row_start: int, rows: int, col_start: int, cols: int) -> np.ndarray:
    """U[row_start : row_start + rows, col_start : col_start + cols] dense, from U's upper
    banded storage."""
    flat, band_rows, band_cols = _band_pattern(rows, cols, col_start - row_start, U.shape[0] - 1)
    dense = np.zeros(rows * cols)
    dense[flat] = U[band_rows, col_start + band_cols]
    return dense.reshape(rows, cols)


def _store(inverse: np.ndarray, values: np.ndarray, row_start: int, col_start: int) -> None:
    """Write the block ``values`` of S at (row_start, col_start) into the banded storage
    ``inverse``: its entries on or above the diagonal within the band."""
    flat, band_rows, band_cols = _band_pattern(*values.shape, col_start - row_start, inverse.shape[0] - 1)
    inverse[band_rows, col_start + band_cols] = values.ravel()[flat]
