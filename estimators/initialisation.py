"""Starting values for the solvers: a canonical hand placed on a frame's triangulated joints,
and the batch graph's initial value for every joint variable of every present hand.
"""

from __future__ import annotations

import numpy as np

from .geometry import rigid_alignment
from .skeleton import canonical_hand
from .types import HandSlot


def place_canonical_hand(points: np.ndarray, valid: np.ndarray, side: str, lengths: np.ndarray | None = None) -> np.ndarray:
    """[21, 3] a canonical hand fitted to the valid joints of one frame: rigidly aligned when
    3 or more are valid and not collinear, else translated onto the wrist (or any valid joint),
    as the published method attaches its canonical hand to the triangulated wrist."""
    template = canonical_hand(side, lengths)
    idx = np.flatnonzero(valid)
    if idx.size >= 3:
        spread = np.linalg.svd(points[idx] - points[idx].mean(axis=0), compute_uv=False)
        if spread[1] > 0.01 * max(spread[0], 1e-9):
            R, t = rigid_alignment(template[idx], points[idx])
            return template @ R.T + t
    anchor = 0 if valid[0] else (idx[0] if idx.size else None)
    if anchor is None:
        raise ValueError("no valid joint to place a canonical hand on")
    return template - template[anchor] + points[anchor]


def initial_values(
    points: np.ndarray, valid: np.ndarray, present: np.ndarray, links: np.ndarray, hands: tuple[HandSlot, ...], bones: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """[T, H, 21, 3] starting values for every present hand, and [T, H, 21] which of them were
    filled in (not triangulated in their own frame) and so get a weak prior.

    A joint that did not triangulate takes its value from the nearest frame of the same
    time-linked segment where it did (previous first); failing that, from a canonical hand fitted
    to the frame's triangulated joints. A frame with none (a hand bridged from one view) then
    takes its neighbours' completed values, across the frames no view saw where its link skips
    them.
    """
    T, H = present.shape
    init = np.where(valid[..., None], points, np.nan)
    filled = present[..., None] & ~valid
    for h in range(H):
        _fill_along_segments(init, present, links, h)
        for t in np.flatnonzero(present[:, h] & valid[:, h].any(axis=-1)):
            missing = ~np.all(np.isfinite(init[t, h]), axis=-1)
            if np.any(missing):
                template = place_canonical_hand(points[t, h], valid[t, h], hands[h].side, bones[h])
                init[t, h, missing] = template[missing]
        _fill_along_segments(init, present, links, h)
        _fill_across_gaps(init, present, links, h)
    # A NaN starting value makes the first linearisation NaN, and Levenberg-Marquardt then
    # returns the starting values unchanged without a word: refuse instead.
    unset = present & ~np.all(np.isfinite(init), axis=(-1, -2))
    if np.any(unset):
        raise RuntimeError(f"no starting value for the (frame, hand) pairs {np.argwhere(unset)[:5].tolist()}")
    return init, filled


def _fill_along_segments(init: np.ndarray, present: np.ndarray, links: np.ndarray, h: int) -> None:
    """Hand h's missing initial values [T, 21, 3] (NaN) from its time-linked neighbours, forward
    then backward, in place."""
    T = present.shape[0]
    for order in (range(T), range(T - 1, -1, -1)):
        last = None
        for t in order:
            if not present[t, h]:
                last = None
                continue
            if last is not None and (links[t, h] == last or links[last, h] == t):
                missing = ~np.all(np.isfinite(init[t, h]), axis=-1)
                init[t, h, missing] = init[last, h, missing]
            last = t


def _fill_across_gaps(init: np.ndarray, present: np.ndarray, links: np.ndarray, h: int) -> None:
    """Hand h's frames still without values [T, 21, 3] from the frames they are time-linked to,
    forward then backward, in place: a frame bridged from one view whose link skips frames no
    view saw (the track's end reaching out over them) has no adjacent neighbour to copy, and a
    NaN starting value stops Levenberg-Marquardt before its first step. Every other frame is
    complete by now, so only those change."""
    T = present.shape[0]
    later = np.full(T, -1)
    for t in np.flatnonzero(present[:, h] & (links[:, h] >= 0)):
        later[links[t, h]] = t
    for order, neighbour in ((range(T), links[:, h]), (range(T - 1, -1, -1), later)):
        for t in order:
            if present[t, h] and neighbour[t] >= 0:
                missing = ~np.all(np.isfinite(init[t, h]), axis=-1)
                init[t, h, missing] = init[neighbour[t], h, missing]
