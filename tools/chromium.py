"""Headless Chromium for page checks: screenshots, the rendered DOM, element boxes.

Usage (a library; the tests and tools/ui_check.py use it): ``screenshot(url,
out_png)``, ``dump_dom(url)``, and :class:`DevTools` for a page that draws after it
has loaded (Vega) or whose parts lie below the first screen: it drives one page over
the DevTools protocol (``--remote-debugging-pipe``, no port), waits for a condition,
evaluates JavaScript and captures any region of the page.

WebGL runs on SwiftShader (Chromium's CPU renderer: ``--use-angle=swiftshader
--enable-unsafe-swiftshader``), so a page's 3D viewer draws without a GPU. With
``offline=True`` every host name fails to resolve (``--host-resolver-rules``), so a
page that needs the network (a CDN script, a remote decoder) shows it; ``file:`` and
``data:`` URLs are unaffected. ``--virtual-time-budget`` lets the page's timers and
loads finish before the capture.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Self

CHROMIUM_NAMES = ("chromium", "chromium-browser")
# --no-sandbox: needed as root and in most containers; it only loads our own pages.
FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
    "--hide-scrollbars", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
)  # fmt: skip
OFFLINE = ("--host-resolver-rules=MAP * ~NOTFOUND",)


def find_chromium() -> str | None:
    """Path of the Chromium binary, or None (``apt-get install chromium``)."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(
    url: str,
    action: Sequence[str],
    window: tuple[int, int],
    budget_ms: int,
    offline: bool,
    timeout_s: float,
) -> subprocess.CompletedProcess:
    chromium = find_chromium()
    if chromium is None:
        raise FileNotFoundError("chromium not installed: apt-get install chromium")
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        cmd = [chromium, *FLAGS, *(OFFLINE if offline else ())]
        cmd += [f"--user-data-dir={profile}", f"--window-size={window[0]},{window[1]}"]
        cmd += [f"--virtual-time-budget={budget_ms}", *action, url]
        return subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout_s, check=True
        )


def screenshot(
    url: str,
    out: Path,
    window: tuple[int, int] = (1000, 800),
    budget_ms: int = 15000,
    offline: bool = True,
    timeout_s: float = 120.0,
) -> Path:
    """Write a PNG of the page's first ``window`` pixels.

    Args:
        url: what to open (``file://...`` or ``http://...``).
        out: the PNG to write.
        window: (width, height) in CSS pixels.
        budget_ms: virtual time the page gets before the capture.
        offline: make every network name lookup fail.
        timeout_s: wall-clock limit of the browser process.

    Returns:
        ``out``.

    Raises:
        FileNotFoundError: no chromium; subprocess errors if it fails or times out.
    """
    out = Path(out)
    _run(url, [f"--screenshot={out.resolve()}"], window, budget_ms, offline, timeout_s)
    if not out.is_file():
        raise RuntimeError(f"chromium wrote no screenshot {out}")
    return out


def dump_dom(
    url: str,
    window: tuple[int, int] = (1000, 800),
    budget_ms: int = 15000,
    offline: bool = True,
    timeout_s: float = 120.0,
) -> str:
    """The page's DOM (serialized HTML) after ``budget_ms`` of virtual time.

    Arguments as :func:`screenshot`.
    """
    return _run(url, ["--dump-dom"], window, budget_ms, offline, timeout_s).stdout


class DevToolsError(RuntimeError):
    """Chromium exited, answered with an error, or a wait ran out."""


