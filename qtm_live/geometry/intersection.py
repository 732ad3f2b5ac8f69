"""The thesis's intersection check (algorithm 2, line 7): the tracklets merged into one marker
must never overlap in time, since a physical marker appears once per frame. An overlap means a
ghost or a false detection met the geometry; the thesis stopped for a person to decide. Here the
candidate that fits the geometry better over the overlapping frames keeps them (when both fit
well, or nearly equally, the longer tracklet: ghosts are short-lived), and the overlap is recorded."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TIE_MARGIN = 0.05  # normalised cost: closer than this is a tie
CLOSE_FIT = 0.25  # both within a quarter of their tolerances: the fit cannot choose


@dataclass
class OverlapOutcome:
    frames: np.ndarray  # frame indices of the overlap
    winner: int
    loser: int
    drop_loser: bool  # the loser shares most of its life with the winner: drop it entirely
    detail: str


def resolve(frames: np.ndarray, new: int, old: int, cost_new: np.ndarray, cost_old: np.ndarray,
            len_new: int, len_old: int) -> OverlapOutcome:
    """Decide an overlap between tracklets `new` and `old` claimed for the same marker.
    cost_*: per-frame geometric cost over `frames` (NaN where not evaluable)."""
    cn = float(np.nanmean(cost_new)) if np.any(~np.isnan(cost_new)) else np.inf
    co = float(np.nanmean(cost_old)) if np.any(~np.isnan(cost_old)) else np.inf
    if abs(cn - co) <= TIE_MARGIN or max(cn, co) < CLOSE_FIT or not (np.isfinite(cn) or np.isfinite(co)):
        # Both fit (a ghost a centimetre off fits as well as the marker): ghosts are short-lived.
        new_wins = len_new > len_old
        why = f"both fit ({cn:.2f} vs {co:.2f}); kept the longer tracklet"
    else:
        new_wins = cn < co
        why = f"fit {cn:.2f} vs {co:.2f} (lower is better)"
    winner, loser = (new, old) if new_wins else (old, new)
    loser_len = len_old if new_wins else len_new
    drop = frames.size > 0.5 * loser_len
    return OverlapOutcome(frames, winner, loser, drop, why)
