"""Motion metrics for surgical skill assessment, from smoothed 3D hand trajectories
(docs/kinematics.md): per person, hand and point, for the whole recording and over windows,
each with a confidence interval.

Pure numpy/scipy, inside estimators/ because it is geometry on estimates and must stay free of
the service and the clients (the layout's one-way dependencies); a package of its own because
the metrics, trajectories, uncertainty and tables are separate responsibilities.
"""

from .config import KinematicsConfig, KinematicsError
from .tables import METRIC_COLUMNS, RANGES, UNITS, Kinematics, MetricRow, frame_table, kinematics

__all__ = ["KinematicsConfig", "KinematicsError", "Kinematics", "MetricRow", "METRIC_COLUMNS", "RANGES", "UNITS", "frame_table", "kinematics"]
