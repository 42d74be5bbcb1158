"""Look at each Rerun recording as a person would: `make look`.

Serves every ``reports/rerun/<stage>.rrd`` with Rerun's own web viewer (``rerun --serve-web``,
bound to 127.0.0.1 only), opens it in headless Chromium (Debian's ``chromium``; software WebGL,
no GPU), waits until the viewer has loaded and the picture stops changing, and writes
``reports/rerun/screenshots/<stage>.png`` — what someone sees on opening the file, before any
click. Chromium is driven through the Chrome DevTools protocol (a websocket; ``aiohttp``, which
the venv has through dvc).

``python tools/look.py [STAGE ...] [--rrd-dir reports/rerun] [--out DIR] [--size 1600x900]``
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from pathlib import Path

import aiohttp
from rerun.chunk import RrdReader

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from pipeline import viewcheck  # noqa: E402
from pipeline.cli import STAGES  # noqa: E402  (the repository, run as a script)

HOST = "127.0.0.1"
DOCS_DIR = Path("docs/rerun")  # the pictures docs/rerun.md shows (`--docs`)
PROVENANCE = "PROVENANCE.json"
# The gRPC-web call by which the viewer reads the served recording.
DATA_REQUEST = "MessageProxyService/ReadMessages"
# The page's viewer handle (index.html sets `window._handle`) and its state, decoded.
VIEWER_STATE = (
    "(() => { const h = window._handle; if (!h) return '';"
    " try { return new TextDecoder('latin1').decode(h.viewer_state()); }"
    " catch (e) { return ''; } })()"
)
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",  # WebGL on the CPU: the viewer's renderer without a GPU
    "--hide-scrollbars",
    "--mute-audio",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def wait_listening(port: int, timeout: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before port {port} opened")
        with socket.socket() as s:
            if s.connect_ex((HOST, port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listens on {HOST}:{port} after {timeout:.0f} s")


def end_group(proc: subprocess.Popen) -> None:
    """End the process group `proc` leads (started with ``start_new_session``): TERM, then KILL."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(10)
            time.sleep(0.5)  # let the group's other members exit too
        except subprocess.TimeoutExpired:
            continue
    proc.wait()


class Viewer:
    """``rerun --serve-web`` of one recording on loopback ports; a context manager."""

    def __init__(self, rrd: Path, rerun_bin: Path) -> None:
        self.rrd, self.rerun_bin = rrd, rerun_bin
        self.grpc_port, self.web_port = free_port(), free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        proxy = f"rerun+http://{HOST}:{self.grpc_port}/proxy"
        return f"http://{HOST}:{self.web_port}/?url={urllib.parse.quote(proxy, safe='')}"

    def __enter__(self) -> Viewer:
        cmd = [str(self.rerun_bin), "--serve-web", "--bind", HOST, "--port", str(self.grpc_port),
               "--web-viewer-port", str(self.web_port), str(self.rrd)]
        # Its own process group: the venv's `rerun` is a wrapper that starts the viewer binary
        # as a child, and both must end with this context.
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
        wait_listening(self.web_port, 30, self.proc)
        wait_listening(self.grpc_port, 30, self.proc)
        return self

    def __exit__(self, *exc) -> None:
        if self.proc is not None:
            end_group(self.proc)


class Browser:
    """Headless Chromium with a fresh profile and the DevTools protocol on a loopback port."""

    def __init__(self, chromium: str, width: int, height: int) -> None:
        self.chromium, self.width, self.height = chromium, width, height
        self.profile = Path(tempfile.mkdtemp(prefix="look-chromium-"))
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> Browser:
        cmd = [self.chromium, *CHROMIUM_FLAGS, f"--user-data-dir={self.profile}",
               "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
               f"--window-size={self.width},{self.height}", "about:blank"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
        port_file = self.profile / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.is_file() and port_file.read_text().strip()):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        self.port = int(port_file.read_text().split()[0])
        return self

    def __exit__(self, *exc) -> None:
        if self.proc is not None:
            end_group(self.proc)
        shutil.rmtree(self.profile, ignore_errors=True)

    async def screenshot(self, url: str, recording_id: str, settle_s: float, timeout_s: float
                         ) -> tuple[bytes, int]:
        """Open `url` and wait until the viewer shows the recording `recording_id` (its state
        names it), no data has arrived for `settle_s`, and neither its state nor two screenshots
        `settle_s` apart differ (it has drawn everything it received); return the PNG and the
        bytes of recording data it read."""
        async with aiohttp.ClientSession() as http:
            async with http.put(f"http://{HOST}:{self.port}/json/new?about:blank") as resp:
                target = await resp.json()
            async with http.ws_connect(target["webSocketDebuggerUrl"], max_msg_size=0) as ws:
                page = _Page(ws)
                await page.call("Emulation.setDeviceMetricsOverride", width=self.width,
                                height=self.height, deviceScaleFactor=1, mobile=False)
                await page.call("Network.enable")
                await page.call("Page.navigate", url=url)
                deadline = time.monotonic() + timeout_s
                previous, png = None, b""
                while time.monotonic() < deadline:
                    await page.idle(settle_s, deadline)
                    state = await page.viewer_state()
                    shot = await page.call("Page.captureScreenshot", format="png")
                    png = base64.b64decode(shot["data"])
                    digest = hashlib.sha256(png + state.encode("utf-8")).digest()
                    if digest == previous and f"recording_id={recording_id}" in state:
                        break
                    previous = digest
                return png, page.bytes_in