class DevTools:
    """One headless Chromium page driven over the DevTools protocol.

    Chromium reads commands from file descriptor 3 and writes answers and events to
    4 (``--remote-debugging-pipe``), each a JSON message ended by a NUL byte. Use as
    a context manager; the browser's process group is killed on exit.

    Args:
        window: (width, height) of the viewport in CSS pixels.
        offline: make every network name lookup fail (as :func:`screenshot`).
        timeout_s: wall-clock limit of each command and wait.
    """

    def __init__(
        self,
        window: tuple[int, int] = (1400, 900),
        offline: bool = True,
        timeout_s: float = 60.0,
    ) -> None:
        self.window, self.offline, self.timeout_s = window, offline, timeout_s
        self._proc: subprocess.Popen | None = None
        self._profile = ""
        self._buf = b""
        self._kept: list[dict] = []  # messages no wait has asked for yet
        self._id = 0
        self._session = ""

    def __enter__(self) -> Self:
        chromium = find_chromium()
        if chromium is None:
            raise FileNotFoundError("chromium not installed: apt-get install chromium")
        self._profile = tempfile.mkdtemp(prefix="chromium-cdp-")
        to_child, from_child = os.pipe(), os.pipe()  # (read, write) each
        cmd = [chromium, *FLAGS, *(OFFLINE if self.offline else ())]
        cmd += [f"--user-data-dir={self._profile}", "--remote-debugging-pipe"]

        def pipes_on_3_and_4() -> None:  # in the child, before exec
            r, w = os.dup(to_child[0]), os.dup(from_child[1])  # away from 3 and 4
            os.dup2(r, 3)
            os.dup2(w, 4)
            os.set_inheritable(3, True)
            os.set_inheritable(4, True)

        self._proc = subprocess.Popen(
            [*cmd, "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            close_fds=False,  # the pipes' own ends are close-on-exec; 3 and 4 stay
            preexec_fn=pipes_on_3_and_4,
            start_new_session=True,
        )
        os.close(to_child[0])
        os.close(from_child[1])
        self._write = os.fdopen(to_child[1], "wb", buffering=0)
        self._read = os.fdopen(from_child[0], "rb", buffering=0)
        try:
            target = self.call("Target.createTarget", {"url": "about:blank"})
            attached = self.call(
                "Target.attachToTarget",
                {"targetId": target["targetId"], "flatten": True},
            )
            self._session = attached["sessionId"]
            self.call("Page.enable")
            width, height = self.window
            self.call(
                "Emulation.setDeviceMetricsOverride",
                {"width": width, "height": height, "deviceScaleFactor": 1},
                mobile=False,
            )
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Kill the browser's process group and remove its profile."""
        for f in ("_write", "_read"):
            if hasattr(self, f):
                getattr(self, f).close()
        if self._proc is not None:
            try:
                os.killpg(self._proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._proc.wait(timeout=10)
            self._proc = None
        shutil.rmtree(self._profile, ignore_errors=True)

    def call(self, method: str, params: dict | None = None, **extra: Any) -> dict:
        """Send one command (to the page once attached) and return its result.

        ``extra`` is merged into ``params`` (a keyword spelling for flags).
        """
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method}
        msg["params"] = {**(params or {}), **extra}
        if self._session:
            msg["sessionId"] = self._session
        self._write.write(json.dumps(msg).encode() + b"\0")
        answer = self._next(lambda m: m.get("id") == self._id)
        if "error" in answer:
            raise DevToolsError(f"{method}: {answer['error']}")
        return answer.get("result", {})

    def _next(self, wanted) -> dict:
        """The first message, kept or new, for which ``wanted(message)`` holds; the
        others are kept (the latest 1000) for a later wait."""
        for i, msg in enumerate(self._kept):
            if wanted(msg):
                return self._kept.pop(i)
        deadline = time.monotonic() + self.timeout_s
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                msg = json.loads(raw)
                if wanted(msg):
                    return msg
                self._kept = [*self._kept[-999:], msg]
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._read], [], [], left)[0]:
                raise DevToolsError(f"no answer from chromium in {self.timeout_s} s")
            chunk = self._read.read(1 << 16)
            if not chunk:
                raise DevToolsError("chromium closed the DevTools pipe (it exited)")
            self._buf += chunk

    def goto(self, url: str) -> None:
        """Open ``url`` and wait for its load event."""
        self.call("Page.navigate", {"url": url})
        self._next(lambda m: m.get("method") == "Page.loadEventFired")

    def evaluate(self, expression: str) -> Any:
        """The JSON value of a JavaScript expression on the page (awaited)."""
        got = self.call(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": True},
        )
        if "exceptionDetails" in got:
            raise DevToolsError(f"{expression[:80]!r}: {got['exceptionDetails']}")
        return got["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float | None = None) -> Any:
        """Poll a JavaScript expression every 0.1 s until its JSON value is truthy;
        that value. A DOM node comes back as ``{}`` (falsy): test it with ``!!``.

        Raises:
            DevToolsError: still falsy after ``timeout_s`` (default: the page's).
        """
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise DevToolsError(f"timed out waiting for {expression[:120]!r}")
            time.sleep(0.1)

    def boxes(self, selector: str) -> list[tuple[float, float, float, float]]:
        """(x, y, width, height) in page CSS pixels of each element ``selector``
        matches, in document order."""
        js = (
            f"Array.from(document.querySelectorAll({json.dumps(selector)}), e => {{"
            "const r = e.getBoundingClientRect();"
            "return [r.x + scrollX, r.y + scrollY, r.width, r.height]; })"
        )
        return [tuple(b) for b in self.evaluate(js)]

    def screenshot(
        self, out: Path, box: tuple[float, float, float, float] | None = None
    ) -> Path:
        """Write a PNG of ``box`` of the page (x, y, width, height in page CSS
        pixels; it may lie below the viewport), or of the viewport."""
        params: dict[str, Any] = {"format": "png"}
        if box is not None:
            x, y, w, h = box
            params["clip"] = {"x": x, "y": y, "width": w, "height": h, "scale": 1}
            params["captureBeyondViewport"] = True
        data = self.call("Page.captureScreenshot", params)["data"]
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(base64.b64decode(data))
        return out
