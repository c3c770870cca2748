"""Levenberg-Marquardt for a batch window whose projections are linearised in bulk.

The projections are about 90% of a window's factors (one TriangulationFactor per joint and
view). GTSAM's optimiser linearises each and eliminates ~150k small factors per step. Here all
projections are linearised in one numpy pass per iteration, kernel weights included (IRLS:
exactly what GTSAM's Robust noise does when it linearises), and summed per joint into one 3x3
system (J^T W J, J^T W r, r^T W r: the same Gauss-Newton system). The temporal factors are
linear (:class:`LinearFactors`): their information enters the system once, only their right-hand
side follows the point; the skeleton's distance factors are linearised in numpy too
(:class:`RangeFactors`). GTSAM linearises the rest of the graph (the fallback priors, the joint
limits); the sum is solved by a banded Cholesky (:class:`BandedSystem`).

The loop is GTSAM's LevenbergMarquardtOptimizer (LevenbergMarquardtOptimizer.cpp and
internal/LevenbergMarquardtState.h, GTSAM 4.3) with the batch's parameters: lambda added to
every variable's diagonal, a fixed factor of 10 up and down with a floor, a step accepted where
its model fidelity exceeds 1e-3, the true nonlinear robust cost to judge it (projections in
numpy with the kernel's rho, the rest with ``graph.error``), and the same relative/absolute
error stopping rule and maximum of iterations. It reaches GTSAM's optimum to rounding
(tests/estimators/test_bulk_lm.py; docs/estimation.md, "Solvers").
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from scipy import linalg, sparse
from scipy.sparse import linalg as sparse_linalg

from .factors import FactorBuilder, ProjectionErrors
from .skeleton import NUM_JOINTS

# GTSAM's LevenbergMarquardtParams defaults, which the batch keeps.
LAMBDA_FACTOR = 10.0
LAMBDA_UPPER_BOUND = 1e5
MIN_MODEL_FIDELITY = 1e-3
# The band's storage is capped at this many entries (256 MiB): a window whose factors couple
# variables far apart in the hand-major, frame-major order (none does today: a hand's temporal
# links reach only its previous present frames) is solved as a general sparse system instead.
MAX_BAND_ENTRIES = 2**25


@dataclass(frozen=True)
class LMSettings:
    """The batch's Levenberg-Marquardt parameters (GTSAM's names)."""

    max_iterations: int
    relative_error_tol: float
    absolute_error_tol: float
    lambda_initial: float
    lambda_lower_bound: float


class BulkProjections:
    """A window's projection factors as arrays, for N joint variables (21 per hand, in key
    order): pixels [C, N, 2] undistorted, confidence [C, N] (0 = unused), keys [N] (every
    variable's GTSAM key, ascending, as ``gtsam.utilities.extractPoint3`` orders them)."""

    def __init__(self, builder: FactorBuilder, pixels: np.ndarray, confidence: np.ndarray, keys: list[int]):
        self.builder = builder
        self.pixels = pixels
        self.confidence = confidence
        self.keys = keys

    def count(self) -> int:
        """The number of projection factors these stand for."""
        return int(np.count_nonzero(self.confidence > 0))

    def errors(self, points: np.ndarray) -> ProjectionErrors:
        """Their errors at ``points`` [N, 3] (for :meth:`cost` and :meth:`normal_equations`)."""
        return self.builder.projection_errors(self.pixels, self.confidence, points)

    def cost(self, errors: ProjectionErrors) -> float:
        """Their summed robust error (GTSAM's graph.error of the factors) at ``errors``' point."""
        return self.builder.projection_cost(errors)

    def normal_equations(self, points: np.ndarray, errors: ProjectionErrors) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linearised at ``points`` [N, 3] (whose :meth:`errors` ``errors`` are), per joint: the
        information G [N, 3, 3], the linear term g [N, 3] and the constant f [N] of
        0.5 (f - 2 g.d + d.G.d), the kernel-weighted squared error of the step d (zeros for a
        joint no camera sees)."""
        js, rows_a, rows_b = self.builder.projection_rows(self.pixels, self.confidence, points, errors)
        n = len(points)
        G, g, f = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros(n)
        if len(js):
            starts = np.concatenate([[0], np.flatnonzero(np.diff(js)) + 1])  # js is grouped by joint
            joints = js[starts]
            G[joints] = np.add.reduceat(np.einsum("mri,mrj->mij", rows_a, rows_a), starts)
            g[joints] = np.add.reduceat(np.einsum("mri,mr->mi", rows_a, rows_b), starts)
            f[joints] = np.add.reduceat(np.einsum("mr,mr->m", rows_b, rows_b), starts)
        return G, g, f

    def factors(self, G: np.ndarray, g: np.ndarray, f: np.ndarray) -> list[gtsam.HessianFactor]:
        """One unary HessianFactor per joint of :meth:`normal_equations`' terms (GTSAM's form of
        them, for its Marginals)."""
        return [gtsam.HessianFactor(key, Gi, gi, fi) for key, Gi, gi, fi in zip(self.keys, G, g, f.tolist())]


class LinearFactors:
    """Factors whose whitened error is A x, linear in the variables with no constant (the
    temporal factors: their measurement is zero), for N variables: A [R, 3N] sparse, column
    3 * variable + dimension in key order; count: how many factors its rows stand for. Their
    Gauss-Newton system at any point x is A d = -A x: the information A^T A never changes."""

    def __init__(self, A: sparse.csr_matrix, count: int):
        self.A = A
        self._count = count

    def count(self) -> int:
        return self._count

    def cost(self, points: np.ndarray) -> float:
        """Their summed error 0.5 |A x|^2 (GTSAM's graph.error of the factors) at ``points`` [N, 3]."""
        residual = self.A @ points.ravel()
        return 0.5 * float(residual @ residual)


class RangeFactors:
    """Distance factors |x_second - x_first| = length (GTSAM's RangeFactor3: the skeleton's
    bones and palm pairs), for N variables: first, second [F] variable indices (key order),
    lengths [F] and sigmas [F] (m). Linearised in numpy as GTSAM does: the row of a factor is
    the unit vector between its points, -u at the first and +u at the second."""

    def __init__(self, first: np.ndarray, second: np.ndarray, lengths: np.ndarray, sigmas: np.ndarray):
        self.first, self.second, self.lengths = first, second, lengths
        self.inverse_sigma = 1.0 / sigmas  # GTSAM whitens by 1 / sigma

    def count(self) -> int:
        return len(self.lengths)

    def _offsets(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The offsets x_second - x_first [F, 3] and their lengths [F] at ``points`` [N, 3]."""
        offset = points[self.second] - points[self.first]
        return offset, np.sqrt(np.einsum("fi,fi->f", offset, offset))

    def cost(self, points: np.ndarray) -> float:
        """Their summed error (GTSAM's graph.error of the factors) at ``points`` [N, 3]."""
        _, distance = self._offsets(points)
        whitened = (distance - self.lengths) * self.inverse_sigma
        return 0.5 * float(whitened @ whitened)

    def rows(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Their whitened linearisation at ``points`` [N, 3]: the Jacobian's rows at the first
        and the second point [F, 3] each (negatives of each other) and right-hand sides [F]."""
        offset, distance = self._offsets(points)
        at_second = offset * (1.0 / distance)[:, None] * self.inverse_sigma[:, None]
        return -at_second, at_second, -(distance - self.lengths) * self.inverse_sigma


def linear_system(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, projections: BulkProjections) -> gtsam.GaussianFactorGraph:
    """The whole window's Gauss-Newton system at ``values``: ``graph`` (everything but the
    projections) linearised by GTSAM, plus the projections' per-joint factors."""
    linear = graph.linearize(values)
    points = _points(values)
    for factor in projections.factors(*projections.normal_equations(points, projections.errors(points))):
        linear.push_back(factor)
    return linear


class BandedSystem:
    """A window's damped Gauss-Newton system in a variable order where it is banded: hand slot
    by hand slot, then frame by frame (key order within a hand). A hand's factors couple its
    joints within a frame and, through the temporal factors, with the two frames before, so
    the band is about 2 x 63 wide; LAPACK's banded Cholesky (scipy.linalg.solveh_banded)
    solves it in about half the time of GTSAM's multifrontal elimination (COLAMD) of the same
    system, to rounding (docs/benchmarks.md, "Batch speed against the reference optimiser").

    keys [N]: every variable's key, ascending (Point3s, 3 dimensions each); n_hands: hand slots
    (key // 21 % n_hands is a key's slot, as factors.joint_key makes them); max_band_entries:
    above this band size the system is solved by sparse LU instead (the same step);
    linear_factors: factors linear in the variables (:class:`LinearFactors`; None: none), whose
    information is computed here once; range_factors: distance factors linearised here
    (:class:`RangeFactors`; None: none)."""

    def __init__(
        self, keys: list[int], n_hands: int, max_band_entries: int = MAX_BAND_ENTRIES,
        linear_factors: LinearFactors | None = None, range_factors: RangeFactors | None = None,
    ):
        self.keys = np.asarray(keys)
        self.max_band_entries = max_band_entries
        slot_order = np.lexsort((self.keys, (self.keys // NUM_JOINTS) % n_hands))  # new variable -> old
        self.position = np.empty(len(keys), dtype=int)  # old variable -> its first dimension's new index
        self.position[slot_order] = 3 * np.arange(len(keys))
        self.n = 3 * len(keys)
        self._indices = (self.position[:, None] + np.arange(3)).ravel()  # key-order dimension -> its index here
        if linear_factors is None:
            self.linear_rows = sparse.csr_matrix((0, self.n))
        else:
            A = linear_factors.A.tocoo()
            self.linear_rows = sparse.csr_matrix((A.data, (A.row, self._indices[A.col])), shape=A.shape)
        self.linear_information = (self.linear_rows.T @ self.linear_rows).tocsr()
        self.range_factors = range_factors
        if range_factors is not None:  # each factor's row: 3 columns at its first point, 3 at its second
            count = range_factors.count()
            self._range_rows = np.repeat(np.arange(count), 6)
            self._range_cols = (
                np.stack([self.position[range_factors.first], self.position[range_factors.second]], axis=1)[:, :, None] + np.arange(3)
            ).ravel()

    def linearise(self, linear: gtsam.GaussianFactorGraph, G: np.ndarray, g: np.ndarray, points: np.ndarray | None = None) -> None:
        """Load the system of ``linear`` (GTSAM's linearisation of the graph without the
        projections, the linear and the range factors, Jacobian factors only) plus the
        projections' per-joint G [N, 3, 3] and g [N, 3] (:meth:`BulkProjections.normal_equations`)
        and the linear and range factors' systems at ``points`` [N, 3] (needed only where there
        are some)."""
        rest_keys = np.asarray(list(gtsam.KeyVector(linear.keys())))  # the columns' order (ascending)
        triplets = linear.sparseJacobian_() if len(rest_keys) else np.zeros((3, 0))
        rows, cols, entries = triplets[0].astype(int) - 1, triplets[1].astype(int) - 1, triplets[2]
        is_b = cols == 3 * len(rest_keys)  # the last column holds the right-hand side
        m = rows.max() + 1 if len(rows) else 0
        b = np.zeros(m)
        b[rows[is_b]] = entries[is_b]
        cols = self.position[np.searchsorted(self.keys, rest_keys[cols[~is_b] // 3])] + cols[~is_b] % 3
        J = sparse.csr_matrix((entries[~is_b], (rows[~is_b], cols)), shape=(m, self.n))
        if self.range_factors is not None:
            at_first, at_second, range_b = self.range_factors.rows(points)
            entries = np.stack([at_first, at_second], axis=1).ravel()
            ranges = sparse.csr_matrix((entries, (self._range_rows, self._range_cols)), shape=(len(range_b), self.n))
            J, b = sparse.vstack([J, ranges], format="csr"), np.concatenate([b, range_b])
        information = J.T @ J
        if self.linear_rows.shape[0]:
            x = self.in_band_order(points)
            J, b = sparse.vstack([J, self.linear_rows], format="csr"), np.concatenate([b, -(self.linear_rows @ x)])
            information = information + self.linear_information
        self.J, self.b = J, b
        self.G, self.g = G, g
        self.rhs = self.J.T @ self.b
        for d in range(3):
            self.rhs[self.position + d] += g[:, d]
        information = information.tocoo()
        upper = information.col >= information.row
        rows, cols = information.row[upper], information.col[upper]
        self.width = max(int((cols - rows).max()) if len(rows) else 0, 2)
        if (self.width + 1) * self.n > self.max_band_entries:
            self.band = None
            blocks = self.position[:, None] + np.arange(3)  # [N, 3] each joint's indices in this order
            rows_g = np.broadcast_to(blocks[:, :, None], G.shape).ravel()
            cols_g = np.broadcast_to(blocks[:, None, :], G.shape).ravel()
            self.sparse = (information + sparse.coo_matrix((G.ravel(), (rows_g, cols_g)), shape=information.shape)).tocsc()
            return
        self.band = np.zeros((self.width + 1, self.n))  # LAPACK's upper banded storage
        self.band[self.width + rows - cols, cols] = information.data[upper]
        self._add_joint_blocks(self.band, G)

    def in_band_order(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] per variable (key order) -> [n] in this system's order."""
        x = np.empty(self.n)
        x[self._indices] = np.asarray(points).ravel()
        return x

    def in_key_order(self, x: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`in_band_order`: [n] -> [N, 3]."""
        return x[self.position[:, None] + np.arange(3)]

    def projection_band(self) -> np.ndarray:
        """The projections' share of ``band``: their per-joint G blocks alone, in its storage."""
        band = np.zeros_like(self.band)
        self._add_joint_blocks(band, self.G)
        return band

    def _add_joint_blocks(self, band: np.ndarray, blocks: np.ndarray) -> None:
        """Add ``blocks`` [N, 3, 3] (key order, one per joint) to the diagonal of ``band``."""
        for a in range(3):
            for c in range(a, 3):
                band[self.width + a - c, self.position + c] += blocks[:, a, c]

    def solve(self, damping: float) -> np.ndarray:
        """The step d [N, 3] (key order) of the system with ``damping`` added to its diagonal."""
        if self.band is None:
            x = sparse_linalg.spsolve(self.sparse + damping * sparse.identity(self.n, format="csc"), self.rhs)
            return self.in_key_order(x)
        diagonal = self.band[self.width].copy()
        self.band[self.width] = diagonal + damping
        try:
            x = linalg.solveh_banded(self.band, self.rhs, check_finite=False)  # factorises a copy
        finally:
            self.band[self.width] = diagonal
        return self.in_key_order(x)

    def linearised_errors(self, f: np.ndarray, d: np.ndarray) -> tuple[float, float]:
        """The undamped linear system's error at no step and at step d [N, 3]; f [N]: the
        projections' constants (:meth:`BulkProjections.normal_equations`)."""
        x = np.zeros(self.n)
        x[self.position[:, None] + np.arange(3)] = d
        residual = self.J @ x - self.b
        old = 0.5 * (self.b @ self.b + f.sum())
        quadratic = f - 2 * np.einsum("ni,ni->n", self.g, d) + np.einsum("ni,nij,nj->n", d, self.G, d)
        return old, 0.5 * (residual @ residual + quadratic.sum())


def optimise(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, projections: BulkProjections, settings: LMSettings,
    linear_factors: LinearFactors | None = None, range_factors: RangeFactors | None = None,
) -> tuple[gtsam.Values, int]:
    """Levenberg-Marquardt on ``graph`` plus ``projections``, ``linear_factors`` and
    ``range_factors`` (None: none) from ``values`` (exactly the variables of
    ``projections.keys``): the solution and its (accepted) iterations."""
    in_numpy = [factors for factors in (linear_factors, range_factors) if factors is not None]

    def cost(values: gtsam.Values, points: np.ndarray, errors: ProjectionErrors) -> float:
        return graph.error(values) + projections.cost(errors) + sum(factors.cost(points) for factors in in_numpy)

    lam, iterations = settings.lambda_initial, 0
    points = _points(values)
    errors = projections.errors(points)
    error = cost(values, points, errors)
    if error <= 0.0:
        return values, iterations
    system = BandedSystem(projections.keys, projections.builder.n_hands, linear_factors=linear_factors, range_factors=range_factors)
    while iterations < settings.max_iterations:
        previous = error
        # One outer iteration: linearise, then raise lambda until a step is accepted or useless.
        G, g, f = projections.normal_equations(points, errors)
        system.linearise(graph.linearize(values), G, g, points)
        while True:
            d = system.solve(lam)
            old_linear, new_linear = system.linearised_errors(f, d)
            linear_change = old_linear - new_linear
            accepted = stop = False
            if linear_change >= 0:
                trial = values.retract(_vector_values(projections.keys, d))
                trial_points = _points(trial)
                trial_errors = projections.errors(trial_points)  # kept for the next linearisation
                trial_error = cost(trial, trial_points, trial_errors)
                change = error - trial_error
                if linear_change > np.finfo(float).eps * old_linear:
                    accepted = change / linear_change > MIN_MODEL_FIDELITY
                stop = abs(change) < settings.relative_error_tol * error
            if accepted:
                values, points, errors, error = trial, trial_points, trial_errors, trial_error
                lam = max(settings.lambda_lower_bound, lam / LAMBDA_FACTOR)
                iterations += 1
                break
            if stop:
                break
            lam *= LAMBDA_FACTOR
            if lam >= LAMBDA_UPPER_BOUND:
                break
        if not np.isfinite(previous) or _converged(previous, error, settings):
            break
    return values, iterations


def _vector_values(keys: list[int], d: np.ndarray) -> gtsam.VectorValues:
    delta = gtsam.VectorValues()
    for key, step in zip(keys, d):
        delta.insert(key, step)
    return delta


def _converged(previous: float, error: float, settings: LMSettings) -> bool:
    """GTSAM's checkConvergence (errorTol 0)."""
    if error <= 0.0:
        return True
    decrease = previous - error
    return decrease / previous <= settings.relative_error_tol or decrease <= settings.absolute_error_tol


def _points(values: gtsam.Values) -> np.ndarray:
    return gtsam.utilities.extractPoint3(values).reshape(-1, 3)

