"""Pure geometry and factor graphs: no gRPC, no generated stubs.

    from handgraph.estimators import EstimatorConfig, estimate

    poses = estimate(rig, detections, "batch", EstimatorConfig())

The names below are loaded from their modules on first use, so that importing one module of
the package (the service's conversions need only the types) does not load gtsam and scipy.
"""

import importlib

# name -> the module that defines it
_EXPORTS = {
    "estimate": "methods",
    "METHODS": "methods",
    "BatchSmoother": "batch",
    "IncrementalSmoother": "incremental",
    "EstimatorConfig": "config",
    "Camera": "camera",
    "Rig": "camera",
    "Detections": "types",
    "FrameDetections": "types",
    "Poses": "types",
    "FramePoses": "types",
    "HandSlot": "types",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