class _Page:
    """One DevTools session: numbered calls, and the network traffic seen meanwhile."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws, self.next_id = ws, 0
        self.bytes_in, self.last_data = 0, time.monotonic()
        self.streams: set[str] = set()  # the viewer's requests for the recording's messages

    def _event(self, msg: dict) -> None:
        method, params = msg.get("method"), msg.get("params", {})
        if method == "Network.requestWillBeSent" and DATA_REQUEST in params["request"]["url"]:
            self.streams.add(params["requestId"])
            self.last_data = time.monotonic()
        elif method == "Network.dataReceived" and params.get("requestId") in self.streams:
            self.bytes_in += int(params.get("dataLength", 0))
            self.last_data = time.monotonic()

    async def call(self, method: str, **params) -> dict:
        self.next_id += 1
        my_id = self.next_id
        await self.ws.send_json({"id": my_id, "method": method, "params": params})
        while True:
            msg = await self.ws.receive_json()
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self._event(msg)

    async def viewer_state(self) -> str:
        """The web viewer's state (`WebHandle.viewer_state`, bytes naming the open recording and
        route) as text; empty until the viewer has started."""
        result = await self.call("Runtime.evaluate", returnByValue=True, expression=VIEWER_STATE)
        return str(result.get("result", {}).get("value") or "")

    async def idle(self, quiet_s: float, deadline: float) -> None:
        """Wait until recording data has arrived and then none for `quiet_s` (or the deadline)."""
        while time.monotonic() < deadline:
            wait = self.last_data + quiet_s - time.monotonic()
            if wait <= 0 and self.bytes_in > 0:
                return
            wait = max(wait, 0.5)
            try:
                self._event(await asyncio.wait_for(self.ws.receive_json(), timeout=wait))
            except TimeoutError:
                pass


def recording_id(rrd: Path) -> str:
    """The id of the (first) recording in `rrd`."""
    return RrdReader(rrd).recordings()[0].recording_id


def look(stages: list[str], rrd_dir: Path, out: Path, width: int, height: int,
         settle_s: float, timeout_s: float) -> list[Path]:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("look: chromium not found (Debian: apt-get install -y chromium)")
    rerun_bin = Path(sys.executable).parent / "rerun"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with Browser(chromium, width, height) as browser:
        for stage in stages:
            rrd = rrd_dir / f"{stage}.rrd"
            if not rrd.is_file():
                raise SystemExit(f"look: {rrd} not found (run the stage first)")
            started = time.monotonic()
            with Viewer(rrd, rerun_bin) as viewer:
                png, got = asyncio.run(browser.screenshot(viewer.url, recording_id(rrd),
                                                          settle_s, timeout_s))
            path = out / f"{stage}.png"
            path.write_bytes(png)
            written.append(path)
            problems = viewcheck.check(rrd)
            state = ("every view has data on the timeline it opens on" if not problems
                     else "\n  ".join(["views without data:", *problems]))
            print(f"look: {path} ({len(png) // 1024} KiB, {time.monotonic() - started:.0f} s, "
                  f"viewer read {got / 1e6:.2f} of {rrd.stat().st_size / 1e6:.2f} MB); "
                  f"{rrd.name}: {state}")
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tools/look.py", description=__doc__.splitlines()[0])
    parser.add_argument("stages", nargs="*", metavar="STAGE", help=f"any of {', '.join(STAGES)}")
    parser.add_argument("--rrd-dir", type=Path, default=Path("reports/rerun"))
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--docs", action="store_true",
                        help=f"write the pictures of {DOCS_DIR} with their provenance "
                             f"({DOCS_DIR / PROVENANCE}): the run they show")
    parser.add_argument("--size", default="1600x900")
    parser.add_argument("--settle", type=float, default=4.0, help="seconds between screenshots")
    parser.add_argument("--timeout", type=float, default=600.0,
                        help="seconds per recording (the viewer renders on the CPU)")
    args = parser.parse_args(argv)
    unknown = [s for s in args.stages if s not in STAGES]
    if unknown:
        parser.error(f"unknown stage(s) {unknown}; choose from {', '.join(STAGES)}")
    if args.docs and args.stages:
        parser.error("--docs retakes every picture (one provenance for all of them)")
    width, height = (int(v) for v in args.size.lower().split("x"))
    out = args.out or (ROOT / DOCS_DIR if args.docs else args.rrd_dir / "screenshots")
    written = look(args.stages or list(STAGES), args.rrd_dir, out, width, height, args.settle,
                   args.timeout)
    if args.docs:
        write_provenance(out / PROVENANCE, written, args.rrd_dir.parent / "summary.json")
    return 0


def summary_digest(summary: Path) -> str:
    """SHA-256 of a run's ``reports/summary.json``: which run a picture shows."""
    return hashlib.sha256(summary.read_bytes()).hexdigest()


def write_provenance(path: Path, pictures: list[Path], summary: Path) -> None:
    """Beside the docs' pictures: the run they were taken from (its summary.json's hash, the
    commit), so a test can tell when the run moved on and the pictures did not."""
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    record = {"summary_json_sha256": summary_digest(summary), "commit": commit,
              "pictures": sorted(p.name for p in pictures)}
    path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"look: {path}: the run of summary.json {record['summary_json_sha256'][:12]}")


if __name__ == "__main__":
    raise SystemExit(main())
