"""Per-track accumulated evidence: log-probabilities summed over the track's life.

Each LSTM output adds w * log p to the track's running sum, with w the output's confidence
(its largest probability), so unsure frames count less. An optional slow decay (default: a
time constant of several seconds) lets a track whose stitching went wrong recover, which a
plain sum over a long life never would. State is kept in
numpy arrays with a row per track (`Slots`).
"""

from __future__ import annotations

import numpy as np

from qtm_live.labeller.slots import Slots

_EPS = 1e-6


class Evidence:
    def __init__(self, n_classes: int, decay: float = 0.998):
        self.n_classes = n_classes
        self.decay = float(decay)
        self.reset()

    def reset(self) -> None:
        self.slots = Slots()
        self.sum = np.zeros((self.slots.capacity, self.n_classes))
        self.weight = np.zeros(self.slots.capacity)

    def add(self, keys: np.ndarray, prob: np.ndarray) -> np.ndarray:
        """Accumulate one frame's probabilities (n, C) for the tracks `keys`; returns their
        rows (pass them to `mean_logp` for the same keys to skip a second lookup)."""
        rows, new = self.slots.rows(keys)
        if self.slots.capacity > len(self.weight):
            cap = self.slots.capacity
            self.sum = np.concatenate([self.sum, np.zeros((cap - len(self.weight), self.n_classes))])
            self.weight = np.concatenate([self.weight, np.zeros(cap - len(self.weight))])
        self.sum[rows[new]] = 0.0
        self.weight[rows[new]] = 0.0
        logp = np.log(np.clip(prob, _EPS, 1.0))
        conf = prob.max(axis=1)
        self.sum[rows] = self.decay * self.sum[rows] + conf[:, None] * logp
        self.weight[rows] = self.decay * self.weight[rows] + conf
        return rows

    def add_mean(self, keys: np.ndarray, prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`add` then `mean_logp` for the same keys in one pass: the sums just updated are
        divided while at hand, not gathered again (the same numbers as the two calls)."""
        rows, new = self.slots.rows(keys)
        if self.slots.capacity > len(self.weight):
            cap = self.slots.capacity
            self.sum = np.concatenate([self.sum, np.zeros((cap - len(self.weight), self.n_classes))])
            self.weight = np.concatenate([self.weight, np.zeros(cap - len(self.weight))])
        # log(clip(p, eps, 1)) as two in-place bounds (np.clip's wrapper costs more than both)
        logp = np.maximum(prob, _EPS)
        np.minimum(logp, 1.0, out=logp)
        np.log(logp, out=logp)
        conf = prob.max(axis=1)
        s = self.sum[rows]
        w = self.weight[rows]
        if new.any():
            s[new] = 0.0
            w[new] = 0.0
        s *= self.decay
        logp *= conf[:, None]
        s += logp
        w *= self.decay
        w += conf
        self.sum[rows] = s
        self.weight[rows] = w
        if len(set(rows.tolist())) < len(rows):
            # a key given twice: the row keeps the last write, which both must read back
            s, w = self.sum[rows], self.weight[rows]
        good = w > 0
        if good.all():
            s /= w[:, None]
            return s, w
        out = np.full((len(keys), self.n_classes), np.log(1.0 / self.n_classes))
        out[good] = s[good] / w[good, None]
        return out, np.where(good, w, 0.0)

    def mean_logp(self, keys: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(n, C) confidence-weighted mean log-probability and (n,) evidence weight.
        A track with no evidence yet gets a flat row and weight 0. `rows`: what `add`
        returned for these same keys, if it was just called with them."""
        if rows is None:
            rows = self.slots.lookup(keys)
        out = np.full((len(keys), self.n_classes), np.log(1.0 / self.n_classes))
        w = np.zeros(len(keys))
        ok = rows >= 0
        if ok.any():
            r = rows[ok]
            wr = self.weight[r]
            good = wr > 0
            sel = np.flatnonzero(ok)[good]
            out[sel] = self.sum[r[good]] / wr[good, None]
            w[sel] = wr[good]
        return out, w

    def forget(self, keys) -> None:
        self.slots.release(keys)
