"""The LSTM that turns a track's per-frame features into label probabilities.

Architecture after auto-marker-label (LSTM then a fully connected head), made causal: the
head reads the LSTM output at every step (not a whole window), so a label is available from
the first frame of a track and sharpens as frames arrive. Batch norm is left out: it couples
the samples of a batch, which per-frame inference cannot honour.

`IncrementalLSTM` keeps (h, c) per track and steps all present tracks of a frame in one
batched call: O(tracks) per frame, no re-running of windows. The window of "up to 1 s" is
kept by two staggered states per track, each restarted every `window` frames half a window
apart; the output comes from the older one, so the network always sees between window/2 and
window frames of history, the lengths it was trained on. The alternative, re-running every
track's last `window` frames as a batch every s frames, costs window / s LSTM steps per track
per frame (20 for a 100-frame window every 5 frames) against 2 here, and adds up to s frames
of latency; stepping was chosen (bench/bench_labeller.py prints the stage's cost per frame).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from qtm_live.labeller.slots import Slots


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


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Matrix product through torch: it honours torch.set_num_threads, whereas numpy's BLAS
    spawns a thread per core, which on a shared machine costs more than the product."""
    return torch.mm(torch.from_numpy(np.ascontiguousarray(a)), torch.from_numpy(b)).numpy()


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * z) + 1.0)


def _sigmoid_inplace(z: np.ndarray) -> None:
    """`_sigmoid` written into `z` itself: the same operations in the same order (so the
    same bits), without the three temporaries."""
    z *= 0.5
    np.tanh(z, out=z)
    z += 1.0
    z *= 0.5


class IncrementalLSTM:
    """Per-track LSTM states, stepped once per frame for all present tracks together.

    States live in arrays with one row per track (`Slots`): h and c of shape
    (2, layers, rows, hidden) for the two staggered states, and the track's age in steps.
    The step is plain numpy (one matrix product per layer, the same arithmetic as
    torch.nn.LSTM, gate order i, f, g, o): at tens of tracks, torch's per-call overhead
    costs more than the arithmetic.
    """

    def __init__(self, net: LabellerNet):
        self.net = net.eval()
        self.cfg = net.cfg
        self.window = max(2, int(self.cfg.window))
        sd = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in net.state_dict().items()}
        self._w = []
        for layer in range(self.cfg.layers):
            wi = np.ascontiguousarray(sd[f"lstm.weight_ih_l{layer}"].T)
            wh = np.ascontiguousarray(sd[f"lstm.weight_hh_l{layer}"].T)
            b = sd[f"lstm.bias_ih_l{layer}"] + sd[f"lstm.bias_hh_l{layer}"]
            self._w.append((wi, wh, b))
        self._head = (sd["head.0.weight"].T.copy(), sd["head.0.bias"], sd["head.2.weight"].T.copy(), sd["head.2.bias"])
        self.reset()

    def reset(self) -> None:
        self.slots = Slots()
        cfg = self.cfg
        cap = self.slots.capacity
        # (state, layer, row, hidden): each state's rows of one layer are one contiguous
        # 2-D array, so a frame's gather and scatter are plain row takes
        self.h = np.zeros((2, cfg.layers, cap, cfg.hidden), dtype=np.float32)
        self.c = np.zeros_like(self.h)
        self.age = np.zeros(cap, dtype=np.int64)

    def _fit(self) -> None:
        cap, n = self.slots.capacity, self.h.shape[2]
        if cap > n:
            pad = np.zeros((2, self.cfg.layers, cap - n, self.cfg.hidden), dtype=np.float32)
            self.h = np.concatenate([self.h, pad], axis=2)
            self.c = np.concatenate([self.c, pad], axis=2)
            self.age = np.concatenate([self.age, np.zeros(cap - n, dtype=np.int64)])

    def forget(self, keys) -> None:
        self.slots.release(keys)

    def step(self, keys: np.ndarray, feats: np.ndarray) -> np.ndarray:
        """Advance the state of every track in `keys` by one frame; (n, C) probabilities.

        Work is spent only where it counts: the first layer's input product x W_ih is made
        once per track (both staggered states read the same input), and a track's second
        state is stepped only from the age at which it starts (half a window): before that
        it is never read and is reset at that age anyway, and most tracks of a noisy stream
        (flickering noise points, ghosts) die younger than that.
        """
        n = len(keys)
        cfg = self.cfg
        hid = cfg.hidden
        if n == 0:
            return np.zeros((0, cfg.n_classes), dtype=np.float32)
        rows, new = self.slots.rows(keys)
        self._fit()
        self.age[rows[new]] = 0
        a = self.age[rows]
        half = self.window // 2
        live1 = np.flatnonzero(a >= half)  # tracks whose second state is stepped
        r1 = rows[live1]
        m = len(live1)
        # restart each of the two staggered states every `window` steps, half a window apart
        z0 = new | ((a % self.window) == 0)
        z1 = ((a[live1] - half) % self.window) == 0
        x = np.asarray(feats, dtype=np.float32)
        inp = None  # layer input per stepped state row: (n + m, F); None = `x` shared
        for layer, (wi, wh, b) in enumerate(self._w):
            hprev = np.empty((n + m, hid), dtype=np.float32)
            cprev = np.empty((n + m, hid), dtype=np.float32)
            h0, c0, h1, c1 = self.h[0, layer], self.c[0, layer], self.h[1, layer], self.c[1, layer]
            np.take(h0, rows, axis=0, out=hprev[:n])
            np.take(c0, rows, axis=0, out=cprev[:n])
            np.take(h1, r1, axis=0, out=hprev[n:])
            np.take(c1, r1, axis=0, out=cprev[n:])
            hprev[:n][z0] = 0.0
            cprev[:n][z0] = 0.0
            hprev[n:][z1] = 0.0
            cprev[n:][z1] = 0.0
            g = _mm(hprev, wh)
            if inp is None:
                xg = _mm(x, wi)
                xg += b
                g[:n] += xg
                g[n:] += xg[live1]
            else:
                g += _mm(inp, wi)
                g += b
            # gates in place (elementwise): i and f are adjacent columns, one sigmoid for both
            i_f = g[:, : 2 * hid]
            gg = g[:, 2 * hid : 3 * hid]
            o = g[:, 3 * hid :]
            _sigmoid_inplace(i_f)
            np.tanh(gg, out=gg)
            _sigmoid_inplace(o)
            cl = i_f[:, hid:] * cprev
            cl += i_f[:, :hid] * gg
            hl = np.tanh(cl)
            hl *= o
            h0[rows] = hl[:n]
            c0[rows] = cl[:n]
            h1[r1] = hl[n:]
            c1[r1] = cl[n:]
            inp = hl
        age0 = a % self.window
        age1 = (a[live1] - half) % self.window
        self.age[rows] = a + 1
        out = inp[:n].copy()
        old = age1 > age0[live1]  # the second state has the longer history: read it
        out[live1[old]] = inp[n:][old]
        w1, b1, w2, b2 = self._head
        logits = _mm(np.maximum(_mm(out, w1) + b1, 0.0), w2) + b2
        logits -= logits.max(axis=1, keepdims=True)
        e = np.exp(logits)
        return e / e.sum(axis=1, keepdims=True)
