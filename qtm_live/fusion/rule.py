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
    # live, when the geometry has fallen further behind: votes up to this old are used, older
    # ones not (the LSTM's labels stand), so an overloaded worker does not steer the labels
    max_lag_frames: int = Field(10, ge=1)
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
    if votes.size == 0:
        return np.zeros(votes.shape)
    v1 = votes.max(axis=1)
    # min(1, v1 / full) / total, written as min(v1, full) / (full * total)
    weight = np.minimum(v1, p.full_votes) / (p.full_votes * np.maximum(votes.sum(axis=1), _EPS))
    weight[(v1 <= 0) | (v1 < p.min_votes)] = 0.0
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
    A label kept from the LSTM keeps its confidence; one taken from the geometry gets its G.

    Cost: this runs on the latency path every frame, on tens of points, where each numpy call
    on a small array costs microseconds: the frame where the LSTM's labels stand is told in
    plain Python (`lstm_stands`); otherwise G is one dense product, the few entries the LSTM,
    the hysteresis and the pins add are set one by one, and the Hungarian solver runs only
    when two points' best labels collide (when every point's best label is its own, taking
    each point's best is the optimal assignment)."""
    if lstm_stands(counted_best(votes, p), lstm_labels.tolist(), current.tolist(), pinned.tolist()):
        conf = np.array(lstm_conf, np.float32)
        pins = pinned >= 0
        conf[pins] = np.maximum(conf[pins], 0.99)
        return np.array(lstm_labels, np.int64), conf
    return assign_fused(lstm_labels, lstm_conf, votes, current, pinned, p)


def assign_fused(
    lstm_labels: np.ndarray,
    lstm_conf: np.ndarray,
    votes: np.ndarray,
    current: np.ndarray,
    pinned: np.ndarray,
    p: FuseParams,
) -> tuple[np.ndarray, np.ndarray]:
    """`fuse_labels` without its shortcut for the frame where the LSTM's labels stand (for a
    caller that has told that already, as the fuse stage does from the votes' summary)."""
    n, n_mk = votes.shape
    lab, cf, pin = lstm_labels.tolist(), lstm_conf.tolist(), pinned.tolist()
    geo = geometry_scores(votes, p)
    s = scores_matrix(lstm_labels, lstm_conf, votes, current, pinned, p, geo=geo)
    col = s.argmax(axis=1).tolist()
    best = s.max(axis=1).tolist()
    rows = [i for i in range(n) if best[i] > 0]
    cols = [col[i] for i in rows]
    if len(set(cols)) < len(cols):  # two points want one label: solve the assignment
        r, c = linear_sum_assignment(s, maximize=True)
        rows, cols = r.tolist(), c.tolist()
    labels = np.full(n, UNLABELLED, np.int64)
    conf = np.zeros(n, np.float32)
    for i, m in zip(rows, cols):
        score = float(s[i, m])
        own, pinned_i = lab[i] == m, 0 <= pin[i] < n_mk
        if score > 0 and (own or score >= p.min_score or pinned_i):
            labels[i] = m
            c = cf[i] if own else min(1.0, float(geo[i, m]))
            conf[i] = max(c, 0.99) if pinned_i else c
    return labels, conf


def scores_matrix(
    lstm_labels, lstm_conf, votes, current, pinned, p: FuseParams, *, geo: np.ndarray | None = None
) -> np.ndarray:
    """S (n, M) of the module docstring, pins applied: the geometry's G (dense, `geo` if
    given), then the LSTM's labels, the hysteresis and the pins, a few entries each."""
    n_mk = votes.shape[1]
    s = (geometry_scores(votes, p) if geo is None else geo) * p.geometry_weight
    for i, (m, c, cu) in enumerate(zip(lstm_labels.tolist(), lstm_conf.tolist(), current.tolist())):
        if 0 <= m < n_mk:
            # an LSTM label of confidence 0 still scores: with no geometry nothing changes
            s[i, m] += max(c, _EPS)
        if 0 <= cu < n_mk and s[i, cu] > 0:
            s[i, cu] += p.hysteresis
    pins = [(i, m) for i, m in enumerate(pinned.tolist()) if 0 <= m < n_mk]
    for i, m in pins:  # a pinned label belongs to its point only
        s[:, m] = 0.0
        s[i, :] = 0.0
    for i, m in pins:
        s[i, m] = _PIN
    return s


def counted_best(votes: np.ndarray, p: FuseParams) -> list[int]:
    """Per row of `votes`: the best-voted label where the vote counts (>= min_votes), else -1."""
    if votes.size == 0:
        return [UNLABELLED] * len(votes)
    v1 = votes.max(axis=1)
    return np.where((v1 > 0) & (v1 >= p.min_votes), votes.argmax(axis=1), UNLABELLED).tolist()


def lstm_stands(geometry_best: list, lstm: list, current: list, pinned: list) -> bool:
    """True when the rule gives the LSTM's labels unchanged (the common frame, checked in
    plain Python on lists of labels, -1 for none): wherever the geometry's vote counts
    (`geometry_best` >= 0) its best label is the LSTM's label, no track was published with
    another label than the LSTM's, and the pins are the LSTM's labels. Then every point's best
    score is at its LSTM label or it has none, so the assignment is the LSTM's (one label per
    marker, as the LSTM's own assignment gives)."""
    for g, m, c, q in zip(geometry_best, lstm, current, pinned):
        if (g >= 0 and g != m) or (c >= 0 and c != m) or (q >= 0 and q != m):
            return False
    return True
