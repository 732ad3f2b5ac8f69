"""Cost per frame of the published path, and `qtm-live label` throughput, beside a baseline.

    .venv/bin/python bench/bench_cost.py [--quick] [--baseline DIR] [--rounds 2] [--json out.json]

- published path: a frame from receipt to the WebSocket payload (every stage before
  publishing, then the frame message serialised as the WebSocket sink does), on a synthetic
  take with noise topped up to 30 points per frame beside the 21 markers
  (bench_stitch.noisy_stream). This thread's CPU time per frame, median and p99, and each
  stage's; the geometry cross-check and the stages' work after publishing (the coach's pass
  figures) are timed apart (off the published path).
- `qtm-live label` on a 60 s synthetic take (20 s with --quick), run as the command in its own
  process: frames/s of the labelling loop, and start-up (interpreter, imports, checkpoint,
  compiled-kernel caches) as the rest of the command's wall time.
- start-up parts, each in a fresh interpreter: `import torch`, `import qtm_live.kernels`
  (numba and its cached kernels; absent in trees without kernels).

`--baseline DIR` runs the same measurements on another checkout (e.g. a worktree of main)
in the same minutes, alternating with this one `--rounds` times, and prints both. Every
timing is printed beside the machine's reference loops (qtm_live/machine.py) timed in the
same process, and as multiples of them.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _root_from_argv(argv: list[str]) -> Path:
    if "--root" in argv:
        return Path(argv[argv.index("--root") + 1]).resolve()
    return HERE.parent


ROOT = _root_from_argv(sys.argv)
sys.path.insert(0, str(ROOT))
# the packages of the checkout measured, imported before bench_stitch (which puts its own
# checkout first on sys.path): their submodules then come from ROOT whatever sys.path says
import qtm_live
import server  # noqa: F401 - imported from ROOT first (see above)

assert Path(qtm_live.__file__).resolve().is_relative_to(ROOT), qtm_live.__file__
sys.path.insert(1, str(HERE))  # bench_stitch's noise stream (the same input for every root)

import numpy as np


def reference_cpu(repeats: int = 9) -> dict:
    """The reference loops of qtm_live/machine.py timed in this thread's CPU time (us), the
    unit of the published-path figures here: on a loaded machine the wall-clock loops count
    the time spent waiting for a core, CPU time does not."""
    from qtm_live import machine

    rng = np.random.default_rng(0)
    a = rng.normal(0, 500, (51, 3)).astype(np.float32)
    q = rng.normal(0, 500, (machine.NUMPY_ROUNDS, 3)).astype(np.float32)
    code = compile(machine.PYTHON_LOOP, "<reference>", "eval")
    py, nl = [], []
    for _ in range(repeats):
        c0 = time.thread_time_ns()
        for _ in range(200):
            eval(code)
        c1 = time.thread_time_ns()
        for _ in range(20):
            machine._numpy_loop(a, q)
        c2 = time.thread_time_ns()
        py.append((c1 - c0) / 200 / 1e3)
        nl.append((c2 - c1) / 20 / 1e3)
    return {"python_us": float(np.median(py)), "numpy_us": float(np.median(nl))}


def _rel_cpu(ref: dict, ms: float) -> str:
    us = 1000.0 * ms
    return f"{us / ref['python_us']:.0f} py, {us / ref['numpy_us']:.1f} np CPU"


def published_path(seconds: float) -> dict:
    from bench_stitch import noisy_stream

    from qtm_live.machine import measure
    from qtm_live.markerset import load_markerset
    from qtm_live.pipeline import Pipeline, load_pipeline_config
    from qtm_live.stages.base import StageContext
    from server.convert import FrameEncoder
    from server.hub import dumps

    frames, rate = noisy_stream(seconds)
    gc.collect()
    gc.freeze()  # the held input frames are not the stages' garbage
    ms = load_markerset()
    ctx = StageContext(markerset=ms, rate=rate)
    pipe = Pipeline.from_config(load_pipeline_config(), ctx)
    pipe.reset()
    # the stages' work after publishing (the coach's pass figures), run where the runtime's
    # after-publish thread would: timed with the geometry (trees without it run it inline)
    jobs: list = []
    if hasattr(pipe, "run_jobs_on"):
        pipe.run_jobs_on(lambda fn, *args: jobs.append((fn, args)))
    encoder = FrameEncoder(ms.labels)
    names = [s.name for s in pipe.stages]
    per = np.zeros((len(frames), len(names) + 1))
    total = np.zeros(len(frames))
    after = np.zeros(len(frames))
    tclock = time.thread_time_ns
    for i, f in enumerate(frames):
        c_start = tclock()
        for k, s in enumerate(pipe.stages):
            c0 = tclock()
            f = s.step(f)
            per[i, k] = tclock() - c0
        c0 = tclock()
        dumps(encoder.message(f))
        c1 = tclock()
        per[i, -1] = c1 - c0
        total[i] = c1 - c_start
        pipe.observe(f)  # the geometry cross-check: after publishing, its votes feed `fuse`
        while jobs:
            fn, args = jobs.pop(0)
            fn(*args)
        after[i] = tclock() - c1
    ref = measure()
    ref_cpu = reference_cpu()
    skip = min(200, len(frames) // 4)  # the first frames: the pelvis search, tracks starting
    per, total, after = per[skip:] / 1e6, total[skip:] / 1e6, after[skip:] / 1e6
    stages = {
        n: {"median_ms": float(np.median(per[:, k])), "p99_ms": float(np.percentile(per[:, k], 99))}
        for k, n in enumerate([*names, "encode (WebSocket message)"])
    }
    return {
        "reference": ref.as_dict(),
        "reference_cpu": ref_cpu,
        "frames": len(frames),
        "points_per_frame": float(np.mean([len(f) for f in frames])),
        "stages": stages,
        "total": {
            "median_ms": float(np.median(total)),
            "p99_ms": float(np.percentile(total, 99)),
            "max_ms": float(total.max()),
        },
        "after_publish": {
            "median_ms": float(np.median(after)),
            "p99_ms": float(np.percentile(after, 99)),
        },
    }


def _take(seconds: float, tmp: Path) -> Path:
    from qtm_live.synth import generate_take

    path = tmp / f"take{seconds:.0f}.c3d"
    if not path.exists():
        generate_take(["front_crawl"], seconds, seed=11).write(path)
    return path


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def label_throughput(seconds: float, tmp: Path) -> dict:
    """`qtm-live label` as a user runs it: its own process, wall time split into the loop
    (the command prints frames/s) and everything else (start-up and writing the CSV)."""
    take = _take(seconds, tmp)
    csv = tmp / f"labels_{os.getpid()}.csv"
    cmd = [sys.executable, "-m", "qtm_live.cli", "label", str(take), "--assignments", str(csv)]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    # the summary line ("take.c3d: N frames, ... frames/s -> out.csv"); pass lines may follow
    line = next(ln for ln in out.stdout.splitlines() if " frames/s -> " in ln)
    frames = int(line.split(": ", 1)[1].split(" frames")[0])
    fps = float(line.split(" frames/s")[0].rsplit(" ", 1)[1])
    return {
        "seconds_of_data": seconds,
        "frames": frames,
        "frames_per_s": fps,
        "loop_s": frames / fps,
        "command_wall_s": wall,
        "command_cpu_s": cpu,
        "startup_and_output_s": wall - frames / fps,
        "csv": str(csv),
    }


def startup_parts() -> dict:
    """CPU time of fresh interpreters beyond a bare one: importing torch, loading the
    kernels (numba and its cache), building and resetting label_lstm (torch, checkpoint)."""

    def run(code: str) -> float | None:
        """CPU seconds of a fresh interpreter running `code` (None if it fails)."""
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        r = subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, env=_env(), capture_output=True, check=False
        )
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        return cpu if r.returncode == 0 else None

    bare = run("pass")
    parts = {"python_s": bare}
    for name, code in (
        ("import_torch_s", "import torch"),
        ("import_kernels_s", "import qtm_live.kernels as k; k.warm_up()"),
        ("load_label_lstm_s", _LOAD_LSTM),
    ):
        t = run(code)
        parts[name] = None if t is None or bare is None else t - bare
    return parts


_LOAD_LSTM = (
    "from qtm_live.stages.base import StageContext, build_stage\n"
    "s = build_stage('label_lstm', {}, StageContext(rate=100.0)); s.reset()"
)


def measure_root(quick: bool, tmp: Path) -> dict:
    return {
        "root": str(ROOT),
        "qtm_live": qtm_live.__file__,
        "published_path": published_path(10.0 if quick else 30.0),
        "label": label_throughput(20.0 if quick else 60.0, tmp),
        "startup": startup_parts(),
    }


def print_result(title: str, res: dict) -> None:
    from qtm_live.machine import Reference

    pp = res["published_path"]
    ref = Reference(**pp["reference"])
    print(f"== {title} ({res['root']}; qtm_live from {res['qtm_live']})")
    print(f"  {ref.line()}")
    print(
        f"  published path, CPU per frame ({pp['frames']} frames, "
        f"{pp['points_per_frame']:.1f} points per frame):"
    )
    rc = pp["reference_cpu"]
    print(
        f"  reference loops in this thread's CPU time: python {rc['python_us']:.1f} us, "
        f"numpy {rc['numpy_us']:.0f} us (the unit of the multiples below)"
    )
    for name, s in pp["stages"].items():
        med = s["median_ms"]
        print(f"    {name:28s} median {med:.3f} ms = {_rel_cpu(rc, med)}  p99 {s['p99_ms']:.3f} ms")
    t = pp["total"]
    print(
        f"    {'TOTAL (receipt to send)':28s} median {t['median_ms']:.3f} ms = "
        f"{_rel_cpu(rc, t['median_ms'])}  p99 {t['p99_ms']:.3f} ms = {_rel_cpu(rc, t['p99_ms'])}"
        f"  max {t.get('max_ms', float('nan')):.3f} ms   (floors: 2.5 / 5 ms on the 2-core EPYC)"
    )
    a = pp["after_publish"]
    print(
        f"    {'after publish (geometry)':28s} median {a['median_ms']:.3f} ms = "
        f"{_rel_cpu(rc, a['median_ms'])}  p99 {a['p99_ms']:.3f} ms"
    )
    lb = res["label"]
    print(
        f"  qtm-live label, {lb['seconds_of_data']:.0f} s take ({lb['frames']} frames): "
        f"{lb['frames_per_s']:.0f} frames/s = {ref.ms_rel(1000.0 / lb['frames_per_s'], 3)} per frame "
        f"(loop {lb['loop_s']:.2f} s); start-up and output {lb['startup_and_output_s']:.2f} s "
        f"of {lb['command_wall_s']:.2f} s wall, {lb['command_cpu_s']:.2f} s CPU for the whole "
        "command (floor: 1,000 frames/s)"
    )
    st = res["startup"]
    parts = ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in st.items() if v is not None)
    print(f"  start-up, CPU of fresh interpreters: {parts}")


def _run_other(root: Path, quick: bool) -> dict:
    with tempfile.TemporaryDirectory() as td:
        js = Path(td) / "r.json"
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--root",
            str(root),
            "--json",
            str(js),
        ]
        if quick:
            cmd.append("--quick")
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        return json.loads(js.read_text())


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s published path, 20 s label take")
    ap.add_argument("--root", help="the checkout to measure (default: this one)")
    ap.add_argument("--baseline", help="another checkout, measured alternately with this one")
    ap.add_argument("--rounds", type=int, default=1, help="alternations with --baseline")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.gettempdir()) / "qtm-live-bench-cost"
    tmp.mkdir(exist_ok=True)
    out: dict = {"load_before": os.getloadavg()[0]}
    if a.baseline:
        runs = []
        for r in range(a.rounds):
            base = _run_other(Path(a.baseline).resolve(), a.quick)
            this = measure_root(a.quick, tmp)
            print_result(f"baseline, round {r + 1}", base)
            print_result(f"this checkout, round {r + 1}", this)
            runs.append({"baseline": base, "this": this})
        out["rounds"] = runs
        out.update(runs[-1]["this"])
        out["reference"] = runs[-1]["this"]["published_path"]["reference"]
    else:
        out.update(measure_root(a.quick, tmp))
        out["reference"] = out["published_path"]["reference"]
        if a.root is None or a.json is None:
            print_result("this checkout", out)
    out["load_after"] = os.getloadavg()[0]
    print(f"load average {out['load_before']:.2f} before, {out['load_after']:.2f} after")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
