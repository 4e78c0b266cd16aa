#!/usr/bin/env python3
"""Onboard runtime benchmarks (issue #5; results in BENCHMARKS.md). Each figure is a ratio against
a baseline measured in the same run.

1. filter step (WindFilter.step of the shipped gPC gain, 150 states) vs a bare numpy matvec of
   the same matrices (Phi x + Gamma_u du + Gamma_y dy, then Z_map x)      goal <= 3x
2. replay of a 10-minute sitl tlog (`python -m onboard replay`, in-process pipeline) vs
   pymavlink's bare parse of the same file                                goal >= 0.7x
   and in multiples of real time                                          goal >= 200x
3. live latency, datagram sent -> CSV row read from the runtime's stdout, over UDP loopback,
   at the 50 Hz step rate                                                 goal p99 <= 5 ms
4. resident memory (VmHWM) and import time of `python -m onboard`, which must not import scipy
   or cvxpy                                                              goals <= 100 MB, <= 0.6 s

  python bench/bench_onboard.py [--minutes 10] [--skip-live]
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np


def bench_step(n: int = 20000) -> dict[str, float]:
    from onboard.filter import WindFilter
    from onboard.gain_file import read_gain_file

    gain = read_gain_file(resources.files("onboard").joinpath("data/mtd_gpc.npz"))
    f = WindFilter(gain)
    rng = np.random.default_rng(0)
    du = rng.standard_normal((n, gain.n_u)) * 1e-3
    dy = rng.standard_normal((n, gain.n_y)) * 1e-3
    t0 = time.perf_counter()
    for k in range(n):
        f.step(du[k], dy[k])
    t_step = (time.perf_counter() - t0) / n
    Phi, Gu, Gy, Z = gain.Phi, gain.Gamma_u, gain.Gamma_y, gain.Z_map
    x = np.zeros(gain.n_states)
    t0 = time.perf_counter()
    for k in range(n):
        x = Phi @ x + Gu @ du[k] + Gy @ dy[k]
        _ = Z @ x
    t_bare = (time.perf_counter() - t0) / n
    return {"step_us": t_step * 1e6, "bare_matvec_us": t_bare * 1e6, "ratio": t_step / t_bare}


def make_tlog(minutes: float, path: Path) -> None:
    subprocess.run([sys.executable, "-m", "sitl", "fly", "--scenario", "passes", "--duration",
                    str(60 * minutes), "--tlog", str(path), "--turbulence", "moderate"],
                   check=True, capture_output=True)  # fmt: skip


def bench_replay(tlog: Path, minutes: float) -> dict[str, float]:
    from pymavlink import mavutil

    t0 = time.perf_counter()
    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    n = 0
    while m.recv_match() is not None:
        n += 1
    t_pymav = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "onboard", "replay", str(tlog), "--out",
                        str(Path(tmp) / "e.csv")], check=True, capture_output=True)  # fmt: skip
        t_replay_proc = time.perf_counter() - t0
    # the same, minus interpreter start-up and imports (measured separately)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import onboard.cli, onboard.pipeline"], check=True)
    t_start = time.perf_counter() - t0
    t_replay = t_replay_proc - t_start
    return {"messages": n, "pymavlink_parse_s": t_pymav, "replay_s": t_replay,
            "replay_process_s": t_replay_proc, "ratio_vs_pymavlink": t_pymav / t_replay,
            "x_real_time": 60 * minutes / t_replay}  # fmt: skip


def bench_live(seconds: float = 20.0) -> dict[str, float]:
    """Drive a real `onboard run` with a synthetic PX4-like stream; time datagram -> row."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mav

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    gain = str(resources.files("onboard").joinpath("data/mtd_nominal.npz"))
    proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--connect",
                             f"udpin:127.0.0.1:{port}", "--gain", gain, "--out", "-",
                             "--no-request-streams"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, bufsize=0)  # fmt: skip
    time.sleep(2.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(("127.0.0.1", port))

    class Buf:
        def __init__(self) -> None:
            self.b = b""

        def write(self, d: bytes) -> None:
            self.b += d

    buf = Buf()
    m = mav.MAVLink(buf, srcSystem=1, srcComponent=1)

    def send(msg) -> None:  # type: ignore[no-untyped-def]
        buf.b = b""
        m.send(msg)
        tx.send(buf.b)

    assert proc.stdout is not None
    proc.stdout.readline()  # header
    send(mav.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3))
    lat = []
    n = int(seconds * 50)
    for k in range(n):
        t_us = 20_000 * (k + 1)
        # position and actuators first, then the attitude sample that completes step k
        send(mav.MAVLink_local_position_ned_message(t_us // 1000, 20.3 * t_us * 1e-6, 0, -76, 20.3, 0, 0))
        if k % 5 == 0:
            send(mav.MAVLink_servo_output_raw_message(t_us, 0, 1500, 1500, 1500, 1567, 1567, 0, 0, 0))
        t_send = time.perf_counter()
        send(mav.MAVLink_attitude_message(t_us // 1000, 0.0, 0.006, 0.0, 0.0, 0.0, 0.0))
        line = proc.stdout.readline()
        if not line:
            break
        lat.append(time.perf_counter() - t_send)
        time.sleep(max(0.0, 0.02 - (time.perf_counter() - t_send)))
    proc.terminate()
    proc.wait(10)
    a = np.array(lat[50:]) * 1e3
    return {"samples": float(a.size), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}  # fmt: skip


def bench_footprint() -> dict[str, float]:
    code = ("import sys, time; t0=time.perf_counter(); import onboard.cli, onboard.pipeline; "
            "dt=time.perf_counter()-t0; bad=[m for m in ('scipy','cvxpy','offline_synth','sitl') "
            "if m in sys.modules]; print(dt, ','.join(bad) or '-')")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    dt, bad = out.stdout.split()
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    t_bare = time.perf_counter() - t0
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "onboard", "--help"], check=True, capture_output=True)
    t_help = time.perf_counter() - t0
    return {"import_s": float(dt), "python_startup_s": t_bare, "onboard_help_process_s": t_help,
            "heavy_modules": bad}  # type: ignore[dict-item]  # fmt: skip


def rss_of_replay(tlog: Path) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        p = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-m", "onboard", "replay",
                            str(tlog), "--out", str(Path(tmp) / "e.csv")],
                           capture_output=True, text=True)  # fmt: skip
    for line in p.stderr.splitlines():
        if "Maximum resident set size" in line:
            return float(line.split()[-1]) / 1024
    return float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--skip-live", action="store_true")
    args = ap.parse_args()
    print(f"# {time.strftime('%Y-%m-%d')} {platform.machine()} {os.cpu_count()} cpus, "
          f"python {platform.python_version()}")  # fmt: skip
    print("step", bench_step())
    with tempfile.TemporaryDirectory() as tmp:
        tlog = Path(tmp) / "flight.tlog"
        make_tlog(args.minutes, tlog)
        print("replay", bench_replay(tlog, args.minutes))
        print("replay peak RSS MB", round(rss_of_replay(tlog), 1))
    print("footprint", bench_footprint())
    if not args.skip_live:
        print("live", bench_live())
    return 0


if __name__ == "__main__":
    sys.exit(main())
