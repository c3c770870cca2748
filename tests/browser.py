"""A real headless browser for tests: Debian's chromium driven over the Chrome DevTools Protocol.

:func:`open_page` opens a file or an http URL in a fresh headless chromium and returns a
:class:`Page` that collects what a person would see go wrong (console errors, uncaught
exceptions, failed or outgoing network requests) and lets a test evaluate JavaScript, wait for a
condition with a bounded timeout, read the rendered DOM and take a PNG screenshot::

    with open_page(path, ready="document.body.dataset.ready === '1'") as page:
        assert page.errors == []
        png = page.screenshot()

Why CDP and not ``chromium --screenshot``: the command-line screenshot cannot tell a page that
threw from one that did not, and can only wait a fixed time; over the protocol every console
message and exception arrives as an event, and readiness is a condition we poll for.

Each browser gets its own temporary --user-data-dir (no state shared between runs), runs with
--no-sandbox (the tests run as root) and is killed when the page is closed. The debugging port
is chosen by chromium (--remote-debugging-port=0) and read from the DevToolsActivePort file it
writes, so parallel runs never collide.
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

import websocket

CHROMIUM = "/usr/bin/chromium"
START_TIMEOUT_S = 30.0
COMMAND_TIMEOUT_S = 30.0
POLL_S = 0.05  # between two evaluations of a wait_for condition


class BrowserError(RuntimeError):
    """The browser could not be started, or a protocol command failed."""


def chromium_path() -> str:
    """Debian's chromium (/usr/bin/chromium, or ``chromium`` on the PATH)."""
    found = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    if found is None:
        raise BrowserError("chromium is not installed: apt-get install chromium (the browser tests need Debian's chromium)")
    return found


