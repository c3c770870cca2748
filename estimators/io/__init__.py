"""Reading and writing files: rig calibrations, 2D detections, 3D poses, and the caliscope and
OpenPose imports.

The detections and poses formats are specified in docs/formats.md; the calibration layouts in
:mod:`.calibration`. A bad detections or poses file raises :class:`FormatError`, a bad
calibration file :class:`~handgraph.estimators.camera.CalibrationError`; each has a one-line
message naming the file, the place in it and what was expected.
"""

from .caliscope import read_caliscope_holistic
from .calibration import read_rig, write_rig_opencv, write_rig_toml
from .detections import DETECTIONS_FORMAT, read_detections, write_detections
from .openpose import OpenPoseImport, read_openpose
from .poses import (
    POSES_CSV_COLUMNS,
    POSES_CSV_PERSON_COLUMN,
    POSES_FORMAT,
    read_poses,
    read_poses_c3d,
    require_ezc3d,
    trc_hand_slots,
    trc_marker_names,
    write_poses,
)
from .records import FormatError

__all__ = [
    "FormatError",
    "DETECTIONS_FORMAT",
    "POSES_FORMAT",
    "POSES_CSV_COLUMNS",
    "POSES_CSV_PERSON_COLUMN",
    "read_detections",
    "write_detections",
    "read_poses",
    "write_poses",
    "read_poses_c3d",
    "require_ezc3d",
    "read_caliscope_holistic",
    "read_openpose",
    "OpenPoseImport",
    "trc_marker_names",
    "trc_hand_slots",
    "read_rig",
    "write_rig_toml",
    "write_rig_opencv",
]
