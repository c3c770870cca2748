"""Malformed wire messages shared by the conversion's unit tests (test_convert.py) and the
end-to-end checks that a real server delivers the same field paths (test_service_errors.py)."""

from __future__ import annotations

from handgraph.v1 import handgraph_pb2 as pb
from handgraph.v1.convert import rig_to_proto


def rig_with(rig, camera: int, **changes) -> pb.Rig:
    """The rig's message with fields of one camera replaced (a list replaces a repeated field)."""
    message = rig_to_proto(rig)
    for name, value in changes.items():
        field = getattr(message.cameras[camera], name)
        if isinstance(value, list):
            del field[:]
            field.extend(value)
        else:
            setattr(message.cameras[camera], name, value)
    return message


# (camera, changes, the field path a refusal names)
BAD_RIG_FIELDS = [
    (1, {"matrix": [1.0, 0.0, 0.0]}, "rig.cameras[1].matrix"),
    (0, {"matrix": [1000.0, 0, 500, 0, 1000, 400, 0, 0, 2.0]}, "rig.cameras[0].matrix"),
    (2, {"rotation": [1.0, 0, 0, 0, 1, 0, 0, 0, -1]}, "rig.cameras[2].rotation"),
    (0, {"translation": [0.0, float("nan"), 1.0]}, "rig.cameras[0].translation"),
    (3, {"distortion": [0.1, 0.2, 0.3]}, "rig.cameras[3].distortion"),
    (1, {"width": 0}, "rig.cameras[1].width"),
    (2, {"name": ""}, "rig.cameras[2].name"),
    # Finite, but beyond any camera: GTSAM failed on them (IndeterminantLinearSystem).
    (1, {"matrix": [900.0, 1e12, 640, 0, 900, 360, 0, 0, 1]}, "rig.cameras[1].matrix"),
    (2, {"matrix": [1e300, 0, 640, 0, 1e300, 360, 0, 0, 1]}, "rig.cameras[2].matrix"),
    (3, {"matrix": [900.0, 0, 1e300, 0, 900, 360, 0, 0, 1]}, "rig.cameras[3].matrix"),
    (0, {"translation": [1e300, 0.0, 1.0]}, "rig.cameras[0].translation"),
    (1, {"translation": [0.0, 0.0, 2000.0]}, "rig.cameras[1].translation"),
    (2, {"rotation": [1.0, 0, 0, 0, 1, 0, 0, 0.5, 1]}, "rig.cameras[2].rotation"),
    (3, {"distortion": [1e300, 0, 0, 0, 0]}, "rig.cameras[3].distortion"),
    (0, {"height": 200_000}, "rig.cameras[0].height"),
]
