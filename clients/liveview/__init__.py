"""The live view: a browser page of a live run, served while it runs.

:class:`LiveView` serves one page with each camera's latest frame and its 2D hands, the 3D hands
(a canvas turned by dragging) and the run's figures; the run calls :meth:`LiveView.publish`
with each frame set. See docs/frontend.md, "Live view".
"""

from .server import LiveView

__all__ = ["LiveView"]
