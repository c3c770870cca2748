"""Pieces both simulators use: the palm-down hand frame and pixel offsets in random directions."""

from __future__ import annotations

import numpy as np

# Hand frame -> world for a palm facing down with the fingers pointing along +y (world z up):
# hand x (radial for a right hand) = -x, hand y (distal) = +y, hand z (volar) = -z.
PALM_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]).T


def random_offsets(rng: np.random.Generator, shape: tuple, radius_range: tuple[float, float]) -> np.ndarray:
    """[*shape, 2] pixel offsets in uniformly random directions with radii in ``radius_range``."""
    angle = rng.uniform(0, 2 * np.pi, shape)
    radius = rng.uniform(*radius_range, shape)
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1) * radius[..., None]
