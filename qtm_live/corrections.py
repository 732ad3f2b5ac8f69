"""Operator corrections: labels an operator gives, takes away or swaps from the dashboard.

    dashboard --(WebSocket /stream, server/app.py)--> CorrectionInbox --(runtime, before the
    next frame)--> CorrectionDesk.apply_pending --> OperatorPins <-- label_lstm, fuse

A `Correction` names the point the operator clicked by its trajectory id (the `id` of the
frame message) in the last frame published. The desk resolves it to the track the stitcher
gave that point (the stable id across the marker's later joins) and pins the label there:
`OperatorPins` (one per pipeline: `Pipeline.operator_pins`) is read by the stages that decide
a track's label (`label_lstm`, `fuse`), where an operator pin wins over the network, the
geometry and the pelvis stage's pins, and takes the label from any other track, until the
operator releases it. Pins are track identities of
one stream: every reset of those stages (a new take, a replay looping) clears them.

Pure: no asyncio, no sockets. The server queues into the inbox on the event loop's thread;
the runtime applies it at a frame boundary, so the stages never see a pin change mid-frame.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from qtm_live.frame import Flag, Frame
from qtm_live.markerset import MarkerSet
from qtm_live.session import Revision, SessionEvent
from qtm_live.stitching.feedback import StitchFeedback

log = logging.getLogger(__name__)

Action = Literal["assign", "remove", "swap", "release"]
# "from_now_on": live labels change from the next frame; "from_shown_frame": the same live,
# and the session's events say it holds from the frame the operator was looking at (a paused
# dashboard), for reprocessing the recording with hindsight.
Scope = Literal["from_now_on", "from_shown_frame"]
ACTIONS: tuple[str, ...] = ("assign", "remove", "swap", "release")
MAX_PINS = 256  # a session has tens of markers; older pins are dropped beyond this
INBOX_SIZE = 32
OPERATOR = "operator"


def track_keys(track_ids: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """The track key of each point, as label_lstm and the revisions use it: the stitcher's
    track id where it gave one, else -(trajectory id + 2)."""
    tid = np.asarray(track_ids, np.int64)
    return np.where(tid >= 0, tid, -(np.asarray(ids, np.int64) + 2))


@dataclass(frozen=True)
class Correction:
    """One operator request, validated for its form (server.schemas.CorrectionRequest)."""

    action: Action
    point_id: int  # trajectory id of the point clicked (frame message `id`)
    label: str | None = None  # assign: the label to give
    other_point_id: int | None = None  # swap: the second point
    scope: Scope = "from_now_on"
    shown_frame: int | None = None  # the frame number the operator was looking at
    by: str = ""  # who: the connection's address
    ref: str | None = None  # the client's own id for the request, echoed in the replies
    reply: Callable[[Outcome], None] | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Outcome:
    """What became of a correction: applied from `from_frame` with `revisions`, or refused."""

    correction: Correction
    applied: bool
    reason: str  # what was done, or why not
    from_frame: int | None = None
    revisions: tuple[Revision, ...] = ()
    event: SessionEvent | None = None


class CorrectionRefused(ValueError):
    """A correction that cannot be applied; the message says why, for the operator."""


class OperatorPins:
    """Track key -> label index the operator fixed (-1: the track must stay unlabelled).

    One per pipeline (`Pipeline.operator_pins`), which hands it to its stages
    (`Stage.use_operator_pins`); the desk changes it. Empty (the usual case) it costs the
    stages one truth test."""

    def __init__(self, max_pins: int = MAX_PINS):
        self.max_pins = max_pins
        self._pins: dict[int, int] = {}
        self._holder: dict[int, int] = {}  # label -> key pinned to it

    def __bool__(self) -> bool:
        return bool(self._pins)

    def __len__(self) -> int:
        return len(self._pins)

    def get(self, key: int) -> int | None:
        return self._pins.get(int(key))

    def items(self) -> list[tuple[int, int]]:
        return list(self._pins.items())

    def pin(self, key: int, label: int) -> None:
        """Pin `label` (-1: no label) to the track `key`; a label belongs to one track only."""
        key, label = int(key), int(label)
        self.release(key)
        if label >= 0:
            other = self._holder.pop(label, None)
            if other is not None:
                self._pins.pop(other, None)
            self._holder[label] = key
        self._pins[key] = label
        while len(self._pins) > self.max_pins:
            self.release(next(iter(self._pins)))

    def release(self, key: int) -> bool:
        label = self._pins.pop(int(key), None)
        if label is None:
            return False
        if label >= 0 and self._holder.get(label) == key:
            del self._holder[label]
        return True

    def clear(self) -> None:
        self._pins.clear()
        self._holder.clear()

    # -- what the stages call ------------------------------------------------------------
    def merge(self, keys: np.ndarray, pinned: np.ndarray) -> np.ndarray:
        """`pinned` (a stage's own pins per point, -1 none) with the operator's pins on top:
        an operator pin replaces the point's own pin, and a label the operator pinned to a
        track present here is pinned nowhere else."""
        present = self._present(keys)
        if not present:
            return pinned
        out = np.array(pinned, np.int64, copy=True)
        for _, m in present:  # a few pins: one comparison each beats np.isin's sorts
            if m >= 0:
                out[out == m] = -1
        for j, m in present:
            out[j] = m
        return out

    def enforce(
        self,
        keys: np.ndarray,
        labels: np.ndarray,
        confidences: np.ndarray,
        where: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Labels (and confidences) with every pin present imposed: the pinned track gets
        its label at confidence 1 (or none), and no other point keeps that label.
        `keys[j]` is the key of point `where[j]` (of point j when `where` is None)."""
        present = self._present(keys)
        if not present:
            return labels, confidences
        labels = np.array(labels, copy=True)
        conf = np.array(confidences, copy=True)
        for _, m in present:
            if m >= 0:
                freed = labels == m
                labels[freed] = -1
                conf[freed] = 0.0
        for j, m in present:
            i = j if where is None else int(where[j])
            labels[i] = m
            conf[i] = 1.0 if m >= 0 else 0.0
        return labels, conf

    def explains(self, key: int, old: int, new: int) -> bool:
        """Whether a label change of track `key` from `old` to `new` is the pins' doing (the
        operator's correction message already said so: no labeller revision for it)."""
        pinned = self._pins.get(int(key))
        if pinned is not None:
            return pinned == new
        return new < 0 and old >= 0 and self._holder.get(old, key) != key

    def _present(self, keys: np.ndarray) -> list[tuple[int, int]]:
        """(position in keys, pinned label) of the pinned tracks among `keys`."""
        pins = self._pins
        if not pins:
            return []
        return [(j, pins[k]) for j, k in enumerate(np.asarray(keys).tolist()) if k in pins]


class CorrectionInbox:
    """The bounded queue between the WebSocket server and the runtime (same event loop)."""

    def __init__(self, maxsize: int = INBOX_SIZE):
        self.maxsize = maxsize
        self._items: deque[Correction] = deque()

    def __len__(self) -> int:
        return len(self._items)

    def submit(self, correction: Correction) -> str | None:
        """Queue it; the reason it was not queued, or None."""
        if len(self._items) >= self.maxsize:
            return f"{self.maxsize} corrections already wait for the next frame; try again"
        self._items.append(correction)
        return None

    def take(self) -> list[Correction]:
        items = list(self._items)
        self._items.clear()
        return items


class CorrectionDesk:
    """Applies queued corrections to the pins, against the last frame published.

    The runtime calls `seen(out)` after each frame and `apply_pending(number)` before frame
    `number` enters the pipeline; each outcome goes to its correction's `reply`, and the
    applied ones come back for the runtime to publish (an event and revisions)."""

    def __init__(
        self,
        markerset: MarkerSet,
        pins: OperatorPins,
        inbox: CorrectionInbox,
        *,
        feedback: StitchFeedback | None = None,
    ):
        self.markerset = markerset
        self.pins = pins
        self.inbox = inbox
        # The stitcher's label memory: it keeps a track's last label when the labeller gives
        # none, so a label the operator took away is forgotten there too.
        self.feedback = feedback
        self.last_frame: Frame | None = None
        self.applied = 0
        self.refused = 0

    @property
    def pending(self) -> bool:
        return bool(len(self.inbox))

    def seen(self, frame: Frame) -> None:
        self.last_frame = frame

    def apply_pending(self, from_frame: int) -> list[Outcome]:
        outcomes = []
        for c in self.inbox.take():
            try:
                out = self.apply(c, from_frame)
            except CorrectionRefused as exc:
                out = Outcome(c, False, str(exc))
            except Exception as exc:  # one bad correction must not stop the rest
                log.exception("correction %r failed", c)
                out = Outcome(c, False, f"not applied: internal error ({type(exc).__name__})")
            if out.applied:
                self.applied += 1
            else:
                self.refused += 1
            if c.reply is not None:
                try:
                    c.reply(out)
                except Exception:  # a gone client must not stop the live loop
                    log.exception("correction reply failed")
            outcomes.append(out)
        return outcomes

    def apply(self, c: Correction, from_frame: int) -> Outcome:
        """Apply one correction from `from_frame` on (raises CorrectionRefused)."""
        last = self.last_frame
        if last is None:
            raise CorrectionRefused("no frame has been labelled yet: nothing to correct")
        names = self.markerset.labels
        a = self._resolve(last, c.point_id)
        changes: list[tuple[int, int, int, int, str]] = []  # point id, key, old, new, why
        if c.action == "assign":
            m = self._label_index(c.label)
            changes.append((c.point_id, a[0], a[1], m, "assign"))
            holder = np.flatnonzero(np.asarray(last.labels) == m).tolist()
            for i in holder:
                pid = int(last.ids[i])
                if pid != c.point_id:
                    key = int(track_keys(last.track_ids[i : i + 1], last.ids[i : i + 1])[0])
                    changes.append((pid, key, m, -1, "label freed"))
            self.pins.pin(a[0], m)
        elif c.action == "remove":
            changes.append((c.point_id, a[0], a[1], -1, "remove"))
            self.pins.pin(a[0], -1)
        elif c.action == "swap":
            if c.other_point_id is None:
                raise CorrectionRefused("swap needs other_point_id: the second point")
            if c.other_point_id == c.point_id:
                raise CorrectionRefused(f"swap needs two points; both are {c.point_id}")
            b = self._resolve(last, c.other_point_id)
            if a[1] < 0 and b[1] < 0:
                raise CorrectionRefused(
                    f"points {c.point_id} and {c.other_point_id} have no label to swap"
                )
            changes.append((c.point_id, a[0], a[1], b[1], "swap"))
            changes.append((c.other_point_id, b[0], b[1], a[1], "swap"))
            self.pins.pin(a[0], b[1])
            self.pins.pin(b[0], a[1])
        elif c.action == "release":
            held = self.pins.get(a[0])
            if held is None:
                raise CorrectionRefused(
                    f"point {c.point_id} (track {a[0]}) has no operator label to release"
                )
            self.pins.release(a[0])
            changes.append((c.point_id, a[0], held, held, "release: the labeller decides again"))
        else:  # the schema lets only ACTIONS through; a programming error otherwise
            raise CorrectionRefused(f"unknown action {c.action!r} (known: {', '.join(ACTIONS)})")

        if self.feedback is not None:
            for _, key, _, new, _ in changes:
                if key >= 0 and new != -1:
                    self.feedback.update(np.array([key]), np.array([new]))
                elif key >= 0:
                    self.feedback.forget([key])

        def name(m: int) -> str | None:
            return names[m] if m >= 0 else None

        revisions = tuple(
            Revision(
                track_id=key,
                from_frame=from_frame,
                old_label=name(old),
                new_label=name(new),
                reason=f"{OPERATOR}: {why}",
                source=OPERATOR,
            )
            for _, key, old, new, why in changes
        )
        applies_from = (
            c.shown_frame
            if c.scope == "from_shown_frame" and c.shown_frame is not None
            else from_frame
        )
        event = SessionEvent(
            "correction",
            frame=applies_from,
            data={
                "action": c.action,
                "scope": c.scope,
                "by": c.by,
                "ref": c.ref,
                "live_from_frame": from_frame,
                "shown_frame": c.shown_frame,
                "label": c.label,
                "tracks": [
                    {"point_id": pid, "track_id": key, "old_label": name(o), "new_label": name(n)}
                    for pid, key, o, n, _ in changes
                ],
            },
        )
        what = ", ".join(
            f"track {k} {name(o) or '-'} -> {name(n) or '-'}" for _, k, o, n, _ in changes
        )
        return Outcome(c, True, f"{c.action}: {what}", from_frame, revisions, event)

    def _resolve(self, last: Frame, point_id: int) -> tuple[int, int]:
        """(track key, current label) of the point with trajectory id `point_id`."""
        hits = np.flatnonzero(np.asarray(last.ids) == point_id)
        if not len(hits):
            raise CorrectionRefused(
                f"point id {point_id} is not in the last frame ({last.number}): "
                "select a marker that is seen now"
            )
        i = int(hits[0])
        flags = int(last.flags[i]) & ~int(Flag.NOT_A_MARKER)
        if flags:
            why = ", ".join(f.name.lower() for f in Flag if f and flags & f)
            raise CorrectionRefused(
                f"point id {point_id} is excluded by the cleaning stages ({why}): it is "
                "never labelled"
            )
        key = int(track_keys(last.track_ids[i : i + 1], last.ids[i : i + 1])[0])
        return key, int(last.labels[i])

    def _label_index(self, label: str | None) -> int:
        if label is None:
            raise CorrectionRefused("assign needs a label")
        m = self.markerset.index.get(label)
        if m is None:
            raise CorrectionRefused(
                f"unknown label {label!r}: marker set {self.markerset.name} has "
                f"{', '.join(self.markerset.labels)}"
            )
        return int(m)
