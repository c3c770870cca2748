"""The headless-browser harness itself (tests/browser.py): it must see what goes wrong on a page,
wait on conditions within their bound, and leave no browser behind."""

from __future__ import annotations

import functools
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from browser import BrowserError, open_page

# <link rel="icon" href="data:,">: no favicon request (over http it would be one more request, and a 404)
PAGE = """<!DOCTYPE html><html><head><link rel="icon" href="data:,"></head><body><canvas id="c" width="200" height="100"></canvas><script>
const context = document.getElementById("c").getContext("2d");
context.fillStyle = "#d00"; context.fillRect(20, 20, 100, 50);
%s
document.body.dataset.ready = "1";
</script></body></html>"""


class QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # no request lines in the test output
        pass


def test_console_errors_and_uncaught_exceptions_are_reported(tmp_path):
    page_file = tmp_path / "broken.html"
    page_file.write_text(PAGE % 'console.error("no data"); setTimeout(() => { throw new TypeError("late failure"); }, 0);')
    with open_page(page_file, ready="document.body.dataset.ready === '1'") as page:
        page.evaluate("new Promise(resolve => setTimeout(resolve, 0))")  # the timer before it has fired
        errors = list(page.errors)
    assert any("console.error: no data" in e for e in errors), errors
    assert any("TypeError: late failure" in e for e in errors), errors


def test_a_clean_page_over_http_its_dom_and_screenshot(tmp_path):
    (tmp_path / "index.html").write_text(PAGE % "")
    handler = functools.partial(QuietHandler, directory=str(tmp_path))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/index.html"
        with open_page(url, ready="document.body.dataset.ready === '1'", width=400, height=300) as page:
            errors, requests, dom = page.errors, page.requests, page.dom()
            image = cv2.imdecode(np.frombuffer(page.screenshot(full_page=False), np.uint8), cv2.IMREAD_COLOR)
            process = page._process
    finally:
        server.shutdown()
        thread.join(timeout=10)
        server.server_close()
    assert errors == [] and requests == [url]
    assert 'data-ready="1"' in dom and "<canvas" in dom
    assert image.shape[:2] == (300, 400)
    assert tuple(image[40, 60]) == (0, 0, 221)  # the red rectangle (BGR), where the canvas drew it
    assert process.poll() is not None  # the browser is gone


def test_a_failed_request_is_named(tmp_path):
    (tmp_path / "page.html").write_text(PAGE % "" + '<img src="missing.png">')
    with open_page(tmp_path / "page.html") as page:
        failed = list(page.wait_for(lambda: page.failed))
    assert len(failed) == 1 and failed[0].startswith((tmp_path / "missing.png").as_uri()), failed


def test_a_condition_that_never_holds_fails_within_its_bound(tmp_path):
    (tmp_path / "page.html").write_text(PAGE % "")
    with open_page(tmp_path / "page.html") as page:
        with pytest.raises(BrowserError, match="did not become true within 0.5 s"):
            page.wait_for("window.neverSet === true", timeout=0.5)
