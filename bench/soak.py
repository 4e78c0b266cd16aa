#!/usr/bin/env python3
"""Soak test (issue #7 item 4): a long sitl flight streamed as fast as sitl can fly it over UDP
loopback into `python -m onboard run` (a separate process, unmodified), watched from outside.

Sampled every --sample-s wall seconds (runtime process, from /proc and its CSV output):

* resident memory (VmRSS) — goal: growth < 5 MB after the warm-up (--warmup-sim-s of flight);
* CPU time (user + system) of the runtime per row written, per window — the per-step cost; goal:
  the last quarter of the run no slower than the first quarter after warm-up (ratio, same run);
* lag: wall time since sitl sent the data of the newest row in the CSV (the end-to-end latency
  seen from outside, an upper bound at the sampling instant) — goal: not growing;
* rows written, valid rows, max |wind| and max variance so far (bounded outputs).

Afterwards (unless --no-replay) the flight's tlog is replayed in-process through the
Estimator to sample what the process boundary hides: the filter state's max |x| per simulated
minute (bounded) and the per-step wall time (in-process latency, first vs last quarter).

    python bench/soak.py [--duration 7200] [--out-dir out/soak] [--sample-s 5]

Writes OUT/soak_samples.csv, OUT/soak_replay.csv and OUT/soak.json; prints a summary.
"""

from __future__ import annotations

import argparse
import bisect
import csv
import json
import math
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sitl.demo import _free_udp_port, _wait_listening  # noqa: E402
from sitl.scenario import DEFAULT_EPOCH_UNIX_US, FlightConfig, fly  # noqa: E402

_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime, stime (fields 14, 15)


class CsvTail:
    """Reads the rows appended to the runtime's CSV since the last call."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.partial = b""
        self.rows = 0
        self.valid = 0
        self.last_time_s = math.nan
        self.max_abs_wind = 0.0
        self.max_var = 0.0
        self.reasons: dict[str, int] = {}

    def poll(self) -> None:
        try:
            with self.path.open("rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return
        self.offset += len(data)
        data = self.partial + data
        lines = data.split(b"\n")
        self.partial = lines.pop()
        for raw in lines:
            if not raw or raw.startswith(b"time_s"):
                continue
            p = raw.decode().split(",", 8)
            self.rows += 1
            self.last_time_s = float(p[0])
            if p[1] == "1":
                self.valid += 1
                w = max(abs(float(v)) for v in p[2:5])
                v = max(float(x) for x in p[5:8])
                self.max_abs_wind = max(self.max_abs_wind, w)
                self.max_var = max(self.max_var, v)
            else:
                key = p[8].rsplit(",", 3)[0].split(":")[0]  # (CSV v2: var_total_* after the reason)
                self.reasons[key] = self.reasons.get(key, 0) + 1


class SendClock:
    """(wall time, simulated time) of what sitl has sent, for the lag of a row's time."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.sim: list[float] = []
        self._next = 0.0

    def sink(self, frame: bytes, time_unix_us: int) -> None:
        t = (time_unix_us - DEFAULT_EPOCH_UNIX_US) * 1e-6
        if t >= self._next:  # one point per 10 ms simulated
            self.wall.append(time.monotonic())
            self.sim.append(t)
            self._next = t + 0.01

    def sent_at(self, sim_t: float) -> float | None:
        i = bisect.bisect_left(self.sim, sim_t)
        return self.wall[i] if i < len(self.sim) else None


