"""Open a report in headless Chromium and check it (Chrome DevTools protocol).

:func:`check_in_browser` starts Debian's ``chromium`` with a fresh profile and the flags a
sandbox-less CI container needs, loads the page, and records

* console errors: ``Runtime.consoleAPICalled`` of type ``error``/``assert``, uncaught
  exceptions (``Runtime.exceptionThrown``) and browser log entries of level ``error``
  (``Log.entryAdded``: failed image or script loads, CSP violations);
* every ``<img>``: complete, natural width and height (> 0 means decoded and rendered);
* a full-page PNG screenshot (``Page.captureScreenshot``);
* every link's resolved ``href`` (``links``; the documentation's check follows them).

Needs the ``websocket-client`` package (test extra) and a ``chromium`` binary.
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from ..errors import InvalidArgumentError

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--hide-scrollbars")


@dataclass(frozen=True)
class BrowserCheck:
    """What the browser saw."""

    console_errors: tuple[str, ...]
    images: tuple[dict, ...]
    screenshot: Path
    title: str
    dom_check: dict
    links: tuple[str, ...] = ()

    @property
    def broken_images(self) -> tuple[dict, ...]:
        return tuple(i for i in self.images if not (i["complete"] and i["naturalWidth"] > 0
                                                    and i["naturalHeight"] > 0))


class _CDP:
    def __init__(self, ws_url: str, timeout: float) -> None:
        import websocket

        self.timeout = timeout
        self.ws = websocket.create_connection(ws_url, timeout=timeout, suppress_origin=True)
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        mid = self.next_id
        self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"CDP {method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_event(self, method: str, timeout: float) -> dict:
        end = time.monotonic() + timeout
        for e in self.events:
            if e.get("method") == method:
                return e
        while time.monotonic() < end:
            msg = json.loads(self.ws.recv())
            self.events.append(msg)
            if msg.get("method") == method:
                return msg
        raise TimeoutError(f"no {method} within {timeout} s")

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        self.ws.settimeout(0.1)
        while time.monotonic() < end:
            try:
                self.events.append(json.loads(self.ws.recv()))
            except Exception:  # websocket timeout: nothing more queued
                continue
        self.ws.settimeout(self.timeout)

    def close(self) -> None:
        self.ws.close()


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _console_errors(events: list[dict]) -> list[str]:
    out = []
    for e in events:
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append("console." + p["type"] + ": " + " ".join(
                str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            out.append("exception: " + str(d.get("exception", {}).get("description",
                                                                     d.get("text", ""))))
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            en = p["entry"]
            out.append(f"log ({en.get('source')}): {en.get('text')} {en.get('url', '')}")
    return out


def check_in_browser(page: str | Path, screenshot: str | Path, *, timeout_s: float = 60.0,
                     chromium: str | None = None) -> BrowserCheck:
    """Load ``page`` (an HTML file) in headless Chromium; see the module docstring."""
    page = Path(page).resolve()
    if not page.is_file():
        raise InvalidArgumentError(f"page must be an existing HTML file, got {str(page)!r}")
    exe = chromium or find_chromium()
    if exe is None:
        raise InvalidArgumentError("no chromium binary on PATH (apt-get install chromium)")
    profile = Path(tempfile.mkdtemp(prefix="csc-chromium-"))
    proc = subprocess.Popen([exe, *FLAGS, f"--user-data-dir={profile}",
                             "--remote-debugging-port=0", "--remote-debugging-address=127.0.0.1",
                             "about:blank"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    cdp = None
    try:
        port_file = profile / "DevToolsActivePort"
        end = time.monotonic() + timeout_s
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if proc.poll() is not None or time.monotonic() > end:
                raise RuntimeError(f"chromium did not start (exit {proc.poll()})")
            time.sleep(0.05)
        port = int(port_file.read_text().splitlines()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list",
                                    timeout=timeout_s) as r:
            targets = json.loads(r.read())
        ws_url = next(t["webSocketDebuggerUrl"] for t in targets if t.get("type") == "page")
        cdp = _CDP(ws_url, timeout_s)
        for domain in ("Runtime", "Log", "Page"):
            cdp.call(f"{domain}.enable")
        cdp.call("Emulation.setDeviceMetricsOverride", width=1280, height=900,
                 deviceScaleFactor=1, mobile=False)
        cdp.call("Page.navigate", url=page.as_uri())
        cdp.wait_event("Page.loadEventFired", timeout_s)
        cdp.drain(0.5)
        js = ("JSON.stringify({title: document.title, images: Array.from(document.images)"
              ".map(i => ({src: i.getAttribute('src'), complete: i.complete, naturalWidth: "
              "i.naturalWidth, naturalHeight: i.naturalHeight})), check: (function(){var e = "
              "document.getElementById('csc-image-check'); return e ? {images: "
              "e.getAttribute('data-images'), broken: e.getAttribute('data-broken'), text: "
              "e.textContent} : {};})(), links: Array.from(document.links).map(a => a.href)})")
        res = cdp.call("Runtime.evaluate", expression=js, returnByValue=True)
        info = json.loads(res["result"]["value"])
        metrics = cdp.call("Page.getLayoutMetrics")
        size = metrics.get("cssContentSize") or metrics["contentSize"]
        height = min(int(size["height"]), 16000)
        shot = cdp.call("Page.captureScreenshot", format="png", captureBeyondViewport=True,
                        clip={"x": 0, "y": 0, "width": 1280, "height": height, "scale": 1})
        screenshot = Path(screenshot)
        screenshot.write_bytes(base64.b64decode(shot["data"]))
        errors = _console_errors(cdp.events)
        try:
            cdp.call("Browser.close")
        except Exception:  # the browser may drop the socket while closing
            pass
        return BrowserCheck(tuple(errors), tuple(info["images"]), screenshot, info["title"],
                            info["check"], tuple(info["links"]))
    finally:
        if cdp is not None:
            try:
                cdp.close()
            except Exception:  # already closed by Browser.close
                pass
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shutil.rmtree(profile, ignore_errors=True)
