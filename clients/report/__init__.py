"""``handgraph report``: one self-contained HTML page of a poses file's motion metrics, for a
surgeon-educator (docs/kinematics.md, "Report").

A package of the clients, not of estimators/: it only presents what
:mod:`handgraph.estimators.kinematics` computes (the metrics, their intervals, the movement
segmentation) and what :mod:`handgraph.clients.rendering` draws (the camera overlays). It is
separate from the command (clients/cli/report.py) so that other front ends (a notebook, the
service) can build the same page. Its parts:

| module | what it owns |
|---|---|
| ``profiles.py`` | the per-frame series the page plots: wrist speed, grip aperture, joints; movements and idle periods |
| ``definitions.py`` | each metric's short definition, for readers of the page |
| ``frames.py`` | one frame of each camera with the estimate drawn over it, as JPEG data URIs |
| ``page.py`` | the HTML: tables written here, the data and the page's own script and style inlined |
| ``assets/`` | ``report.js`` (plots, 3D view) and ``report.css``: no library, nothing fetched at view time |
"""

from .frames import CameraFrame, camera_frames
from .page import build_report

__all__ = ["CameraFrame", "build_report", "camera_frames"]
