"""Medians of the small arrays a hand profile and its priors' strength take, with numpy's numbers
at a fraction of its cost: a stream re-estimates its hands' profiles on every warm-up frame, and
np.nanmedian's masked-array path for small arrays cost each of those frames milliseconds per hand.
"""

from __future__ import annotations

import numpy as np


def nan_median(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """np.nanmedian along ``axis``, the same numbers (the mean of the two middle values of an
    even count), without its masked-array path for small arrays, which cost a stream's warm-up
    frames a few milliseconds per hand. NaN where a lane holds no number."""
    ordered = np.sort(values, axis=axis)  # NaN last
    count = (~np.isnan(values)).sum(axis=axis, keepdims=True)
    low, high = (np.take_along_axis(ordered, np.maximum(k, 0), axis=axis) for k in ((count - 1) // 2, count // 2))
    return np.squeeze(np.where(count > 0, (low + high) / 2.0, np.nan), axis=axis)


def small_median(values: np.ndarray) -> float:
    """np.median of a short 1-D array without NaN, the same number (the mean of the two middle
    values of an even count; (x + x) / 2 is x), at a fraction of its cost on a few values: a
    stream's warm-up frames take two per hand."""
    ordered = np.sort(values)
    return float((ordered[(len(ordered) - 1) // 2] + ordered[len(ordered) // 2]) / 2.0)
