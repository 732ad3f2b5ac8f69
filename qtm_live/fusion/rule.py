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

    Cost: this runs on the latency path every frame, on tens of points with a few candidate
    labels each, where each numpy call on a small array costs microseconds; so the scores are
    kept per point as {label: score} (the nonzero entries of S) in plain Python, and the
    Hungarian solver runs only when two points' best labels collide (when every point's best
    label is its own, taking each point's best is the optimal assignment). Same results as the
    dense S of the module docstring (`scores_matrix`, used by the tests)."""
    n, n_mk = votes.shape
    stands = lstm_stands(
        counted_best(votes, p), lstm_labels.tolist(), current.tolist(), pinned.tolist()
    )
    if stands:
        conf = np.array(lstm_conf, np.float32)
        pin = pinned >= 0
        conf[pin] = np.maximum(conf[pin], 0.99)
        return np.array(lstm_labels, np.int64), conf
    labels = np.full(n, UNLABELLED, np.int64)
    conf = np.zeros(n, np.float32)
    geo, cand = _candidates(lstm_labels, lstm_conf, votes, current, pinned, p)
    pick = [max(c.items(), key=_score) if c else None for c in cand]
    cols = [b[0] for b in pick if b is not None and b[1] > 0]
    if len(set(cols)) < len(cols):  # two points want one label: solve the assignment
        s = np.zeros((n, n_mk))
        for i, c in enumerate(cand):
            for m, v in c.items():
                s[i, m] = v
        rr, cc = linear_sum_assignment(s, maximize=True)
        pick = [None] * n
        for i, m in zip(rr.tolist(), cc.tolist()):
            pick[i] = (m, float(s[i, m]))
    lab = lstm_labels.tolist()
    cf = lstm_conf.tolist()
    pin = pinned.tolist()
    for i, b in enumerate(pick):
        if b is None:
            continue
        m, score = b
        from_lstm = lab[i] == m
        if score > 0 and (from_lstm or score >= p.min_score or 0 <= pin[i] < n_mk):
            labels[i] = m
            c = cf[i] if from_lstm else min(1.0, geo[i].get(m, 0.0))
            conf[i] = max(c, 0.99) if 0 <= pin[i] < n_mk else c
    return labels, conf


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


def _score(item: tuple[int, float]) -> float:
    return item[1]


def _candidates(lstm_labels, lstm_conf, votes, current, pinned, p: FuseParams):
    """Per point: G's nonzero entries {label: G} and S's nonzero entries {label: S}."""
    n, n_mk = votes.shape
    geo: list[dict[int, float]] = [{} for _ in range(n)]
    cand: list[dict[int, float]] = [{} for _ in range(n)]
    rr, cc = np.nonzero(votes)
    vv = votes[rr, cc].tolist()
    rr, cc = rr.tolist(), cc.tolist()
    total = [0.0] * n
    top = [0.0] * n
    for r, v in zip(rr, vv):
        total[r] += v
        top[r] = max(top[r], v)
    full, gw = p.full_votes, p.geometry_weight
    for r, c, v in zip(rr, cc, vv):
        t = top[r]
        if t > 0 and t >= p.min_votes:
            g = v * min(t, full) / (full * max(total[r], _EPS))
            geo[r][c] = g
            cand[r][c] = gw * g
    for i, (m, c, cu) in enumerate(zip(lstm_labels.tolist(), lstm_conf.tolist(), current.tolist())):
        d = cand[i]
        if 0 <= m < n_mk:
            # an LSTM label of confidence 0 still scores: with no geometry nothing changes
            d[m] = d.get(m, 0.0) + max(c, _EPS)
        if 0 <= cu < n_mk and d.get(cu, 0.0) > 0:
            d[cu] += p.hysteresis
    pins = {i: m for i, m in enumerate(pinned.tolist()) if 0 <= m < n_mk}
    if pins:
        taken = set(pins.values())
        for i in range(n):
            if i in pins:
                cand[i] = {pins[i]: _PIN}
            elif taken.intersection(cand[i]):
                cand[i] = {m: v for m, v in cand[i].items() if m not in taken}
    return geo, cand


def scores_matrix(lstm_labels, lstm_conf, votes, current, pinned, p: FuseParams) -> np.ndarray:
    """The dense S (n, M) of the module docstring, pins applied (for tests and inspection)."""
    s = np.zeros(votes.shape)
    for i, c in enumerate(_candidates(lstm_labels, lstm_conf, votes, current, pinned, p)[1]):
        for m, v in c.items():
            s[i, m] = v
    return s
