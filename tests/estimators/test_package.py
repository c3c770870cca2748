"""The package's public names, and that importing the package stays light."""

import subprocess
import sys

import handgraph.estimators as estimators
from handgraph.estimators import methods, types


def test_public_names_are_the_defining_modules_objects():
    from handgraph.estimators import METHODS, BatchSmoother, Detections, IncrementalSmoother, Poses, estimate

    assert estimate is methods.estimate and METHODS is methods.METHODS
    assert Detections is types.Detections and Poses is types.Poses
    assert BatchSmoother.__module__.endswith(".batch") and IncrementalSmoother.__module__.endswith(".incremental")
    assert set(estimators.__all__) <= set(dir(estimators))


def test_importing_the_package_loads_no_solver():
    code = "import sys, handgraph.estimators; print(sorted(m for m in ('gtsam', 'scipy', 'cv2') if m in sys.modules))"
    loaded = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.strip()
    assert loaded == "[]"
