"""The covariances of a stream's per-frame estimates, read off a hand track's iSAM2 as each
estimate is emitted (IncrementalSmoother with ``compute_covariance``).

What a stream keeps of frame t is its estimate at the time, the filtered x̂_{t|t} = E[x_t | y_<=t]
(y_<=t: every frame's detections up to t). Its error e_t = x_t - x̂_{t|t} has the covariance
Cov(x_t | y_<=t): the marginal of frame t's joints in the iSAM2 after frame t's update. The lag
covariances Poses.lag_covariance asks for are those of the errors of two *different* estimates,
E[e_t e_{t-l}^T] with e_{t-l} = x_{t-l} - x̂_{t-l|t-l} read l frames earlier, and yet they too are
read off the iSAM2 at time t: for a linear Gaussian model, and every l >= 1,

    E[e_t e_{t-l}^T] = Cov(x_t, x_{t-l} | y_<=t).

Write e_{t-l} = (x_{t-l} - x̂_{t-l|t}) + (x̂_{t-l|t} - x̂_{t-l|t-l}). The second term is a function of
y_<=t, and the filtered error e_t is orthogonal to every function of y_<=t (the orthogonality
principle of the conditional mean), so E[e_t e_{t-l}^T] = E[(x_t - x̂_{t|t})(x_{t-l} - x̂_{t-l|t})^T],
the smoothed cross-covariance, which for a Gaussian does not depend on the data. (For l = 1 it is
the starting value of the lag-one covariance smoother, P_{t,t-1|t} = (I - K_t H) A P_{t-1|t-1}:
Shumway and Stoffer, "Time Series Analysis and Its Applications", ch. 6.) So the joint marginal of
frames t, t-1, t-2 in the iSAM2 at emission gives both lags, as exact as the linearisation is:
the projections are linearised at each frame's first estimate (and relinearised as iSAM2 sees
fit), so on the nonlinear model these are Laplace approximations, like batch's.

A re-root (incremental.py) starts a fresh iSAM2 whose history is the marginal of the newest
frame s alone (constant position), so on the next frame t = s + 1 the frame t - 2 = s - 1 is
no longer there. Its lag follows exactly from the old tree: the new graph touches x_{s-1} only
through x_s, so x_{s-1} = E[x_{s-1} | x_s, y_<=s] + w with w independent of everything after,
and

    Cov(x_t, x_{s-1} | y_<=t) = Cov(x_t, x_s | y_<=t) Cov(x_s | y_<=s)^-1 Cov(x_s, x_{s-1} | y_<=s),

the last two read off the old tree at the re-root (:class:`ReRootBridge`).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from .skeleton import NUM_JOINTS
from .types import COVARIANCE_LAGS

_JOINTS = np.arange(NUM_JOINTS)
_HAND = 3 * NUM_JOINTS  # a hand frame's dimension: 21 Point3


@dataclass(frozen=True)
class ReRootBridge:
    """What a re-root keeps of the old tree for the lag that reaches past the new tree's start.

    slot: the frame s the new tree starts from (its marginal); marginal: Cov(x_s | y_<=s)
    [63, 63]; cross: Cov(x_s, x_{s-1} | y_<=s) [63, 63] (m^2, joint-major, xyz within a joint)."""

    slot: int
    marginal: np.ndarray
    cross: np.ndarray

    @classmethod
    def read(cls, isam: gtsam.ISAM2, keys_of, slot: int) -> "ReRootBridge":
        """From the old tree ``isam`` holding frames ``slot`` and ``slot - 1``; keys_of(slot) is
        a frame's 21 keys."""
        full = isam.jointMarginalCovariance(keys_of(slot) + keys_of(slot - 1)).fullMatrix()
        return cls(slot, full[:_HAND, :_HAND], full[:_HAND, _HAND:])

    def lag_to_before(self, cross_now: np.ndarray) -> np.ndarray:
        """Cov(x_t, x_{s-1} | y_<=t) [63, 63] from cross_now = Cov(x_t, x_s | y_<=t) [63, 63]."""
        # numpy's solve: scipy's positive-definite path took 2.5 ms here against numpy's 0.4
        return cross_now @ np.linalg.solve(self.marginal, self.cross)


def frame_covariances(
    isam: gtsam.ISAM2, keys_of, slot: int, earlier: dict[int, int | None], bridge: ReRootBridge | None
) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``slot``'s joints' covariances in the tree ``isam`` just after its update.

    earlier: {lag l: the frame slot - l if ``isam`` holds it, else None} for the lags where the
    hand has an estimate l frames before; a lag not in it is NaN. A frame not held is reached
    through ``bridge`` where it is the frame before the tree's start, else the two estimates
    come from independent systems (another segment of the track) and their cross-covariance is
    zero. keys_of(slot) is a frame's 21 keys.

    -> the joints' marginal covariances [21, 3, 3] and their cross-covariances with themselves
    l = 1, 2 frames before [21, 2, 3, 3] (m^2; Poses.lag_covariance's row)."""
    through_bridge = {
        lag for lag, held in earlier.items() if held is None and bridge is not None and slot - lag == bridge.slot - 1
    }
    frames = [slot] + [slot - lag for lag, held in earlier.items() if held is not None]
    if through_bridge and bridge.slot not in frames:
        frames.append(bridge.slot)
    full = isam.jointMarginalCovariance([k for s in frames for k in keys_of(s)]).fullMatrix()

    def block(other: int) -> np.ndarray:  # Cov(x_slot, x_other) [63, 63]
        i = frames.index(other)
        return full[:_HAND, i * _HAND : (i + 1) * _HAND]

    covariance = _own(block(slot))
    lagged = np.full((NUM_JOINTS, len(COVARIANCE_LAGS), 3, 3), np.nan)
    for index, lag in enumerate(COVARIANCE_LAGS):
        if lag not in earlier:
            continue
        if earlier[lag] is not None:
            lagged[:, index] = _own(block(slot - lag))
        elif lag in through_bridge:
            lagged[:, index] = _own(bridge.lag_to_before(block(bridge.slot)))
        else:
            lagged[:, index] = 0.0
    return covariance, lagged


def _own(block: np.ndarray) -> np.ndarray:
    """Each joint's 3x3 block with itself [21, 3, 3] of a hand-by-hand block [63, 63]."""
    return block.reshape(NUM_JOINTS, 3, NUM_JOINTS, 3)[_JOINTS, :, _JOINTS, :]
