"""Operator corrections through the dashboard in headless Chromium (driven as in
tests/server/test_dashboard_browser.py): click a marker, assign it a label, swap two, see a refusal
with its reason, and see each applied correction come back; a page without the token is
read-only. A runtime (pass-through pipeline, the real CorrectionDesk) labels the frames."""

from __future__ import annotations

import base64

import pytest

from qtm_live.markerset import load_markerset
from tests.server.support import corrections_live
from tests.server.test_dashboard_browser import OUTPUT, chromium, chromium_binary, swimmer_frames

pytestmark = [pytest.mark.browser, pytest.mark.timeout(120)]
MS = load_markerset()
TOKEN = "t0ken"


def labelled_stream(token: str | None):
    return corrections_live(MS, swimmer_frames(MS), token, "synthetic test swimmer")


async def click(page, at: dict) -> None:
    for kind in ("mousePressed", "mouseReleased"):
        await page.send(
            "Input.dispatchMouseEvent",
            {"type": kind, "x": at["x"], "y": at["y"], "button": "left", "clickCount": 1},
        )


async def select_marker(page, label: str) -> dict:
    """Click the marker drawn for `label`; the panel's selection (its point id)."""
    at = await page.eval(f"window.qtmLive.screenPosition({label!r})")
    assert at, f"{label} not drawn"
    await click(page, at)
    return await page.wait_for(
        f"(s => s && s.label === {label!r} && s)(window.qtmLive.corrections.selected)", 5
    )


async def started(page, url: str) -> None:
    await page.send("Page.navigate", {"url": url})
    await page.wait_for(
        "window.qtmLive && window.qtmLive.framesReceived > 30 && window.qtmLive.markersDrawn > 0"
        " && window.qtmLive.corrections !== null"
    )
    # Pause: the frame on screen stays put while we click its markers.
    await page.eval("document.getElementById('play').click()")
    await page.wait_for("document.getElementById('play').textContent === 'Play'")


async def test_correct_labels_from_the_dashboard():
    binary = chromium_binary()
    async with labelled_stream(TOKEN) as (server, desk), chromium(binary) as page:
        await started(page, server.url)  # the server's URL carries the token
        knee = await select_marker(page, "LKNEE")
        # The selection is ringed in the view, on the marker.
        ring = await page.wait_for(
            "(() => { const e = document.querySelector('.corr-ring');"
            " if (!e || e.classList.contains('hidden')) return null;"
            " const r = e.getBoundingClientRect();"
            " return {x: r.left + r.width / 2, y: r.top + r.height / 2}; })()",
            5,
        )
        at = await page.eval("window.qtmLive.screenPosition('LKNEE')")
        assert abs(ring["x"] - at["x"]) < 3 and abs(ring["y"] - at["y"]) < 3, (ring, at)
        await page.eval(
            "(() => { const s = document.getElementById('corr-label'); s.value = 'RKNEE';"
            " s.dispatchEvent(new Event('change')); document.getElementById('corr-assign').click(); })()"
        )
        got = await page.wait_for(
            "window.qtmLive.corrections.applied.find(m => m.new_label === 'RKNEE')"
        )
        assert got["source"] == "operator" and got["track_id"] == -(knee["id"] + 2)
        assert "RKNEE" in await page.eval("document.getElementById('corr-status').textContent")
        assert desk.pins.get(-(knee["id"] + 2)) == MS.index["RKNEE"]
        sent = await page.eval("window.qtmLive.corrections.sent[0]")
        assert sent == {
            "type": "correction",
            "action": "assign",
            "point_id": knee["id"],
            "label": "RKNEE",
            "ref": "c1",
        }  # "from now on" ticked: the default scope

        # Swap: select one, "Swap with…", click the other.
        left = await select_marker(page, "LELBOW")
        await page.eval("document.getElementById('corr-swap').click()")
        at = await page.eval("window.qtmLive.screenPosition('RELBOW')")
        await click(page, at)
        await page.wait_for(
            "window.qtmLive.corrections.applied.filter(m => m.reason === 'operator: swap').length === 2"
        )
        right_id = (await page.eval("window.qtmLive.corrections.sent[1]"))["other_point_id"]
        assert desk.pins.get(-(left["id"] + 2)) == MS.index["RELBOW"]
        assert desk.pins.get(-(right_id + 2)) == MS.index["LELBOW"]

        # An unlabelled point, and a correction the desk refuses: the reason is shown.
        at = await page.eval(
            "window.qtmLive.project(window.qtmLive.shownFrame.unlabelled[0].slice(0, 3))"
        )
        await click(page, at)
        ghost = await page.wait_for(
            "(s => s && s.label === null && s)(window.qtmLive.corrections.selected)", 5
        )
        await page.eval("document.getElementById('corr-release').click()")
        err = await page.wait_for("window.qtmLive.corrections.refused[0]")
        assert err["about"] == "correction" and "no operator label to release" in err["message"]
        assert f"point {ghost['id']}" in err["message"]
        assert "no operator label" in await page.eval(
            "document.getElementById('corr-status').textContent"
        )
        OUTPUT.mkdir(exist_ok=True)
        shot = await page.send("Page.captureScreenshot", {"format": "png"})
        (OUTPUT / "dashboard-corrections.png").write_bytes(base64.b64decode(shot["data"]))
    assert desk.applied == 2 and desk.refused == 1


async def test_without_the_token_the_dashboard_is_read_only():
    binary = chromium_binary()
    async with labelled_stream(None) as (server, desk), chromium(binary) as page:
        await started(page, server.url)
        await select_marker(page, "LKNEE")
        disabled = await page.eval(
            "[...document.querySelectorAll('#correct button')].map(b => b.disabled)"
        )
        assert disabled and all(disabled)
        assert "Read-only" in await page.eval("document.getElementById('corr-status').textContent")
    assert desk.applied == 0
