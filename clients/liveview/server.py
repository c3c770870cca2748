"""The live view's HTTP server: one page, its /state and each camera's latest image.

:class:`LiveView` serves from a daemon thread (the standard library's ThreadingHTTPServer: the
view is a few small requests a second, no framework needed). It binds to 127.0.0.1 unless told
otherwise, because it has no authentication: whoever reaches the port sees the cameras.

Endpoints (docs/frontend.md, "Live view"):

- ``GET /``: the page (page.html, inline script and style, nothing fetched from elsewhere);
- ``GET /state``: JSON, the newest set's sequence number, cameras, 3D hands and figures;
- ``GET /frame/<camera>.jpg``: that camera's newest frame with its 2D hands, at most
  :data:`~.latest.VIEW_WIDTH` px wide (any query string is ignored; the page adds the set's
  sequence number so that the browser never shows a cached image).
"""

from __future__ import annotations

import json
import logging
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import quote, unquote, urlsplit

from handgraph.estimators.types import FrameDetections, FramePoses

from .latest import LatestSet

log = logging.getLogger(__name__)

FRAME_PREFIX = "/frame/"


def frame_url(camera: str, seq: int) -> str:
    """The path of a camera's image for the set ``seq``."""
    return f"{FRAME_PREFIX}{quote(camera, safe='')}.jpg?seq={seq}"


class LiveView:
    """A browser view of a live run (module docstring). ``port=0`` lets the system choose;
    :attr:`url` says where it listens. Call :meth:`publish` with each frame set; use it as a
    context manager, or call :meth:`close`."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.latest = LatestSet()
        page = resources.files(__package__).joinpath("page.html").read_bytes()
        try:
            self._server = ThreadingHTTPServer((host, port), _handler(self.latest, page))
        except OSError as error:
            raise OSError(f"the live view cannot listen on {host}:{port}: {error.strerror or error}") from None
        self._server.daemon_threads = True  # a page's request never keeps the process alive
        self.host, self.port = self._server.server_address[:2]
        self._thread = threading.Thread(target=self._server.serve_forever, name="liveview", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def publish(
        self,
        frame_set: dict | None,
        detections2d: FrameDetections | None = None,
        poses: FramePoses | None = None,
        figures: dict | None = None,
    ) -> int:
        """Show a new frame set; its sequence number. Only the latest set is kept.

        frame_set: camera name -> BGR image [H, W, 3] uint8 (a camera left out keeps its last
        frame). The images are kept by reference until a page asks for them, so do not write
        into them after publishing. detections2d: the set's 2D hands (keypoints [C, H, 21, 2]
        pixels, confidence [C, H, 21], drawn on that set's images in each side's colour);
        poses: its 3D hands; figures: the run's figures (e.g. ``LiveFigures.snapshot()``), any
        JSON-like dict. A part given as None keeps the last one published, so the stage that has
        the images and the one that has the 3D hands may each publish their own part.
        """
        return self.latest.publish(frame_set, detections2d, poses, figures)

    def close(self) -> None:
        """Stop serving and release the port."""
        self._server.shutdown()
        self._server.server_close()
        self._thread.join()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _handler(latest: LatestSet, page: bytes) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        server_version = "handgraph-liveview"

        def do_GET(self):  # noqa: N802 (the standard library's name)
            path = urlsplit(self.path).path
            if path in ("/", "/index.html"):
                self._send(HTTPStatus.OK, "text/html; charset=utf-8", page)
            elif path == "/state":
                body = json.dumps(latest.state(frame_url), allow_nan=False, separators=(",", ":")).encode()
                self._send(HTTPStatus.OK, "application/json", body)
            elif path.startswith(FRAME_PREFIX) and path.endswith(".jpg"):
                camera = unquote(path[len(FRAME_PREFIX) : -len(".jpg")])
                jpeg = latest.jpeg(camera)
                if jpeg is None:
                    self._send(HTTPStatus.NOT_FOUND, "text/plain; charset=utf-8", f"no frame of camera {camera!r} yet\n".encode())
                else:
                    self._send(HTTPStatus.OK, "image/jpeg", jpeg)
            else:
                self._send(HTTPStatus.NOT_FOUND, "text/plain; charset=utf-8", b"not found: the view serves /, /state and /frame/<camera>.jpg\n")

        def _send(self, status: HTTPStatus, content_type: str, body: bytes) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")  # always the newest set
            self.end_headers()
            try:
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the page went away meanwhile: nothing to tell it

        def log_message(self, format, *args):  # noqa: A002 (the standard library's signature)
            log.debug("%s %s", self.address_string(), format % args)

    return Handler
