"""An EstimatorConfig built past its own checks, for the tests of the safety net behind them.

EstimatorConfig.validate() and the wire refuse the values that are known to break the solver;
the estimators and the service must still hold for any value that gets through. This subclass
skips the checks (dataclasses.replace keeps the class, so the estimators' own copies skip them
too), which is how such a value reaches the solver in a test.
"""

from __future__ import annotations

import dataclasses

from handgraph.estimators.config import EstimatorConfig


@dataclasses.dataclass
class UncheckedConfig(EstimatorConfig):
    def validate(self) -> None:
        pass
