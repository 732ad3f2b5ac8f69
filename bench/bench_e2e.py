"""End-to-end latency measured from outside: replay process -> `qtm-live run` -> WebSocket client.

    .venv/bin/python bench/bench_e2e.py [--seconds 60] [--quick] [--scenario idle,busy,demo]
                                        [--max-lag-ms 50] [--json out.json]

Processes as in use: the replay (standing in for QTM, in its own process at the take's 100 Hz,
stamping each frame as it writes it), `qtm-live run --qtm 127.0.0.1:PORT` as a subprocess (the
labeller: source, pipeline, WebSocket server), and a WebSocket client (standing in for a
dashboard) stamping each labelled frame on receipt; all stamps CLOCK_MONOTONIC, so the
differences are the end-to-end lag. Scenarios:

- idle: nothing else of ours runs (other programs on the machine may: the load is printed);
- busy: one busy-loop process holds a core for the whole run;
- demo: `qtm-live demo` (its replay in a process of its own) with one busy-loop process
  beside it; the dashboard's latency figures from the stats messages and frame messages.

Printed per scenario: lag median/p99/max, the skip rate (frames sent but never published,
and the labeller's own count of skipped frames), the labeller's RSS at the start and the end
of the measured window (memory flat), and label changes of a trajectory that continues across
a skipped gap beside those across consecutive frames (no flips caused by skipping), all beside
the reference loops of qtm_live/machine.py. Floors (issue 18): idle median <= 3 ms and
p99 <= 8 ms; busy p99 <= 50 ms.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
PEERS = str(ROOT / "bench" / "e2e_peers.py")
WARM_UP_S = 2.0  # after the client connects: connections settle, caches warm
LEAD_IN_S = 8.0  # take length beyond the measured window (start-up, warm-up)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait_for(pred, timeout: float, what: str, procs=()):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        value = pred()
        if value:
            return value
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{what}: {p.args[:4]} exited with {p.returncode}")
        time.sleep(0.05)
    raise RuntimeError(f"{what}: not after {timeout:g} s")


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def _dashboard_port(log: Path) -> int | None:
    if not log.exists():
        return None
    for line in log.read_text().splitlines():
        if line.startswith("dashboard: "):
            return int(line.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
    return None


def _busy(n: int, seconds: float) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, PEERS, "busy", str(seconds)]) for _ in range(n)]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def _start_client(
    ws_port: int, got_file: Path, connected: Path, procs: list[subprocess.Popen]
) -> subprocess.Popen:
    """The dashboard client peer on the stream at `ws_port`, added to `procs` (stopped with
    them), returned once it has connected (it writes the time it did to `connected`)."""
    url = f"ws://127.0.0.1:{ws_port}/stream"
    client = subprocess.Popen([sys.executable, PEERS, "client", url, str(got_file), str(connected)])
    procs.append(client)
    _wait_for(lambda: connected.exists() and connected.read_text(), 60, "client", [client])
    return client


def _sample_rss(pid: int, until, samples: list[tuple[int, float]]) -> None:
    while not until():
        rss = _rss_mb(pid)
        if rss is not None:
            samples.append((time.perf_counter_ns(), rss))
        time.sleep(0.5)


def _label_changes(numbers: list[int], labels: dict[int, dict[str, int]]) -> dict[str, int]:
    """Trajectories labelled in two successive published frames: how many changed label,
    split by whether frames were skipped between the two."""
    out = {"gap_pairs": 0, "gap_changes": 0, "next_pairs": 0, "next_changes": 0}
    for prev, cur in itertools.pairwise(numbers):
        before = {i: lab for lab, i in labels[prev].items()}
        after = {i: lab for lab, i in labels[cur].items()}
        kind = "gap" if cur - prev > 1 else "next"
        for traj in before.keys() & after.keys():
            out[f"{kind}_pairs"] += 1
            out[f"{kind}_changes"] += before[traj] != after[traj]
    return out


def _stats_summary(stats: list[dict], t_from: int) -> dict:
    window = [s for s in stats if s["t_ns"] >= t_from and s["latency_ms"]]
    if not window:
        return {}
    return {
        "latency_median_ms": float(np.median([s["latency_ms"]["median_ms"] for s in window])),
        "latency_p99_max_ms": float(max(s["latency_ms"]["p99_ms"] for s in window)),
        "input_fps_median": float(np.median([s["input_fps"] for s in window])),
        "shed_in_window": window[-1]["dropped_frames"].get("shed", 0)
        - window[0]["dropped_frames"].get("shed", 0),
        "dropped_last": window[-1]["dropped_frames"],
    }


def run_scenario(
    name: str,
    seconds: float,
    max_lag_ms: str,
    busy: int,
    tmp: Path,
    config: str | None,
    after_publish: str = "thread",
) -> dict:
    from qtm_live.synth import generate_take

    d = tmp / name
    d.mkdir()
    take_s = seconds + LEAD_IN_S
    take = generate_take(["front_crawl", "treading_clap"], [take_s / 2, take_s / 2], seed=5)
    take.write(d / "take.c3d")
    portfile, sent_file, got_file, connected = d / "port", d / "sent.json", d / "got.json", d / "c"
    log = d / "labeller.log"
    busy_procs = _busy(busy, take_s + 120)
    procs: list[subprocess.Popen] = []
    try:
        replay = subprocess.Popen(
            [sys.executable, PEERS, "replay", str(d / "take.c3d"), str(portfile), str(sent_file)]
        )
        procs.append(replay)
        port = _wait_for(lambda: portfile.exists() and portfile.read_text(), 60, "replay port")
        cmd = [sys.executable, "-m", "qtm_live.cli", "run", "--qtm", f"127.0.0.1:{port}"]
        cmd += ["--ws-port", "0", "--max-lag-ms", max_lag_ms, "--exit-at-end"]
        cmd += ["--after-publish", after_publish]
        cmd += ["--duration", str(take_s + 120)] + (["--config", config] if config else [])
        with log.open("w") as out:
            labeller = subprocess.Popen(
                cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT, env=_env()
            )
        procs.append(labeller)
        ws_port = _wait_for(lambda: _dashboard_port(log), 120, "labeller start", [labeller])
        client = _start_client(ws_port, got_file, connected, procs)
        rss: list[tuple[int, float]] = []
        _sample_rss(labeller.pid, lambda: replay.poll() is not None, rss)
        labeller.wait(60)
        client.wait(30)
    finally:
        _stop(procs + busy_procs)
    t_conn = int(connected.read_text())
    t_from = t_conn + int(WARM_UP_S * 1e9)
    sent = {int(k): v for k, v in json.loads(sent_file.read_text()).items()}
    rec = json.loads(got_file.read_text())
    got = {int(k): v for k, v in rec["got"].items()}
    labels = {int(k): v for k, v in rec["labels"].items()}
    window = sorted(n for n, t in sent.items() if t >= t_from)
    window = window[: int(seconds * 100)]  # the measured seconds at 100 Hz
    t_to = sent[window[-1]] if window else t_from
    published = [n for n in window if n in got]
    lat = np.array([(got[n] - sent[n]) / 1e6 for n in published])
    in_window = [s for _, s in (x for x in rss if t_from <= x[0] <= t_to + int(1e9))]
    res = {
        "scenario": name,
        "busy_processes": busy,
        "seconds": seconds,
        "max_lag_ms": max_lag_ms,
        "frames_sent": len(window),
        "frames_published": len(published),
        "skip_rate": 1 - len(published) / len(window) if window else None,
        "median_ms": float(np.median(lat)) if lat.size else None,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "max_ms": float(lat.max()) if lat.size else None,
        "rss_start_mb": in_window[0] if in_window else None,
        "rss_end_mb": in_window[-1] if in_window else None,
        "rss_max_mb": max(in_window) if in_window else None,
        "labels": _label_changes(published, labels),
        "stats": _stats_summary(rec["stats"], t_from),
        "console_tail": log.read_text().splitlines()[-3:],
    }
    return res


def run_demo(seconds: float, busy: int, tmp: Path) -> dict:
    """`qtm-live demo` as `make demo` runs it, with `busy` busy-loop processes beside it."""
    d = tmp / "demo"
    d.mkdir()
    log, got_file, connected = d / "demo.log", d / "got.json", d / "c"
    busy_procs = _busy(busy, seconds + 120)
    procs: list[subprocess.Popen] = []
    try:
        with log.open("w") as out:
            demo = subprocess.Popen(
                [sys.executable, "-m", "qtm_live.cli", "demo", "--ws-port", "0"]
                + ["--duration", str(seconds + WARM_UP_S + 30)],
                stdout=out,
                stderr=subprocess.STDOUT,
                cwd=ROOT,
                env=_env(),
            )
        procs.append(demo)
        ws_port = _wait_for(lambda: _dashboard_port(log), 120, "demo start", [demo])
        client = _start_client(ws_port, got_file, connected, procs)
        rss: list[tuple[int, float]] = []
        t_end = time.monotonic() + WARM_UP_S + seconds
        _sample_rss(demo.pid, lambda: time.monotonic() > t_end, rss)
        demo.send_signal(2)  # Ctrl-C, as a user stops it
        demo.wait(30)
        client.wait(30)
    finally:
        _stop(procs + busy_procs)
    t_from = int(connected.read_text()) + int(WARM_UP_S * 1e9)
    rec = json.loads(got_file.read_text())
    got = {int(k): v for k, v in rec["got"].items()}
    frame_lat = [v for k, v in rec["frame_latency"].items() if got[int(k)] >= t_from]
    in_window = [s for t, s in rss if t >= t_from]
    return {
        "scenario": "demo",
        "busy_processes": busy,
        "seconds": seconds,
        "frames_published": sum(1 for t in got.values() if t >= t_from),
        "stats": _stats_summary(rec["stats"], t_from),
        "frame_latency_median_ms": float(np.median(frame_lat)) if frame_lat else None,
        "frame_latency_p99_ms": float(np.percentile(frame_lat, 99)) if frame_lat else None,
        "rss_start_mb": in_window[0] if in_window else None,
        "rss_end_mb": in_window[-1] if in_window else None,
        "stopped_cleanly": "stopped: interrupted" in log.read_text(),
        "replay_left_running": _replay_left(log),
        "console_tail": log.read_text().splitlines()[-3:],
    }


def _replay_left(log: Path) -> bool:
    """Whether the demo's replay process (its pid is on the demo's "replay: serving" line)
    still runs after the demo stopped: an orphan."""
    for line in log.read_text().splitlines():
        if line.startswith("replay: serving") and "(process " in line:
            pid = int(line.rsplit("(process ", 1)[1].rstrip(")"))
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except FileNotFoundError:
                return False
            return state != "Z"
    return False


def _print(res: dict, ref) -> None:
    name, busy = res["scenario"], res["busy_processes"]
    load = f"{busy} busy-loop process{'es' if busy != 1 else ''} beside it"
    st = res.get("stats") or {}
    if name == "demo":
        print(
            f"demo ({load}, {res['seconds']:g} s): dashboard latency (frame messages) median "
            f"{_ms(ref, res['frame_latency_median_ms'])}, p99 {_ms(ref, res['frame_latency_p99_ms'])}; "
            f"stats latency median {_ms(ref, st.get('latency_median_ms'))}, worst p99 "
            f"{_ms(ref, st.get('latency_p99_max_ms'))}; QTM input {st.get('input_fps_median', 0):.0f} fps; "
            f"{res['frames_published']} frames published, skipped {st.get('shed_in_window')}; "
            f"RSS {res['rss_start_mb']:.0f} -> {res['rss_end_mb']:.0f} MB; stopped cleanly "
            f"{res['stopped_cleanly']}, replay process left running {res['replay_left_running']}"
        )
        return
    lab = res["labels"]
    print(
        f"{name} ({load}, {res['seconds']:g} s at 100 Hz, max lag {res['max_lag_ms']} ms, "
        f"cross-check on a {res.get('after_publish', 'thread')}): end to end "
        f"median {_ms(ref, res['median_ms'])}, p99 {_ms(ref, res['p99_ms'])}, max "
        f"{_ms(ref, res['max_ms'])}; {res['frames_published']}/{res['frames_sent']} frames published, "
        f"skip rate {100 * res['skip_rate']:.1f} % (labeller counted {st.get('shed_in_window')} skipped); "
        f"RSS start {res['rss_start_mb']:.1f} MB, end {res['rss_end_mb']:.1f} MB, max {res['rss_max_mb']:.1f} MB"
    )
    print(
        f"  label changes of a continuing trajectory: across skipped gaps {lab['gap_changes']}/"
        f"{lab['gap_pairs']}, across consecutive frames {lab['next_changes']}/{lab['next_pairs']}; "
        f"labeller's own latency (stats) median {_ms(ref, st.get('latency_median_ms'))}, worst p99 "
        f"{_ms(ref, st.get('latency_p99_max_ms'))}"
    )


def _ms(ref, value: float | None) -> str:
    return "-" if value is None else ref.ms_rel(value)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measured seconds per scenario")
    ap.add_argument("--quick", action="store_true", help="10 s per scenario")
    ap.add_argument("--scenario", default="idle,busy,demo", help="comma-separated: idle,busy,demo")
    ap.add_argument("--config", help="pipeline config of the labeller")
    ap.add_argument("--max-lag-ms", default="50", help="the labeller's --max-lag-ms")
    ap.add_argument(
        "--after-publish", choices=["thread", "process"], default="thread",
        help="the labeller's --after-publish (where the geometry cross-check runs)",
    )  # fmt: skip
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    from qtm_live.machine import measure as reference_loops

    seconds = 10.0 if a.quick else a.seconds
    ref = reference_loops()  # before the runs: our own processes would load the machine
    print(ref.line())
    print(
        "uptime:",
        subprocess.run(["uptime"], check=False, capture_output=True, text=True).stdout.strip(),
    )
    tmp = Path(tempfile.mkdtemp(prefix="qtm-live-e2e-"))
    results = []
    for name in a.scenario.split(","):
        if name == "demo":
            res = run_demo(seconds, 1, tmp)
        else:
            busy = {"idle": 0, "busy": 1}[name]
            res = run_scenario(name, seconds, a.max_lag_ms, busy, tmp, a.config, a.after_publish)
            res["after_publish"] = a.after_publish
        res["uptime_after"] = subprocess.run(
            ["uptime"], check=False, capture_output=True, text=True
        ).stdout.strip()
        _print(res, ref)
        results.append(res)
    if a.json:
        Path(a.json).write_text(json.dumps({"reference": ref.as_dict(), "runs": results}, indent=2))
    return results


if __name__ == "__main__":
    main()