def run_live(a: argparse.Namespace, out: Path) -> dict[str, Any]:
    port = _free_udp_port()
    csv_path, summ = out / "estimates.csv", out / "summary.json"
    tlog = out / "flight.tlog"
    cmd = [sys.executable, "-m", "onboard", "run", "--connect", f"udpin:127.0.0.1:{port}",
           "--out", str(csv_path), "--summary-json", str(summ)]  # fmt: skip
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stderr=subprocess.PIPE)
    _wait_listening(proc, port, 60.0)
    clock = SendClock()
    tail = CsvTail(csv_path)
    samples: list[dict[str, float]] = []
    stop = threading.Event()
    t0 = time.monotonic()

    def sample() -> None:
        tail.poll()
        now = time.monotonic()
        sent = clock.sent_at(tail.last_time_s) if math.isfinite(tail.last_time_s) else None
        samples.append({
            "wall_s": now - t0,
            "sim_sent_s": clock.sim[-1] if clock.sim else 0.0,
            "rss_kb": float(_rss_kb(proc.pid)),
            "cpu_s": _cpu_s(proc.pid),
            "rows": float(tail.rows),
            "valid": float(tail.valid),
            "last_row_s": tail.last_time_s,
            "lag_s": (now - sent) if sent is not None else math.nan,
            "max_abs_wind_mps": tail.max_abs_wind,
            "max_var_m2ps2": tail.max_var,
        })

    def sampler() -> None:
        while not stop.wait(a.sample_s):
            if proc.poll() is not None:
                return
            sample()

    th = threading.Thread(target=sampler, daemon=True)
    th.start()
    cfg = FlightConfig(scenario="passes", seed=a.seed, duration_s=a.duration, turbulence="moderate",
                       wind_ned_mps=(3.0, -2.0, 0.0), params="sampled", tlog_path=str(tlog),
                       truth_path=None)  # fmt: skip
    cfg = replace(cfg, udp_target=("127.0.0.1", port), realtime=False)
    halt = threading.Event()
    timer = threading.Timer(a.wall_limit_s, halt.set) if a.wall_limit_s > 0 else None
    if timer is not None:
        timer.daemon = True
        timer.start()
    flight = fly(cfg, extra_sinks=(clock.sink,), stop=halt)
    if timer is not None:
        timer.cancel()
    # Drain: until the CSV stops growing for 2 s (or 60 s).
    last, still = -1, time.monotonic()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        tail.poll()
        if tail.rows != last:
            last, still = tail.rows, time.monotonic()
        elif time.monotonic() - still > 2.0:
            break
        time.sleep(0.2)
    sample()
    stop.set()
    th.join(5)
    alive_at_end = proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    summary = json.loads(summ.read_text()) if summ.exists() else {}
    with (out / "soak_samples.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(samples[0]))
        w.writeheader()
        w.writerows(samples)
    return {"flight": {"duration_s": flight.duration_s, "wall_s": flight.wall_s, "speedup": flight.speedup,
                       "messages_sent": sum(flight.messages_sent.values())},
            "runtime_exit": proc.returncode, "alive_at_end": alive_at_end,
            "stderr_tail": err.decode(errors="replace").splitlines()[-12:],
            "summary": summary, "samples": samples, "tail_reasons": tail.reasons,
            "csv_rows": tail.rows, "tlog": str(tlog)}


def analyse_live(r: dict[str, Any], warmup_sim_s: float) -> dict[str, Any]:
    s = r["samples"]
    warm = [x for x in s if x["sim_sent_s"] >= warmup_sim_s] or s
    rss0 = warm[0]["rss_kb"]
    rss_max = max(x["rss_kb"] for x in warm)
    rss_end = warm[-1]["rss_kb"]
    n = len(warm)
    q = max(n // 4, 2)

    def cpu_per_row(part: list[dict[str, float]]) -> float:
        drows = part[-1]["rows"] - part[0]["rows"]
        return (part[-1]["cpu_s"] - part[0]["cpu_s"]) / drows if drows > 0 else math.nan

    first, last = warm[:q], warm[-q:]
    lags = [x["lag_s"] for x in warm if math.isfinite(x["lag_s"])]
    est = r["summary"].get("estimator", {})
    return {
        "rss_warm_kb": rss0, "rss_max_after_warmup_kb": rss_max, "rss_end_kb": rss_end,
        "rss_growth_mb": (rss_max - rss0) / 1024.0,
        "cpu_us_per_row_first_quarter": 1e6 * cpu_per_row(first),
        "cpu_us_per_row_last_quarter": 1e6 * cpu_per_row(last),
        "cpu_per_row_ratio_last_over_first": cpu_per_row(last) / cpu_per_row(first),
        "lag_median_first_quarter_s": _median([x["lag_s"] for x in first if math.isfinite(x["lag_s"])]),
        "lag_median_last_quarter_s": _median([x["lag_s"] for x in last if math.isfinite(x["lag_s"])]),
        "lag_max_s": max(lags) if lags else math.nan,
        "rows_written": r["summary"].get("rows_written"), "rows_valid": r["summary"].get("rows_valid"),
        "csv_rows": r["csv_rows"], "steps": est.get("steps"),
        "rows_equal_steps": r["summary"].get("rows_written") == est.get("steps") == r["csv_rows"],
        "max_abs_wind_mps": s[-1]["max_abs_wind_mps"], "max_var_m2ps2": s[-1]["max_var_m2ps2"],
        "intake_dropped_records": r["summary"].get("drops", {}).get("intake_records"),
        "decoder_lost": r["summary"].get("source", {}).get("decoder", {}).get("lost"),
        "decoder_frames_ok": r["summary"].get("source", {}).get("decoder", {}).get("frames_ok"),
    }


def _median(v: list[float]) -> float:
    if not v:
        return math.nan
    v = sorted(v)
    return v[len(v) // 2]


def replay_check(tlog: Path, out: Path) -> dict[str, Any]:
    """In-process: filter state bound per simulated minute and per-step wall time."""
    import numpy as np

    from onboard.cli import load_gain
    from onboard.estimator import Estimator
    from onboard.sources.tlog import read_tlog

    est = Estimator(load_gain(None))
    rows_per_min: list[dict[str, float]] = []
    minute = 0
    xmax = 0.0
    step_t = 0.0
    steps = 0
    for item in read_tlog(tlog):
        t0 = time.perf_counter()
        rows = est.feed(item)
        dt = time.perf_counter() - t0
        if not rows:
            continue
        step_t += dt
        steps += len(rows)
        xmax = max(xmax, float(np.max(np.abs(est.filter.state))))
        m = int(rows[-1].time_s // 60)
        if m > minute:
            rows_per_min.append({"minute": float(minute), "max_abs_state": xmax,
                                 "us_per_step": 1e6 * step_t / max(steps, 1), "steps": float(steps)})
            minute, xmax, step_t, steps = m, 0.0, 0.0, 0
    with (out / "soak_replay.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["minute", "max_abs_state", "us_per_step", "steps"])
        w.writeheader()
        w.writerows(rows_per_min)
    body = rows_per_min[1:] or rows_per_min
    q = max(len(body) // 4, 1)
    us = [r["us_per_step"] for r in body]
    return {
        "minutes": len(rows_per_min),
        "max_abs_state_overall": max(r["max_abs_state"] for r in body),
        "max_abs_state_first_quarter": max(r["max_abs_state"] for r in body[:q]),
        "max_abs_state_last_quarter": max(r["max_abs_state"] for r in body[-q:]),
        "us_per_step_first_quarter": _median(us[:q]),
        "us_per_step_last_quarter": _median(us[-q:]),
        "us_per_step_ratio_last_over_first": _median(us[-q:]) / _median(us[:q]),
        "estimator_steps": est.counters.steps, "valid_steps": est.counters.valid_steps,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=7200.0, help="simulated seconds (default 2 h)")
    p.add_argument("--out-dir", default=str(REPO / "out" / "soak"))
    p.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between samples")
    p.add_argument("--warmup-sim-s", type=float, default=600.0, help="warm-up, simulated seconds")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--wall-limit-s", type=float, default=0.0,
                   help="stop the flight after this many wall seconds (0: none); the report says "
                        "how much was flown")
    p.add_argument("--no-replay", action="store_true", help="skip the in-process state check")
    a = p.parse_args()
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    r = run_live(a, out)
    res: dict[str, Any] = {
        "date": started, "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpus, "
                                    f"Python {platform.python_version()}",
        "duration_sim_s_asked": a.duration, "wall_limit_s": a.wall_limit_s,
        "duration_sim_s_flown": r["flight"]["duration_s"], "flight": r["flight"],
        "runtime_exit": r["runtime_exit"],
        "runtime_alive_at_end": r["alive_at_end"], "live": analyse_live(r, a.warmup_sim_s),
        "invalid_reasons": r["summary"].get("invalid_reasons"), "stderr_tail": r["stderr_tail"],
    }
    if not a.no_replay:
        res["replay"] = replay_check(Path(r["tlog"]), out)
    (out / "soak.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "stderr_tail"}, indent=2, default=str))
    live = res["live"]
    ok = (live["rss_growth_mb"] < 5.0 and live["rows_equal_steps"] and r["alive_at_end"]
          and r["runtime_exit"] == 0)
    print(f"soak: RSS growth after warm-up {live['rss_growth_mb']:.2f} MB (goal < 5), "
          f"CPU/row ratio last/first quarter {live['cpu_per_row_ratio_last_over_first']:.2f}, "
          f"lag median {live['lag_median_first_quarter_s']:.3f} -> "
          f"{live['lag_median_last_quarter_s']:.3f} s, "
          f"rows {live['rows_written']} = steps {live['steps']}: {live['rows_equal_steps']}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
