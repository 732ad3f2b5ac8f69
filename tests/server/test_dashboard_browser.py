"""The dashboard in headless Chromium (Debian's `chromium`), driven over the Chrome DevTools
Protocol with the `websockets` client we already depend on (no driver download, works offline).

A StreamServer is fed synthetic labelled frames at 100 Hz by a task; the page must connect,
draw the markers, bones and unlabelled points, show label names and fps, compute the pelvis
speed, show a label on hover, freeze on pause, say when the stream is lost and reconnect.
A screenshot goes to tests/output/dashboard.png.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.client import connect

from qtm_live.frame import Frame
from qtm_live.markerset import load_markerset
from qtm_live.session import SessionInfo, Stats
from server.app import DEFAULT_DASHBOARD, StreamServer
from tests.conftest import ROOT

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]

OUTPUT = ROOT / "tests" / "output"
THREE = DEFAULT_DASHBOARD / "node_modules" / "three" / "build" / "three.module.js"
SPEED_MM_S = 1500.0
MISSING = "RHAND"  # never seen: must not be drawn
N_UNLABELLED = 2


# Pixels of the WebGL canvas (preserveDrawingBuffer) in a 9x9 box around a page position:
# how many are bright and unsaturated (bones, #c9d6e3; markers are saturated colours) and how
# many mid grey (unlabelled points, #8a8a8a).
PIXELS_JS = """(() => {
  const mid = (a, b) => ({x: (a.x + b.x) / 2, y: (a.y + b.y) / 2});
  const at = %s;
  const c = document.querySelector('#view canvas'), r = c.getBoundingClientRect();
  const off = document.createElement('canvas'); off.width = c.width; off.height = c.height;
  const g = off.getContext('2d'); g.drawImage(c, 0, 0);
  const px = Math.round((at.x - r.left) * c.width / r.width), py = Math.round((at.y - r.top) * c.height / r.height);
  const d = g.getImageData(px - 4, py - 4, 9, 9).data;
  let bright = 0, grey = 0;
  for (let i = 0; i < d.length; i += 4) {
    const [R, G, B] = [d[i], d[i + 1], d[i + 2]];
    if (R + G + B > 300 && Math.max(R, G, B) - Math.min(R, G, B) < 60) bright++;
    if (Math.max(R, G, B) - Math.min(R, G, B) < 12 && R > 70 && R < 180) grey++;
  }
  return {bright, grey, at};
})()"""


def chromium_binary() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip(
            "chromium not installed (Debian package `chromium`; scripts/system-deps.sh installs it)"
        )
    if not THREE.exists():
        pytest.skip("three.js not installed: run `npm ci` in server/dashboard (make setup)")
    return path


class Cdp:
    """Minimal Chrome DevTools Protocol client: one browser connection, one page session."""

    def __init__(self, ws: Any):
        self.ws = ws
        self.ids = itertools.count(1)
        self.pending: dict[int, asyncio.Future[Any]] = {}
        self.events: list[dict[str, Any]] = []
        self.session: str | None = None
        self.reader = asyncio.create_task(self._read())

    async def _read(self) -> None:
        async for raw in self.ws:
            msg = json.loads(raw)
            fut = self.pending.pop(msg.get("id", -1), None)
            if fut is not None and not fut.done():
                if "error" in msg:
                    fut.set_exception(RuntimeError(f"CDP error: {msg['error']}"))
                else:
                    fut.set_result(msg.get("result", {}))
            elif "method" in msg:
                self.events.append(msg)

    async def send(
        self, method: str, params: dict[str, Any] | None = None, *, browser: bool = False
    ) -> Any:
        i = next(self.ids)
        msg: dict[str, Any] = {"id": i, "method": method, "params": params or {}}
        if self.session and not browser:
            msg["sessionId"] = self.session
        fut = asyncio.get_running_loop().create_future()
        self.pending[i] = fut
        await self.ws.send(json.dumps(msg))
        return await asyncio.wait_for(fut, 20)

    async def eval(self, expression: str) -> Any:
        res = await self.send(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": True},
        )
        if "exceptionDetails" in res:
            raise AssertionError(f"page exception in {expression!r}: {res['exceptionDetails']}")
        return res["result"].get("value")

    async def wait_for(self, expression: str, timeout: float = 20.0) -> Any:
        deadline = time.monotonic() + timeout
        value = None
        while time.monotonic() < deadline:
            value = await self.eval(expression)
            if value:
                return value
            await asyncio.sleep(0.1)
        errors = [
            e for e in self.events if e["method"] in ("Runtime.exceptionThrown", "Log.entryAdded")
        ]
        raise AssertionError(
            f"timed out waiting for {expression!r} (last {value!r}); page events: {errors[-5:]}"
        )


@contextlib.asynccontextmanager
async def chromium(binary: str):
    with tempfile.TemporaryDirectory(
        prefix="qtm-live-chromium-", ignore_cleanup_errors=True
    ) as profile:
        proc = await asyncio.create_subprocess_exec(
            *[
                binary,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-dev-shm-usage",
                "--enable-unsafe-swiftshader",
                "--use-angle=swiftshader",
                f"--user-data-dir={profile}",
                "--remote-debugging-port=0",
                "--window-size=1024,768",
                "about:blank",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            port_file = Path(profile) / "DevToolsActivePort"
            deadline = time.monotonic() + 30
            while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
                if proc.returncode is not None or time.monotonic() > deadline:
                    pytest.fail(f"chromium did not start (exit code {proc.returncode})")
                await asyncio.sleep(0.1)
            port, path = port_file.read_text().split()[:2]
            async with connect(f"ws://127.0.0.1:{port}{path}", max_size=2**26) as ws:
                cdp = Cdp(ws)
                target = await cdp.send("Target.createTarget", {"url": "about:blank"})
                att = await cdp.send(
                    "Target.attachToTarget", {"targetId": target["targetId"], "flatten": True}
                )
                cdp.session = att["sessionId"]
                for domain in ("Page", "Runtime", "Log"):
                    await cdp.send(f"{domain}.enable")
                # A tablet-sized landscape screen.
                await cdp.send(
                    "Emulation.setDeviceMetricsOverride",
                    {"width": 1024, "height": 768, "deviceScaleFactor": 1, "mobile": False},
                )
                try:
                    yield cdp
                finally:
                    cdp.reader.cancel()
        finally:
            if proc.returncode is None:
                proc.terminate()
                try:
                    await asyncio.wait_for(proc.wait(), 10)
                except TimeoutError:
                    proc.kill()
                    await proc.wait()


def swimmer_frames(ms, rate: float = 100.0):
    """Endless synthetic labelled frames: the T-pose lying prone, swimming along +x at
    SPEED_MM_S, arms circling; MISSING never seen; N_UNLABELLED ghost points."""
    prone = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)  # body z (head) -> world x
    tpose = ms.tpose_array - ms.tpose_array.mean(axis=0)
    base = tpose @ prone.T + [0, 0, 1000]
    hands = [ms.index["LHAND"], ms.index["RHAND"]]
    keep = np.array([name != MISSING for name in ms.labels])
    for k in itertools.count():
        t = k / rate
        pos = base.copy()
        pos[:, 0] += SPEED_MM_S * t
        phase = 2 * np.pi * 0.8 * t
        pos[hands[0], 0] += 500 * np.sin(phase)
        pos[hands[1], 0] += 500 * np.sin(phase + np.pi)
        ghosts = pos[0] + np.array([[300.0, 200, -150], [-400, -250, 100]])
        labels = np.arange(ms.n_markers)[keep]
        yield Frame(
            number=k,
            timestamp_us=int(t * 1e6),
            positions=np.vstack([pos[keep], ghosts]),
            ids=np.arange(keep.sum() + N_UNLABELLED),
            labels=np.concatenate([labels, np.full(N_UNLABELLED, -1)]),
            confidences=np.concatenate([np.linspace(0.4, 1.0, keep.sum()), np.zeros(N_UNLABELLED)]),
            received_ns=time.perf_counter_ns(),
        )


async def feed(server: StreamServer, ms, stop: asyncio.Event) -> None:
    server.sink.on_session(SessionInfo(markerset=ms, rate=100.0, source="synthetic test swimmer"))
    t0 = time.monotonic()
    for k, frame in enumerate(swimmer_frames(ms)):
        if stop.is_set():
            return
        server.sink.on_frame(frame)
        if k % 100 == 0:
            server.sink.on_stats(Stats(input_fps=100.0, output_fps=100.0, source_state="streaming"))
        await asyncio.sleep(max(0.0, t0 + (k + 1) / 100 - time.monotonic()))


async def test_dashboard_draws_live_labelled_markers():
    binary = chromium_binary()
    ms = load_markerset()
    server = StreamServer("127.0.0.1", 0)
    await server.start()
    stop = asyncio.Event()
    feeder = asyncio.create_task(feed(server, ms, stop))
    try:
        async with chromium(binary) as page:
            await page.send("Page.navigate", {"url": server.url})
            await page.wait_for(
                "window.qtmLive && window.qtmLive.framesReceived > 100 && window.qtmLive.markersDrawn > 0"
            )
            assert await page.eval("window.qtmLive.webgl") is True
            assert await page.eval("window.qtmLive.error") is None

            # Markers, bones and unlabelled points drawn: exactly what the stream holds.
            n_seen = ms.n_markers - 1
            bones_seen = sum(1 for a, b in ms.bones if MISSING not in (a, b))
            assert await page.eval("window.qtmLive.markersDrawn") == n_seen
            assert await page.eval("window.qtmLive.bonesDrawn") == bones_seen
            assert await page.eval("window.qtmLive.unlabelledDrawn") == N_UNLABELLED
            assert await page.eval(f"window.qtmLive.screenPosition({MISSING!r})") is None

            # Label names and fps in the panel.
            text = await page.eval("document.body.innerText")
            for name in ms.labels:
                assert name in text, f"label {name} not shown"
            await page.wait_for("Number(document.getElementById('fps').textContent) > 50")
            assert (
                await page.eval("document.getElementById('qtm-state').textContent") == "streaming"
            )
            assert "synthetic test swimmer" in await page.eval(
                "document.getElementById('source').textContent"
            )

            # Coaching figures computed live from the labelled markers.
            speed = await page.wait_for(
                "window.qtmLive.coaching && window.qtmLive.coaching.pelvisSpeed_ms"
            )
            assert math.isclose(speed, SPEED_MM_S / 1000, abs_tol=0.1), speed
            heading = await page.eval("window.qtmLive.coaching.heading_deg")
            assert abs(heading) < 10, heading  # swimming along +x

            # Pause freezes the view while frames keep arriving; hover shows the label.
            await page.eval("document.getElementById('play').click()")
            rendered = await page.eval("window.qtmLive.framesRendered")
            received = await page.eval("window.qtmLive.framesReceived")
            await asyncio.sleep(0.5)
            assert await page.eval("window.qtmLive.framesRendered") == rendered
            assert await page.eval("window.qtmLive.framesReceived") > received + 20
            # What the counters claim is really on the canvas (pixels of the frozen view): bones
            # at the midpoints of their markers, and a grey unlabelled point.
            # Seen end-on a bone's midpoint hides behind its end markers: check several bones.
            bone_px = []
            for a, b in [
                ("LSHO", "RSHO"),
                ("LWAIST", "RWAIST"),
                ("LHIP", "LKNEE"),
                ("CHST", "STOM"),
            ]:
                where = f"mid(qtmLive.screenPosition('{a}'), qtmLive.screenPosition('{b}'))"
                bone_px.append(await page.eval(PIXELS_JS % where))
            assert any(px["bright"] > 0 for px in bone_px), bone_px
            ghost = await page.eval("qtmLive.shownFrame.unlabelled[0].slice(0, 3)")
            ghost_px = await page.eval(PIXELS_JS % f"qtmLive.project({ghost})")
            assert ghost_px["grey"] > 0, ghost_px

            pos = await page.eval("window.qtmLive.screenPosition('LHEAD')")
            await page.send(
                "Input.dispatchMouseEvent", {"type": "mouseMoved", "x": pos["x"], "y": pos["y"]}
            )
            tip = await page.wait_for(
                "!document.getElementById('tooltip').classList.contains('hidden') && "
                "document.getElementById('tooltip').textContent"
            )
            assert tip.startswith("LHEAD"), tip

            OUTPUT.mkdir(exist_ok=True)
            shot = await page.send("Page.captureScreenshot", {"format": "png"})
            (OUTPUT / "dashboard.png").write_bytes(base64.b64decode(shot["data"]))
            await page.eval("document.getElementById('play').click()")

            # A portrait tablet: the panel moves under a still-visible 3D view.
            await page.send(
                "Emulation.setDeviceMetricsOverride",
                {"width": 768, "height": 1024, "deviceScaleFactor": 1, "mobile": True},
            )
            layout = await page.wait_for(
                """(() => { const v = document.getElementById('view').getBoundingClientRect(),
                    p = document.getElementById('panel').getBoundingClientRect(),
                    c = document.querySelector('#view canvas').getBoundingClientRect();
                  return c.width > 700 && c.height > 300 && p.top >= v.bottom - 1 &&
                    {view: [v.width, v.height], panel_top: p.top, canvas: [c.width, c.height]}; })()"""
            )
            assert layout["panel_top"] > 0, layout
            shot = await page.send("Page.captureScreenshot", {"format": "png"})
            (OUTPUT / "dashboard-portrait.png").write_bytes(base64.b64decode(shot["data"]))
            await page.send(
                "Emulation.setDeviceMetricsOverride",
                {"width": 1024, "height": 768, "deviceScaleFactor": 1, "mobile": False},
            )

            # Stream lost: a clear message; then automatic reconnection to a new server.
            port = server.port
            stop.set()
            await feeder
            await server.close()
            banner = await page.wait_for(
                "!document.getElementById('banner').classList.contains('hidden') && "
                "document.getElementById('banner').textContent"
            )
            assert "Stream lost" in banner, banner
            assert await page.eval("window.qtmLive.connected") is False
            server = StreamServer("127.0.0.1", port)
            await server.start()
            stop = asyncio.Event()
            feeder = asyncio.create_task(feed(server, ms, stop))
            before = await page.eval("window.qtmLive.framesReceived")
            await page.wait_for(
                f"window.qtmLive.connected && window.qtmLive.framesReceived > {before + 50}", 30
            )
            await page.wait_for("document.getElementById('banner').classList.contains('hidden')")
            (OUTPUT / "dashboard-reconnected.png").write_bytes(
                base64.b64decode(
                    (await page.send("Page.captureScreenshot", {"format": "png"}))["data"]
                )
            )
            errors = [e for e in page.events if e["method"] == "Runtime.exceptionThrown"]
            assert not errors, errors
    finally:
        stop.set()
        with contextlib.suppress(Exception):
            await feeder
        await server.close()


async def test_dashboard_on_the_running_demo():
    """The README's first command: `qtm-live demo` (replay -> labeller -> this server)."""
    binary = chromium_binary()
    root = ROOT
    demo = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "qtm_live.cli",
        "demo",
        "--ws-port",
        "0",
        "--duration",
        "60",
        "--quiet",
        cwd=root,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        url = None
        deadline = time.monotonic() + 40
        lines = []
        while url is None and time.monotonic() < deadline:
            line = (await asyncio.wait_for(demo.stdout.readline(), 40)).decode()
            if not line:
                break
            lines.append(line)
            if line.startswith("dashboard: "):
                url = line.split(" ", 1)[1].strip()
        assert url, f"demo printed no dashboard URL: {''.join(lines)[-2000:]}"
        drain = asyncio.create_task(demo.stdout.read())  # keep the pipe from filling
        async with chromium(binary) as page:
            await page.send("Page.navigate", {"url": url})
            await page.wait_for(
                "window.qtmLive && window.qtmLive.framesReceived > 100 && "
                "window.qtmLive.markersDrawn + window.qtmLive.unlabelledDrawn > 0",
                30,
            )
            await page.wait_for("Number(document.getElementById('fps').textContent) > 20")
            # the labeller's skips beside the latency, from the stats messages
            # (after the runtime's first stats: the hub's own, before it, carry no figures)
            skipped = await page.wait_for(
                "window.qtmLive.stats && window.qtmLive.stats.stats_age_s !== null && "
                "/^\\d+ \\/s · \\d+ in all$/.test(document.getElementById('skipped').textContent)"
                " && document.getElementById('skipped').textContent"
            )
            stats = await page.eval("JSON.stringify(window.qtmLive.stats)")
            shed_now = json.loads(stats)["dropped_frames"].get("shed")
            # a stats message may come between
            assert shed_now is not None and 0 <= int(skipped.split()[-3]) <= shed_now, (
                skipped,
                stats[:600],
            )
            text = await page.eval("document.body.innerText")
            session = await page.eval("window.qtmLive.session")
            assert session["markers"] and all(name in text for name in session["markers"])
            OUTPUT.mkdir(exist_ok=True)
            shot = await page.send("Page.captureScreenshot", {"format": "png"})
            (OUTPUT / "dashboard-demo.png").write_bytes(base64.b64decode(shot["data"]))
        drain.cancel()
    finally:
        if demo.returncode is None:
            demo.terminate()
            try:
                await asyncio.wait_for(demo.wait(), 10)
            except TimeoutError:
                demo.kill()
                await demo.wait()
