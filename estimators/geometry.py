"""Small rotation helpers shared by the simulators, the initialisation and the reference method."""

from __future__ import annotations

import numpy as np


def axis_angle_to_matrix(vectors: np.ndarray) -> np.ndarray:
    """[..., 3] rotation vectors -> [..., 3, 3] rotation matrices (Rodrigues' formula)."""
    vectors = np.asarray(vectors, dtype=np.float64)
    theta = np.linalg.norm(vectors, axis=-1, keepdims=True)
    k = np.where(theta > 1e-12, vectors / np.maximum(theta, 1e-12), 0.0)
    K = np.zeros(vectors.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    theta = theta[..., None]
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def procrustes_rotation(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The proper rotation R [3, 3] minimising |P R^T - Q|_F for row sets P, Q [N, 3] (R P_i ~ Q_i).

    A reflection is never returned, even where it would fit better.
    """
    u, _, vt = np.linalg.svd(Q.T @ P)
    d = 1.0 if np.linalg.det(u @ vt) >= 0 else -1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rigid_alignment(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising |R source_i + t - target_i| over corresponding rows [N, 3] (Kabsch)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    R = procrustes_rotation(source - mu_s, target - mu_t)
    return R, mu_t - R @ mu_s
