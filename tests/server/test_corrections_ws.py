"""Operator corrections over the WebSocket, on the loopback with real `websockets` clients:
refused without the server's token (none configured, a read-only connection, no token in
the handshake), malformed and unknown requests answered with a reason while the stream goes
on, and an accepted one applied by the runtime and seen by every client."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from qtm_live.frame import Frame
from qtm_live.markerset import load_markerset
from server.schemas import validate_message
from tests.server.support import corrections_live

pytestmark = pytest.mark.timeout(60)
MS = load_markerset()
TOKEN = "s3cret"


def frame(k: int) -> Frame:
    """Every marker labelled, trajectory id = 100 + label, plus one ghost (id 7)."""
    n = MS.n_markers
    return Frame(
        number=k,
        timestamp_us=k * 10_000,
        positions=np.random.default_rng(k).uniform(-1000, 1000, (n + 1, 3)),
        ids=np.concatenate([100 + np.arange(n), [7]]),
        labels=np.concatenate([np.arange(n), [-1]]),
        confidences=np.full(n + 1, 0.9),
        received_ns=time.perf_counter_ns(),
    )


def live(token: str | None):
    """A StreamServer with its corrections inbox, and a runtime labelling at 100 Hz."""
    return corrections_live(MS, (frame(k) for k in range(1, 100_000)), token, "test")


async def next_of(ws, type_: str, timeout: float = 5.0, **match: Any) -> dict:
    """The next message of type `type_` (with the given fields); others are skipped."""
    deadline = time.monotonic() + timeout
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), max(0.01, deadline - time.monotonic())))
        if msg["type"] == type_ and all(msg.get(k) == v for k, v in match.items()):
            validate_message(msg)
            return msg


def request(**kw: Any) -> str:
    return json.dumps({"type": "correction", **kw})


async def test_refused_when_the_server_has_no_token():
    async with live(None) as (server, desk):
        async with connect(server.ws_url) as ws:
            await next_of(ws, "frame")
            await ws.send(request(action="remove", point_id=100, ref="a"))
            err = await next_of(ws, "error", ref="a")
            assert err["about"] == "correction" and "--token" in err["message"]
        assert not desk.pins and desk.applied == 0


async def test_refused_without_the_token_accepted_with_it_and_seen_by_all():
    async with live(TOKEN) as (server, desk):
        with pytest.raises(InvalidStatus) as exc:  # no token: no stream, let alone writes
            async with connect(server.ws_url):
                pass
        assert exc.value.response.status_code == 401
        url = f"{server.ws_url}?token={TOKEN}"
        async with (
            connect(url) as operator,
            connect(url + "&readonly=1") as viewer,
        ):
            await next_of(operator, "frame")
            await next_of(viewer, "frame")
            # A read-only connection may not write, even with the token.
            await viewer.send(request(action="remove", point_id=100, ref="v"))
            assert "read-only" in (await next_of(viewer, "error", ref="v"))["message"]
            # Malformed or unknown requests: a reason each, the connection and stream go on.
            bad = {
                "{not json": "not JSON",
                "[1, 2]": "JSON object",
                json.dumps({"type": "frame"}): "unknown client message type 'frame'",
                request(action="fly", point_id=1): "action",
                request(action="remove", point_id="100"): "point_id",
                request(action="remove", point_id=100, colour="red"): "colour",
                request(action="remove", point_id=100, label="LKNEE"): "only with it",
                request(action="swap", point_id=100): "other_point_id",
                request(action="assign", point_id=100, label="NOSE"): "unknown label 'NOSE'",
            }
            for text, why in bad.items():
                await operator.send(text)
                err = await next_of(operator, "error")
                assert err["message"].startswith("correction refused: ") and why in err["message"]
            await operator.send(b"\x00binary")
            assert "binary" in (await next_of(operator, "error"))["message"]
            # Well formed, but the desk finds no such point in the last frame.
            await operator.send(request(action="remove", point_id=55, ref="x"))
            assert (
                "point id 55 is not in the last frame"
                in (await next_of(operator, "error", ref="x"))["message"]
            )
            assert not desk.pins
            # Accepted: the ghost (id 7) becomes LKNEE; the point that had LKNEE loses it.
            await operator.send(request(action="assign", point_id=7, label="LKNEE", ref="ok"))
            for ws in (operator, viewer):
                # the revisions, then the event (the order the runtime publishes them in)
                got = await next_of(ws, "correction", source="operator", new_label="LKNEE")
                assert got["track_id"] == -(7 + 2)
                freed = await next_of(ws, "correction", source="operator", old_label="LKNEE")
                assert freed["new_label"] is None
                assert freed["track_id"] == -(100 + MS.index["LKNEE"] + 2)
                ev = await next_of(ws, "event", kind="correction")
                assert ev["data"]["ref"] == "ok" and ev["data"]["action"] == "assign"
                assert ev["data"]["by"].startswith("127.0.0.1:")  # who: the operator's address
                assert got["from_frame"] == freed["from_frame"] == ev["frame"]
                await next_of(ws, "frame")  # still streaming
        assert desk.pins.get(-9) == MS.index["LKNEE"] and desk.applied == 1