class Page:
    """One tab of a headless chromium. errors: console errors and uncaught exceptions, one line
    each; requests: every URL the page asked for (files, data: URIs included); failed: the
    requests that failed, with why."""

    def __init__(self, width: int = 1280, height: int = 900):
        self._profile = Path(tempfile.mkdtemp(prefix="handgraph-chromium-"))
        self._process = subprocess.Popen(
            [
                chromium_path(), "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
                "--no-default-browser-check", "--disable-extensions", "--hide-scrollbars", "--mute-audio",
                "--disable-dev-shm-usage",  # containers often have a small /dev/shm
                f"--user-data-dir={self._profile}", "--remote-debugging-port=0", f"--window-size={width},{height}",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.failed: list[str] = []
        self._urls: dict[str, str] = {}  # request id -> URL, to name a failed request
        self._next_id = 0
        try:
            self._socket = websocket.create_connection(self._page_socket_url(), timeout=COMMAND_TIMEOUT_S, suppress_origin=True)
            for domain in ("Runtime", "Log", "Page", "Network"):
                self.send(f"{domain}.enable")
            self.send("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.close()
            raise

    def _page_socket_url(self) -> str:
        """The websocket URL of the browser's first tab, once chromium says which port it serves."""
        port_file = self._profile / "DevToolsActivePort"
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                raise BrowserError(f"chromium exited with status {self._process.returncode} before it served the protocol")
            lines = port_file.read_text().splitlines() if port_file.exists() else []
            if len(lines) >= 2:  # the file is complete once it has the port and the browser's path
                with urllib.request.urlopen(f"http://127.0.0.1:{int(lines[0])}/json/list", timeout=COMMAND_TIMEOUT_S) as reply:
                    targets = json.load(reply)
                pages = [t for t in targets if t.get("type") == "page"]
                if pages:
                    return pages[0]["webSocketDebuggerUrl"]
            time.sleep(POLL_S)
        raise BrowserError(f"chromium did not serve the DevTools protocol within {START_TIMEOUT_S:g} s")

    # -- the protocol ---------------------------------------------------------------------------

    def send(self, method: str, timeout: float = COMMAND_TIMEOUT_S, **params) -> dict:
        """Run one protocol command and return its result; events that arrive meanwhile are recorded."""
        self._next_id += 1
        ident = self._next_id
        self._socket.send(json.dumps({"id": ident, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            self._socket.settimeout(max(deadline - time.monotonic(), 0.01))
            try:
                message = json.loads(self._socket.recv())
            except websocket.WebSocketTimeoutException:
                raise BrowserError(f"{method}: no answer within {timeout:g} s") from None
            if message.get("id") == ident:
                if "error" in message:
                    raise BrowserError(f"{method}: {message['error'].get('message', message['error'])}")
                return message.get("result", {})
            self._record(message)

    def _record(self, event: dict) -> None:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            text = details.get("exception", {}).get("description") or details.get("text", "exception")
            self.errors.append(f"uncaught: {text} ({details.get('url', '')}:{details.get('lineNumber', '?')})")
        elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            self.errors.append("console.error: " + " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", [])))
        elif method == "Log.entryAdded" and params["entry"].get("level") == "error":
            self.errors.append(f"log: {params['entry'].get('text', '')} {params['entry'].get('url', '')}".strip())
        elif method == "Network.requestWillBeSent":
            self.requests.append(params["request"]["url"])
            self._urls[params["requestId"]] = params["request"]["url"]
        elif method == "Network.loadingFailed":
            self.failed.append(f"{self._urls.get(params['requestId'], params['requestId'])}: {params.get('errorText', 'failed')}")

    # -- what tests use ------------------------------------------------------------------------

    def open(self, target: str | Path, ready: str | None = None, timeout: float = COMMAND_TIMEOUT_S) -> None:
        """Load a file path or a URL and wait until the load event (and ``ready``, a JavaScript
        condition, when given) within ``timeout`` s."""
        url = target if isinstance(target, str) and "://" in target else Path(target).resolve().as_uri()
        self.send("Page.navigate", url=url)
        self.wait_for("document.readyState === 'complete'", timeout)
        if ready is not None:
            self.wait_for(ready, timeout)

    def evaluate(self, expression: str):
        """The value of a JavaScript expression (awaited if it is a promise), as JSON gives it."""
        result = self.send("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise BrowserError(f"{expression!r} threw: {details.get('exception', {}).get('description', details.get('text'))}")
        return result["result"].get("value")

    def wait_for(self, condition: str | Callable[[], object], timeout: float = COMMAND_TIMEOUT_S):
        """Wait until ``condition`` is truthy, at most ``timeout`` s; its value. condition: a
        JavaScript expression, or a Python callable checked after each round trip to the page
        (for what the events say, e.g. ``lambda: page.failed``)."""
        deadline = time.monotonic() + timeout
        while True:
            if callable(condition):
                self.evaluate("0")  # a round trip: the events sent before it are recorded
                value = condition()
            else:
                value = self.evaluate(condition)
            if value:
                return value
            if time.monotonic() > deadline:
                raise BrowserError(f"{condition!r} did not become true within {timeout:g} s; errors: {self.errors}")
            time.sleep(POLL_S)

    def dom(self) -> str:
        """The rendered document, as HTML."""
        return self.evaluate("document.documentElement.outerHTML")

    def screenshot(self, full_page: bool = True) -> bytes:
        """A PNG of the viewport, or of the whole page."""
        result = self.send("Page.captureScreenshot", format="png", captureBeyondViewport=full_page)
        return base64.b64decode(result["data"])

    def close(self) -> None:
        """Kill the browser and remove its profile."""
        socket = getattr(self, "_socket", None)
        if socket is not None:
            socket.close()
        if self._process.poll() is None:
            self._process.kill()
        self._process.wait(timeout=COMMAND_TIMEOUT_S)
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Page:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_page(target: str | Path, ready: str | None = None, width: int = 1280, height: int = 900, timeout: float = COMMAND_TIMEOUT_S) -> Page:
    """A new headless browser showing ``target`` (a file path or URL), loaded and ``ready``.
    Use it as a context manager: leaving it kills the browser."""
    page = Page(width, height)
    try:
        page.open(target, ready, timeout)
    except BaseException:
        page.close()
        raise
    return page
