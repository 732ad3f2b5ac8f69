"""Per-track accumulated evidence: log-probabilities summed over the track's life.

Each LSTM output adds w * log p to the track's running sum, with w the output's confidence
(its largest probability), so unsure frames count less. An optional slow decay (default: a
time constant of several seconds) lets a track whose stitching went wrong recover, which a
plain sum over a long life never would. Arrays are kept per track key in dicts of small
numpy vectors: the number of tracks present at once is tens, not thousands.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-6


class Evidence:
    def __init__(self, n_classes: int, decay: float = 0.998):
        self.n_classes = n_classes
        self.decay = float(decay)
        self.reset()

    def reset(self) -> None:
        self.sum: dict[int, np.ndarray] = {}
        self.weight: dict[int, float] = {}
        self.frames: dict[int, int] = {}

    def add(self, keys: np.ndarray, prob: np.ndarray) -> None:
        """Accumulate one frame's probabilities (n, C) for the tracks `keys`."""
        logp = np.log(np.clip(prob, _EPS, 1.0))
        conf = prob.max(axis=1)
        for i, k in enumerate(keys.tolist()):
            s = self.sum.get(k)
            if s is None:
                self.sum[k] = conf[i] * logp[i]
                self.weight[k] = float(conf[i])
                self.frames[k] = 1
            else:
                self.sum[k] = self.decay * s + conf[i] * logp[i]
                self.weight[k] = self.decay * self.weight[k] + float(conf[i])
                self.frames[k] += 1

    def mean_logp(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, C) confidence-weighted mean log-probability and (n,) evidence weight.
        A track with no evidence yet gets a flat row and weight 0."""
        n = len(keys)
        out = np.full((n, self.n_classes), np.log(1.0 / self.n_classes))
        w = np.zeros(n)
        for i, k in enumerate(keys.tolist()):
            s = self.sum.get(k)
            if s is not None and self.weight[k] > 0:
                out[i] = s / self.weight[k]
                w[i] = self.weight[k]
        return out, w

    def forget(self, keys) -> None:
        for k in keys:
            self.sum.pop(k, None)
            self.weight.pop(k, None)
            self.frames.pop(k, None)
