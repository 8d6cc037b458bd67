"""Page checks for the tests: a page's links, and a real headless Chromium driven over the
DevTools protocol (``--remote-debugging-pipe``).

The tests open pages as a reviewer would: wait for them to load, run JavaScript in them (seek
a video, click a button) and take screenshots. Only the standard library is needed: the pipe
carries NUL-terminated JSON messages on file descriptors 3 (to Chromium) and 4 (from it).
"""
from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from html.parser import HTMLParser
from typing import Any

import numpy as np


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.links += [v for k, v in attrs if k in ("src", "href") and v]


def page_links(html: str) -> list[str]:
    """Every ``src`` and ``href`` of a page, in order."""
    parser = _Links()
    parser.feed(html)
    return parser.links


def chromium_binary() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


class Chromium:
    """One headless browser with one page; use as a context manager."""

    def __init__(self, binary: str, width: int = 1400, height: int = 1800, timeout: float = 60.0) -> None:
        self.timeout = timeout
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()

        def wire() -> None:  # in the child: Chromium reads fd 3 and writes fd 4
            # Copies above 4 first, so neither dup2 overwrites the other's source; dup2
            # makes 3 and 4 inheritable.
            read_end = fcntl.fcntl(to_chrome_r, fcntl.F_DUPFD, 10)
            write_end = fcntl.fcntl(from_chrome_w, fcntl.F_DUPFD, 10)
            os.dup2(read_end, 3)
            os.dup2(write_end, 4)

        self.proc = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe",
             "--allow-file-access-from-files", "--autoplay-policy=no-user-gesture-required",
             "--hide-scrollbars", f"--window-size={width},{height}", "about:blank"],
            # close_fds would close 3 and 4 after wire(); the pipes are not inheritable otherwise.
            preexec_fn=wire, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, close_fds=False)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.call("Page.enable", session=self.session)
        self.call("Emulation.setDeviceMetricsOverride", {"width": width, "height": height,
                                                         "deviceScaleFactor": 1, "mobile": False},
                  session=self.session)

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.kill()
        self.proc.wait()
        os.close(self._to_chrome)
        os.close(self._from_chrome)

    def _read_message(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._from_chrome], [], [], left)[0]:
                raise TimeoutError("chromium did not answer in time")
            chunk = os.read(self._from_chrome, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> dict[str, Any]:
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._to_chrome, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def open(self, url: str) -> None:
        """Navigate and wait for the page's load event (images loaded or failed)."""
        self.events.clear()
        self.call("Page.navigate", {"url": url}, session=self.session)
        deadline = time.monotonic() + self.timeout
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            self.events.append(self._read_message(deadline))

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page; promises are awaited."""
        result = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                                "awaitPromise": True}, session=self.session)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page script failed: {result['exceptionDetails']}")
        return result["result"].get("value")

    def screenshot(self, selector: str | None = None) -> np.ndarray:
        """The page (or the element ``selector``) as ``(H, W, 3)`` uint8 RGB."""
        import OpenImageIO as oiio

        params: dict[str, Any] = {"format": "png"}
        if selector:
            box = self.evaluate(f"(function () {{ var r = document.querySelector({json.dumps(selector)})"
                                ".getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; })()")
            params["clip"] = {"x": box[0], "y": box[1], "width": box[2], "height": box[3], "scale": 1}
        data = base64.b64decode(self.call("Page.captureScreenshot", params, session=self.session)["data"])
        with tempfile.NamedTemporaryFile(suffix=".png") as png:
            png.write(data)
            png.flush()
            return oiio.ImageBuf(png.name).get_pixels(oiio.UINT8)[..., :3].copy()

    def save_screenshot(self, path: str) -> None:
        """The whole viewport as a PNG file (for a person to look at)."""
        data = base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"}, session=self.session)["data"])
        with open(path, "wb") as f:
            f.write(data)

    def media_report(self, wait_s: float = 20.0) -> dict[str, Any]:
        """Wait until every ``<video>`` has data (or failed, or ``wait_s`` passed); report the
        images (count, broken) and each video's ``readyState`` and source."""
        return self.evaluate(f"""(async function () {{
          var videos = Array.from(document.querySelectorAll('video'));
          await Promise.race([
            Promise.all(videos.map(function (v) {{
              if (v.readyState >= 2 || v.error) {{ return null; }}
              return new Promise(function (r) {{
                v.addEventListener('loadeddata', r, {{once: true}}); v.addEventListener('error', r, {{once: true}});
              }});
            }})),
            new Promise(function (r) {{ setTimeout(r, {int(wait_s * 1000)}); }})]);
          var images = Array.from(document.images);
          return {{images: images.length,
                   broken: images.filter(function (im) {{ return !im.complete || im.naturalWidth === 0; }}).length,
                   videos: videos.map(function (v) {{ return v.readyState; }}),
                   sources: videos.map(function (v) {{ return v.currentSrc; }})}};
        }})()""")
