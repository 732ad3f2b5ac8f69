"""The machine's speed, measured in the same run as a benchmark: two fixed reference loops.

Absolute timings from two machines (or from one machine in a slow spell) do not compare; a
timing divided by a reference loop timed alongside it does. Two loops, because per-frame code
is made of both kinds of work:

- python: `sum(range(1000))`, interpreter speed (the loop of `python3 -m timeit
  "sum(range(1000))"`, so the figure compares with that command's on any machine);
- numpy: 10 nearest-point queries on (51, 3) float32 arrays (subtract, square, sum over an
  axis, argmin): numpy's per-call overhead on tiny arrays, which is what the stages pay.

Each is the median of several timings. A benchmark prints `Reference.line()` once and each
timing with `Reference.ms_rel(ms)`: "2.22 ms = 79 py, 12 np" reads "as long as 79 runs of the
python loop, 12 of the numpy loop".
"""

from __future__ import annotations

import os
import platform
import statistics
import timeit
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

PYTHON_LOOP = "sum(range(1000))"
NUMPY_ROUNDS = 10


def _numpy_loop(a: np.ndarray, queries: np.ndarray) -> int:
    best = 0
    for q in queries:
        d = a - q
        best += int(np.argmin((d * d).sum(axis=1)))
    return best


@dataclass(frozen=True)
class Reference:
    """The two reference loops' medians (microseconds per loop) and the machine they ran on."""

    python_us: float
    numpy_us: float
    repeats: int
    cpu: str
    cores: int
    load_average: float | None

    def rel(self, ms: float) -> str:
        """`ms` as a multiple of each loop: '79 py, 12 np'."""
        us = 1000.0 * ms
        return f"{_multiple(us / self.python_us)} py, {_multiple(us / self.numpy_us)} np"

    def ms_rel(self, ms: float, digits: int = 2) -> str:
        """'2.22 ms = 79 py, 12 np'."""
        return f"{ms:.{digits}f} ms = {self.rel(ms)}"

    def line(self) -> str:
        load = "?" if self.load_average is None else f"{self.load_average:.1f}"
        return (
            f"reference loops: python {PYTHON_LOOP} {self.python_us:.1f} us (1 py), numpy "
            f"{NUMPY_ROUNDS} nearest-point queries on 51 points {self.numpy_us:.0f} us (1 np); "
            f"median of {self.repeats}; {self.cpu}, {self.cores} cores, load average {load}"
        )

    def as_dict(self) -> dict:
        return asdict(self)


def measure(repeats: int = 9) -> Reference:
    """Time both loops `repeats` times (about 0.1 s in all) and keep the medians."""
    py = timeit.Timer(PYTHON_LOOP)
    rng = np.random.default_rng(0)
    a = rng.normal(0, 500, (51, 3)).astype(np.float32)
    queries = rng.normal(0, 500, (NUMPY_ROUNDS, 3)).astype(np.float32)
    nploop = timeit.Timer(lambda: _numpy_loop(a, queries))
    py_n, np_n = 200, 20  # about 5 ms per timing each
    py.timeit(py_n // 10)  # warm up
    nploop.timeit(2)
    py_us = [1e6 * t / py_n for t in py.repeat(repeats, py_n)]
    np_us = [1e6 * t / np_n for t in nploop.repeat(repeats, np_n)]
    return Reference(
        python_us=statistics.median(py_us),
        numpy_us=statistics.median(np_us),
        repeats=repeats,
        cpu=cpu_model(),
        cores=os.cpu_count() or 1,
        load_average=_load(),
    )


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux) and its clock where stated."""
    info = Path("/proc/cpuinfo")
    if info.exists():
        model, mhz = None, None
        for line in info.read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "model name" and model is None:
                model = value.strip()
            elif key == "cpu MHz" and mhz is None:
                mhz = value.strip()
        if model:
            return f"{model} ({float(mhz):.0f} MHz)" if mhz and "Hz" not in model else model
    return platform.processor() or platform.machine() or "unknown CPU"


def machine() -> dict:
    """The machine, for a report: CPU model, cores, Python, platform, load average."""
    return {
        "cpu": cpu_model(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average": _load(),
    }


def _multiple(x: float) -> str:
    """Two significant digits at least: 0.18, 2.4, 79, 130."""
    return f"{x:.0f}" if x >= 10 else f"{x:.1f}" if x >= 1 else f"{x:.2f}"


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None
