"""The LSTM that turns a track's per-frame features into label probabilities.

Architecture after auto-marker-label (LSTM then a fully connected head), made causal: the
head reads the LSTM output at every step (not a whole window), so a label is available from
the first frame of a track and sharpens as frames arrive. Batch norm is left out: it couples
the samples of a batch, which per-frame inference cannot honour.

`IncrementalLSTM` keeps (h, c) per track and steps all present tracks of a frame in one
batched call: O(tracks) per frame, no re-running of windows. The window of "up to 1 s" is
kept by two staggered states per track, each restarted every `window` frames half a window
apart; the output comes from the older one, so the network always sees between window/2 and
window frames of history, the lengths it was trained on. Measured (bench/bench_labeller.py):
stepping per frame costs about the same per frame as re-running a batch of windows every few
frames costs per frame amortised, with no added latency, so stepping was chosen.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class ModelConfig:
    """Shape of the network and of its input (stored in the checkpoint)."""

    n_inputs: int
    n_classes: int  # markers + 1 ("not a marker", the last class)
    hidden: int = 128
    layers: int = 1
    dropout: float = 0.17
    fc: int = 128
    k: int = 20  # nearest neighbours in the features
    five_input: bool = True
    window: int = 100  # frames of history the state spans (at the training rate)

    def as_dict(self) -> dict:
        return asdict(self)


class LabellerNet(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.lstm = nn.LSTM(
            cfg.n_inputs,
            cfg.hidden,
            num_layers=cfg.layers,
            dropout=cfg.dropout if cfg.layers > 1 else 0.0,
            batch_first=True,
        )
        self.drop = nn.Dropout(cfg.dropout)
        self.head = nn.Sequential(nn.Linear(cfg.hidden, cfg.fc), nn.ReLU(), nn.Linear(cfg.fc, cfg.n_classes))

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None):
        """x (B, T, F) -> logits (B, T, C) and the final (h, c)."""
        out, state = self.lstm(x, state)
        return self.head(self.drop(out)), state


class IncrementalLSTM:
    """Per-track LSTM states, stepped once per frame for all present tracks together."""

    def __init__(self, net: LabellerNet):
        self.net = net.eval()
        self.cfg = net.cfg
        self.window = max(2, int(self.cfg.window))
        self.reset()

    def reset(self) -> None:
        # key -> (h (layers, 2, hidden), c (same), age)
        self.h: dict[int, torch.Tensor] = {}
        self.c: dict[int, torch.Tensor] = {}
        self.age: dict[int, int] = {}

    def forget(self, keys) -> None:
        for k in keys:
            self.h.pop(k, None)
            self.c.pop(k, None)
            self.age.pop(k, None)

    @torch.no_grad()
    def step(self, keys: np.ndarray, feats: np.ndarray) -> np.ndarray:
        """Advance the state of every track in `keys` by one frame; (n, C) probabilities."""
        n = len(keys)
        cfg = self.cfg
        if n == 0:
            return np.zeros((0, cfg.n_classes), dtype=np.float32)
        zeros = torch.zeros(cfg.layers, 2, cfg.hidden)
        hs, cs, use_old = [], [], np.zeros(n, dtype=bool)
        half = self.window // 2
        for i, k in enumerate(keys.tolist()):
            a = self.age.get(k, 0)
            h = self.h.get(k)
            c = self.c.get(k)
            if h is None:
                h, c = zeros, zeros
            else:
                # restart each of the two staggered states every `window` frames
                if a % self.window == 0:
                    h = h.clone()
                    c = c.clone()
                    h[:, 0] = 0
                    c[:, 0] = 0
                if a >= half and (a - half) % self.window == 0:
                    h = h.clone()
                    c = c.clone()
                    h[:, 1] = 0
                    c[:, 1] = 0
            # state 0 age = a % window; state 1 age = (a - half) % window once a >= half
            age0 = a % self.window
            age1 = (a - half) % self.window if a >= half else -1
            use_old[i] = age1 > age0
            hs.append(h)
            cs.append(c)
        h0 = torch.stack(hs, dim=1).reshape(cfg.layers, 2 * n, cfg.hidden)
        c0 = torch.stack(cs, dim=1).reshape(cfg.layers, 2 * n, cfg.hidden)
        x = torch.from_numpy(np.repeat(np.asarray(feats, dtype=np.float32), 2, axis=0)).unsqueeze(1)
        out, (h1, c1) = self.net.lstm(x, (h0, c0))
        logits = self.net.head(out[:, 0])
        prob = torch.softmax(logits, dim=1).reshape(n, 2, -1)
        h1 = h1.reshape(cfg.layers, n, 2, cfg.hidden)
        c1 = c1.reshape(cfg.layers, n, 2, cfg.hidden)
        for i, k in enumerate(keys.tolist()):
            self.h[k] = h1[:, i]
            self.c[k] = c1[:, i]
            self.age[k] = self.age.get(k, 0) + 1
        sel = torch.from_numpy(use_old.astype(np.int64))
        return prob[torch.arange(n), sel].numpy()
