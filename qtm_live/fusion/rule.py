"""The fusion rule: one label per track per frame from the LSTM's label and the geometry's votes.

Per usable point i of a frame (one track) and marker m, a score

    S[i, m] = c_i * [m == lstm_i]                      the LSTM's label, at its confidence c
            + geometry_weight * G[i, m]                the geometry's votes for m
            + hysteresis * [m == current_i]            the label the track was published with

    G[i, m] = (V[i, m] / sum_k V[i, k]) * min(1, v1_i / full_votes)   if v1_i >= min_votes, else 0

V[i] are the geometry's decayed votes for the track (one per frame it gave that label), v1 the
best label's votes: G is the share of the track's votes each label has, at full weight once the
best label has `full_votes` frames behind it. A Hungarian assignment over S gives each marker
to at most one point and may leave a point unlabelled; it keeps a pair when the LSTM gave that
label, or when its score is at least `min_score`. The pelvis stage's pinned points keep their
labels. In words:

- the LSTM and the geometry agree: that label;
- the LSTM is silent and the geometry's vote clear (G >= min_score): the geometry's label;
- they differ: the geometry's label when its G beats the LSTM's confidence plus the LSTM
  label's own share of the votes, with `hysteresis` added to whichever the track was published
  with; so a unanimous geometry vote overrules an unsure LSTM (c below 1 - hysteresis when the
  LSTM's label is the published one), never a sure one, and a split vote rarely anything;
- no geometry evidence at all (too few votes, none yet): exactly the LSTM's labels and
  confidences.

Hysteresis: a track's published label gets the bonus only while a labeller still gives it (it
holds a label, never invents one), so when the two labellers' strengths cross back and forth
by less than `hysteresis` the published label stays put.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field
from scipy.optimize import linear_sum_assignment

from qtm_live.stages.base import StageParams

UNLABELLED = -1
_PIN = 1e9
_EPS = 1e-6


class FuseParams(StageParams):
    """The fuse stage's parameters, which are the rule's (one source of names and defaults)."""

    lag_frames: int = Field(1, ge=1, le=8)  # geometry evidence of frame t - lag at frame t
    min_votes: float = Field(1.0, ge=0)  # votes the geometry's best label needs to count at all
    full_votes: float = Field(3.0, gt=0)  # votes at which a unanimous geometry label has strength 1
    geometry_weight: float = Field(1.0, ge=0)
    hysteresis: float = Field(0.2, ge=0)
    min_score: float = Field(0.3, ge=0)  # a label the LSTM did not give needs this score
    # a track unseen this long is forgotten (its published label no longer held)
    forget_after_frames: int = Field(300, ge=1)


def geometry_scores(votes: np.ndarray, p: FuseParams) -> np.ndarray:
    """G (n, M): each label's share of a track's votes, times min(1, v1 / full_votes) for the
    best label's votes v1; rows whose best label has fewer than `min_votes` are 0."""
    votes = np.asarray(votes, np.float64)
    n, m = votes.shape
    if n == 0 or m == 0:
        return np.zeros((n, m))
    v1 = votes.max(axis=1)
    counts = (v1 > 0) & (v1 >= p.min_votes)
    weight = np.where(
        counts, np.minimum(1.0, v1 / p.full_votes) / np.maximum(votes.sum(axis=1), _EPS), 0.0
    )
    return votes * weight[:, None]


def fuse_labels(
    lstm_labels: np.ndarray,
    lstm_conf: np.ndarray,
    votes: np.ndarray,
    current: np.ndarray,
    pinned: np.ndarray,
    p: FuseParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Fused labels (n,) int64 (-1 unlabelled) and confidences (n,) float32 for n points.

    lstm_labels, lstm_conf (n,): the LSTM's labels and confidences; votes (n, M): the
    geometry's votes per marker for each point's track (zeros: none); current (n,): the
    track's published label last frame (-1 none); pinned (n,): a label that must be kept.
    A label kept from the LSTM keeps its confidence; one taken from the geometry gets its G."""
    n, n_mk = votes.shape
    labels = np.full(n, UNLABELLED, np.int64)
    conf = np.zeros(n, np.float32)
    if n == 0:
        return labels, conf
    rows = np.arange(n)
    lstm_labels = np.asarray(lstm_labels, np.int64)
    lstm_conf = np.asarray(lstm_conf, np.float64)
    current = np.asarray(current, np.int64)
    pinned = np.asarray(pinned, np.int64)
    geo = geometry_scores(votes, p)
    s = p.geometry_weight * geo
    has_lstm = (lstm_labels >= 0) & (lstm_labels < n_mk)
    # an LSTM label of confidence 0 still scores: with no geometry evidence nothing changes
    s[rows[has_lstm], lstm_labels[has_lstm]] += np.maximum(lstm_conf[has_lstm], _EPS)
    held = (current >= 0) & (current < n_mk)
    held[held] = s[rows[held], current[held]] > 0
    s[rows[held], current[held]] += p.hysteresis
    pin = (pinned >= 0) & (pinned < n_mk)
    if pin.any():
        pl = pinned[pin]
        s[:, pl] = 0.0
        s[pin, :] = 0.0
        s[rows[pin], pl] = _PIN
    r, col = linear_sum_assignment(s, maximize=True)
    from_lstm = has_lstm[r] & (lstm_labels[r] == col)
    keep = (s[r, col] > 0) & (from_lstm | (s[r, col] >= p.min_score) | pin[r])
    r, col, from_lstm = r[keep], col[keep], from_lstm[keep]
    labels[r] = col
    conf[r] = np.where(from_lstm, lstm_conf[r], np.minimum(1.0, geo[r, col]))
    if pin.any():
        conf[pin] = np.maximum(conf[pin], 0.99)
    return labels, conf
