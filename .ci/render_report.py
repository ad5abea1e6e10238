#!/usr/bin/env python3
"""Render a report.html in headless Chromium and check it: every image loads and the page logs
no console error, uncaught exception or failed resource. Optionally saves a full-page
screenshot taken by the same browser.

Talks to the browser over the DevTools protocol on a pipe (``--remote-debugging-pipe``: JSON
messages separated by NUL bytes on file descriptors 3 and 4), so only the standard library is
needed, no websocket client and no network port.

Usage: python .ci/render_report.py reports/quick/report.html [--screenshot reports/x.png]
Exit status 0 when the page passes, 1 when it fails (each problem on one line), 2 when the
browser cannot be started.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--remote-debugging-pipe",
]

WIDTH = 1200  # CSS pixels of the window, a desktop browser's

CHECK_IMAGES = """(() => {
  const imgs = Array.from(document.images);
  return JSON.stringify({
    n: imgs.length,
    broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0))
                .map(i => i.alt || i.src.slice(0, 60)),
    width: document.documentElement.scrollWidth,
    height: document.documentElement.scrollHeight,
  });
})()"""


class Browser:
    """A headless Chromium driven over the DevTools pipe."""

    def __init__(self, binary: str, profile: str):
        self._to_r, self._to_w = os.pipe()  # browser reads commands on fd 3
        self._from_r, self._from_w = os.pipe()  # and writes replies on fd 4
        self.proc = subprocess.Popen(
            [binary, *FLAGS, f"--user-data-dir={profile}", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(3, 4),
            preexec_fn=self._wire,
        )
        os.close(self._to_r)
        os.close(self._from_w)
        self._buf, self._id, self.events = b"", 0, []

    def _wire(self):  # in the child: the two pipe ends become fds 3 and 4
        a, b = os.dup(self._to_r), os.dup(self._from_w)  # above 4: no clash when moved
        a, b = os.dup2(a, 100), os.dup2(b, 101)
        os.dup2(a, 3)
        os.dup2(b, 4)

    def send(
        self,
        method: str,
        params: dict | None = None,
        session: str | None = None,
        timeout: float = 30.0,
    ) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_w, json.dumps(msg).encode() + b"\0")
        while True:
            reply = self.receive(timeout)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def receive(self, timeout: float) -> dict:
        end = time.monotonic() + timeout
        while b"\0" not in self._buf:
            import select

            left = end - time.monotonic()
            if left <= 0 or not select.select([self._from_r], [], [], left)[0]:
                raise TimeoutError("no answer from the browser")
            chunk = os.read(self._from_r, 1 << 16)
            if not chunk:
                raise RuntimeError("the browser closed the pipe")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def wait_for(self, method: str, timeout: float = 30.0) -> dict:
        for i, e in enumerate(self.events):
            if e.get("method") == method:
                return self.events.pop(i)
        end = time.monotonic() + timeout
        while True:
            e = self.receive(max(end - time.monotonic(), 0.01))
            if e.get("method") == method:
                return e
            self.events.append(e)

    def close(self):
        try:
            self.send("Browser.close", timeout=5)
        except Exception:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def problems_of(events: list[dict]) -> list[str]:
    """Console errors, uncaught exceptions and failed loads among the DevTools events."""
    out = []
    for e in events:
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append(
                "console error: "
                + " ".join(str(a.get("value", a.get("description"))) for a in p.get("args", []))
            )
        elif m == "Runtime.exceptionThrown":
            out.append("uncaught exception: " + p["exceptionDetails"].get("text", ""))
        elif m == "Log.entryAdded" and p["entry"].get("level") == "error":
            out.append(f"log error: {p['entry'].get('text', '')} {p['entry'].get('url', '')}")
        elif m == "Network.loadingFailed":
            out.append(f"failed to load: {p.get('errorText')}")
    return out


def check(page: Path, screenshot: Path | None, binary: str) -> list[str]:
    with tempfile.TemporaryDirectory(prefix="shbmm-chromium-") as profile:
        b = Browser(binary, profile)
        try:
            target = b.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            s = b.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Page", "Runtime", "Log", "Network"):
                b.send(f"{domain}.enable", session=s)
            view = {"width": WIDTH, "height": 900, "deviceScaleFactor": 1, "mobile": False}
            b.send("Emulation.setDeviceMetricsOverride", view, session=s)
            b.send("Page.navigate", {"url": page.resolve().as_uri()}, session=s)
            b.wait_for("Page.loadEventFired", timeout=60)
            time.sleep(0.5)  # late console messages
            res = b.send(
                "Runtime.evaluate", {"expression": CHECK_IMAGES, "returnByValue": True}, session=s
            )
            info = json.loads(res["result"]["value"])
            found = problems_of(b.events)
            if info["n"] == 0:
                found.append("no images on the page")
            found += [f"image did not load: {x}" for x in info["broken"]]
            if screenshot is not None:
                view["height"] = min(info["height"], 16000)  # the whole page
                b.send("Emulation.setDeviceMetricsOverride", view, session=s)
                shot = b.send("Page.captureScreenshot", {"format": "png"}, session=s)
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                tmp = screenshot.with_name(f".{screenshot.name}.tmp")
                tmp.write_bytes(base64.b64decode(shot["data"]))
                tmp.replace(screenshot)
            print(
                f"{page}: {info['n']} images, {len(found)} problems "
                f"({info['width']}x{info['height']} px)"
            )
            return found
        finally:
            b.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("page", type=Path, help="the report.html to render")
    ap.add_argument("--screenshot", type=Path, help="save a full-page PNG here")
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    ap.add_argument("--browser", default=found, help="the Chromium binary (default: on PATH)")
    args = ap.parse_args(argv)
    if not args.browser:
        print("render_report: error: no chromium on PATH", file=sys.stderr)
        return 2
    if not args.page.is_file():
        print(f"render_report: error: {args.page}: file not found", file=sys.stderr)
        return 2
    try:
        found = check(args.page, args.screenshot, args.browser)
    except (OSError, RuntimeError, TimeoutError) as exc:
        print(f"render_report: error: {args.browser}: {exc}", file=sys.stderr)
        return 2
    for p in found:
        print(f"{args.page}: {p}", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
