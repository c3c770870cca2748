"""A heavy-tailed temporal kernel for batch: the temporal factors reweighted from a solution.

The factor graph's motion prior is Gaussian: a fast reach's large accelerations cost their
square, so the prior that suits the still stretches drags the estimate behind the reach. A
heavy-tailed kernel on the temporal factors' whitened residual (each factor's sigma the hand's
motion sigma, as the Gaussian's) charges them less. The constant-velocity factors are linear
factors, which take no robust noise model, so the kernel is solved by iteratively reweighted
least squares, as GTSAM's robust noise models do inside each linearisation: solve, weight each
temporal factor by the kernel at its residual, solve again from there (``config.temporal_kernel``,
docs/estimation.md "A heavy-tailed temporal kernel").
"""

from __future__ import annotations

import numpy as np

# The Student-t's degrees of freedom: the DLT noise's (motion_noise.STUDENT_DOF), a heavy tail
# with a finite variance, not a value tuned on the kernel's effect.
STUDENT_DOF = 3.0
# Reweightings after the first (Gaussian) solve; each costs a graph build and a solve from the
# last solution.
REWEIGHT_ROUNDS = 2
# EM rounds of the mixture's fit (from the same start each reweighting), and the fewest
# residuals a hand needs to fit one (fewer keep the Gaussian).
MIXTURE_ROUNDS = 50
MIN_MIXTURE_RESIDUALS = 200


def temporal_residuals(
    joints: np.ndarray, times: np.ndarray, links: np.ndarray, model: str, sigmas: np.ndarray
) -> np.ndarray:
    """[W, H, 21] the whitened norm of each temporal factor's residual at ``joints`` [W, H, 21,
    3] (NaN where absent), under the factors batch builds: indexed by the factor's last frame,
    NaN where it has none. times [W]; links [W, H] (the frame each links back to, -1 none);
    model: the motion model; sigmas [H] each hand's motion sigma."""
    W, H = links.shape
    residuals = np.full(joints.shape[:3], np.nan)
    frames, hands = np.nonzero(links >= 0)
    prev = links[frames, hands]
    dt1 = times[frames] - times[prev]
    velocity1 = (joints[frames, hands] - joints[prev, hands]) / dt1[:, None, None]  # [N, 21, 3]
    if model == "constant_position":
        residuals[frames, hands] = np.linalg.norm(velocity1, axis=-1) / sigmas[hands, None]
        return residuals
    keep = links[prev, hands] >= 0
    frames, hands, prev, dt1, velocity1 = frames[keep], hands[keep], prev[keep], dt1[keep], velocity1[keep]
    prev2 = links[prev, hands]
    dt0 = times[prev] - times[prev2]
    velocity0 = (joints[prev, hands] - joints[prev2, hands]) / dt0[:, None, None]
    scale = sigmas[hands] * (dt0 + dt1) / 2.0
    residuals[frames, hands] = np.linalg.norm(velocity1 - velocity0, axis=-1) / scale[:, None]
    return residuals


def mixture_weights(residuals: np.ndarray) -> np.ndarray:
    """[N] the precision's factor of each temporal factor under a two-component scale mixture of
    isotropic 3D Gaussians fitted by EM to its whitened residuals [N]: the expected precision
    given the residual, sum_k p(k | r) / s_k^2, with the mixture's variance held at the motion
    sigma's (sum_k pi_k s_k^2 = 1), so the learnt sigma stays the prior's overall scale and a
    single Gaussian's residuals (both components alike) give weights of 1."""
    r2 = residuals**2
    total = r2.mean() / 3.0
    if not total > 0.0:
        return np.ones_like(residuals)
    # Start from a narrow and a wide component around the residuals' own spread.
    variances, shares = total * np.array([0.5, 2.0]), np.array([0.5, 0.5])
    for _ in range(MIXTURE_ROUNDS):
        posterior = _component_posterior(r2, shares, variances)
        mass = posterior.sum(axis=0)
        if np.any(mass < 1e-9 * len(r2)):
            break  # one component emptied: a single Gaussian
        shares = mass / len(r2)
        variances = np.maximum((posterior * r2[:, None]).sum(axis=0) / (3.0 * mass), 1e-12 * total)
    posterior = _component_posterior(r2, shares, variances)
    return posterior @ (np.sum(shares * variances) / variances)


def _component_posterior(r2: np.ndarray, shares: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """[N, 2] p(component | residual) of isotropic 3D Gaussians for squared residuals r2 [N]."""
    log_density = np.log(shares) - 1.5 * np.log(variances) - 0.5 * r2[:, None] / variances
    posterior = np.exp(log_density - log_density.max(axis=1, keepdims=True))
    return posterior / posterior.sum(axis=1, keepdims=True)


def temporal_weights(kernel: str, residuals: np.ndarray) -> np.ndarray:
    """The kernel's weight of each temporal factor (its precision's factor), from its whitened
    residual [W, H, 21] (1 where NaN: no factor, or a joint without a solution); the mixture's
    is fitted per hand."""
    error = np.nan_to_num(residuals, nan=0.0)
    if kernel == "mixture":
        weights = np.ones_like(error)
        for h in range(residuals.shape[1]):
            seen = np.isfinite(residuals[:, h])
            if seen.sum() >= MIN_MIXTURE_RESIDUALS:
                weights[:, h][seen] = mixture_weights(residuals[:, h][seen])
        return weights
    if kernel == "student_t":
        weights = (STUDENT_DOF + 3.0) / (STUDENT_DOF + error**2)  # a 3-vector's t weight
    else:
        weights = np.ones_like(error)
    return np.where(np.isnan(residuals), 1.0, weights)


__all__ = ["temporal_residuals", "temporal_weights", "STUDENT_DOF", "REWEIGHT_ROUNDS"]
