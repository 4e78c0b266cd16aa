#!/usr/bin/env python3
"""Onboard runtime benchmarks (issue #5; results go to BENCHMARKS.md). Prints a markdown table.

1. filter step: ``WindFilter.step`` of the shipped gPC gain (150 states) against a bare numpy
   matvec of the same matrices (Phi x + Gamma_u du + Gamma_y dy, then Z_map x)   goal <= 3x
2. replay of a 10-minute sitl tlog (``python -m sitl fly --scenario passes --duration 600``)
   through the ``replay`` command's code, in-process (``onboard.cli.main``: tlog reader,
   decoder, estimator, asyncio pipeline, CSV sink) against pymavlink's own parser on the
   same bytes: ``MAVLink.parse_buffer`` (common dialect, robust parsing) fed the tlog's
   frames in 64 KiB chunks, the 8-byte timestamps stripped beforehand and untimed (fed the
   whole file, robust parsing takes timestamps for frames and misses some), counting the
   messages it returns (all the frames: checked)                               goal >= 0.7x;
   for reference also against ``mavutil.mavlink_connection(...).recv_match()`` until the end
   (pymavlink's file reader: the same parser plus its per-message bookkeeping, slower);
   and in multiples of real time (flight seconds per replay second)          goal >= 200x
3. live latency: a real ``python -m onboard run --connect udpin:...`` subprocess fed a
   PX4-like 50 Hz stream over UDP loopback; from sending the datagram that completes a step
   to the bench reading that step's CSV row from the runtime's stdout (an upper bound on
   datagram arrival -> row written: it adds the pipe and the bench's own wake-up)
                                                                              goal p99 <= 5 ms
4. footprint of ``python -m onboard``: peak RSS (VmHWM) of the replay of the 10-minute tlog
   and of the live run; import time (``-X importtime``, cumulative, of the modules the
   ``replay`` and ``run`` commands import); scipy / cvxpy must not be in sys.modules after
   a replay                                                            goals <= 100 MB, <= 0.6 s

Times are CPU time of the measuring process (``time.process_time``) unless marked wall: the
machine may be shared, and CPU time is what the runtime needs; each figure is the best of
``--reps`` runs, and ratios are taken between figures measured in the same run.

  python bench/bench_onboard.py [--minutes 10] [--tlog FILE] [--reps 2] [--skip-live]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import platform
import re
import resource
import select
import socket
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

HEAVY = ("scipy", "cvxpy", "offline_synth", "sitl")


def _cpu() -> float:
    return time.process_time()


# ------------------------------------------------------------------------ 1. filter step
def bench_step(n: int = 20000, reps: int = 3) -> dict[str, float]:
    from onboard.filter import WindFilter
    from onboard.gain_file import read_gain_file

    gain = read_gain_file(str(resources.files("onboard").joinpath("data/mtd_gpc.npz")))
    f = WindFilter(gain)
    rng = np.random.default_rng(0)
    du = rng.standard_normal((n, gain.n_u)) * 1e-3
    dy = rng.standard_normal((n, gain.n_y)) * 1e-3
    Phi, Gu, Gy, Z = gain.Phi, gain.Gamma_u, gain.Gamma_y, gain.Z_map
    t_step = t_bare = t_ned = float("inf")
    du_l, dy_l = du.tolist(), dy.tolist()
    for _ in range(reps):
        f.reset()
        t0 = _cpu()
        for k in range(n):
            f.step(du[k], dy[k])
        t_step = min(t_step, (_cpu() - t0) / n)
        f.reset()
        t0 = _cpu()
        for k in range(n):  # the runtime's live step: lists in, NED mean and covariance out
            f.step_ned(du_l[k], dy_l[k])
        t_ned = min(t_ned, (_cpu() - t0) / n)
        x = np.zeros(gain.n_states)
        t0 = _cpu()
        for k in range(n):
            x = Phi @ x + Gu @ du[k] + Gy @ dy[k]
            _ = Z @ x
        t_bare = min(t_bare, (_cpu() - t0) / n)
    return {"step_us": t_step * 1e6, "bare_us": t_bare * 1e6, "ratio": t_step / t_bare,
            "ned_us": t_ned * 1e6, "ratio_ned": t_ned / t_bare, "n_states": float(gain.n_states)}  # fmt: skip


def probe_s() -> float:
    """A fixed pure-Python loop (CPU s): how fast this machine runs Python right now (it varies
    on a shared VM; the real-time multiple moves with it, the ratios against pymavlink less)."""
    t0 = _cpu()
    s = 0
    for i in range(3_000_000):
        s += i * i % 7
    return _cpu() - t0


# ------------------------------------------------------------------------ 2. replay
def make_tlog(minutes: float, path: Path) -> None:
    subprocess.run([sys.executable, "-m", "sitl", "fly", "--scenario", "passes", "--duration",
                    str(60 * minutes), "--tlog", str(path), "--turbulence", "moderate"],
                   check=True, capture_output=True)  # fmt: skip


def tlog_frames(tlog: Path) -> tuple[bytes, int]:
    """The MAVLink frames of a tlog, concatenated without their 8-byte timestamps, and their
    number (MAVLink 2: 10 header + LEN + 2 CRC bytes, + 13 when signed; MAVLink 1: 6 + LEN + 2)."""
    data = tlog.read_bytes()
    out = bytearray()
    i = n = 0
    while i + 8 < len(data):
        f = i + 8
        if data[f] == 0xFD:
            size = 10 + data[f + 1] + 2 + (13 if data[f + 2] & 0x01 else 0)
        elif data[f] == 0xFE:
            size = 6 + data[f + 1] + 2
        else:
            raise SystemExit(f"bench: {tlog}: no MAVLink frame at byte {f}")
        out += data[f:f + size]
        i, n = f + size, n + 1
    return bytes(out), n


def _pymavlink_parse_buffer(frames: bytes, chunk: int = 65536) -> tuple[int, float, float]:
    """pymavlink's parser alone: ``MAVLink.parse_buffer`` over the frames; (messages, CPU s, wall s)."""
    from pymavlink.dialects.v20 import common as mavlink2

    w0, t0 = time.perf_counter(), _cpu()
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    n = bad = 0
    for k in range(0, len(frames), chunk):
        for m in mav.parse_buffer(frames[k:k + chunk]) or ():
            if m.get_type() == "BAD_DATA":
                bad += 1
            else:
                n += 1
    cpu, wall = _cpu() - t0, time.perf_counter() - w0
    if bad:
        raise SystemExit(f"bench: parse_buffer found {bad} bad frames in the tlog")
    return n, cpu, wall


def _pymavlink_parse(tlog: Path) -> tuple[int, float, float]:
    from pymavlink import mavutil

    w0, t0 = time.perf_counter(), _cpu()
    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    n = 0
    while m.recv_match() is not None:
        n += 1
    m.close()
    return n, _cpu() - t0, time.perf_counter() - w0


def _replay_in_process(tlog: Path, out: Path) -> tuple[float, float]:
    import onboard.cli

    w0, t0 = time.perf_counter(), _cpu()
    with contextlib.redirect_stderr(io.StringIO()):
        rc = onboard.cli.main(["replay", str(tlog), "--out", str(out)])
    cpu, wall = _cpu() - t0, time.perf_counter() - w0
    if rc != 0:
        raise SystemExit(f"bench: replay of {tlog} exited {rc}")
    return cpu, wall


def bench_replay(tlog: Path, reps: int) -> dict[str, float]:
    for mod in ("onboard.cli", "onboard.pipeline", "onboard.sources.tlog", "onboard.sinks.csv_sink"):
        importlib.import_module(mod)  # before timing (imports are item 4)

    frames, n_frames = tlog_frames(tlog)
    pm_cpu = pm_wall = pb_cpu = pb_wall = rp_cpu = rp_wall = float("inf")
    n = n_pb = 0
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(reps):  # interleaved, so all three see the same machine load
            n_pb, c, w = _pymavlink_parse_buffer(frames)
            pb_cpu, pb_wall = min(pb_cpu, c), min(pb_wall, w)
            n, c, w = _pymavlink_parse(tlog)
            pm_cpu, pm_wall = min(pm_cpu, c), min(pm_wall, w)
            c, w = _replay_in_process(tlog, Path(tmp) / "e.csv")
            rp_cpu, rp_wall = min(rp_cpu, c), min(rp_wall, w)
        times = np.loadtxt(Path(tmp) / "e.csv", delimiter=",", skiprows=1, usecols=0, ndmin=1)
        rows = times.size
        flight_s = float(times[-1] - times[0]) + 0.02  # rows are the 50 Hz filter steps
    if n_pb != n_frames:
        raise SystemExit(f"bench: parse_buffer returned {n_pb} messages of {n_frames} frames")
    return {"messages": float(n), "frames": float(n_frames), "parse_buffer_messages": float(n_pb),
            "rows": float(rows), "flight_s": flight_s,
            "pymavlink_cpu_s": pm_cpu, "pymavlink_wall_s": pm_wall,
            "parse_buffer_cpu_s": pb_cpu, "parse_buffer_wall_s": pb_wall,
            "replay_cpu_s": rp_cpu, "replay_wall_s": rp_wall,
            "ratio_cpu": pm_cpu / rp_cpu, "ratio_wall": pm_wall / rp_wall,
            "ratio_pb_cpu": pb_cpu / rp_cpu, "ratio_pb_wall": pb_wall / rp_wall,
            "x_real_time_cpu": flight_s / rp_cpu, "x_real_time_wall": flight_s / rp_wall}  # fmt: skip


def replay_footprint(tlog: Path) -> tuple[float, list[str]]:
    """Peak RSS (MB) of a replay process (`onboard.cli.main(["replay", ...])`, what
    `python -m onboard replay` runs) and the heavy modules in its sys.modules at the end."""
    code = ("import sys, io, contextlib, onboard.cli\n"
            "with contextlib.redirect_stderr(io.StringIO()):\n"
            f"    rc = onboard.cli.main(['replay', {str(tlog)!r}, '--out', {os.devnull!r}])\n"
            f"print(rc, ','.join(m for m in {HEAVY!r} if m in sys.modules) or '-')")  # fmt: skip
    p = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-c", code],
                       capture_output=True, text=True, check=True)  # fmt: skip
    rc, bad = p.stdout.split()
    if rc != "0":
        raise SystemExit(f"bench: replay exited {rc}")
    rss = float("nan")
    for line in p.stderr.splitlines():
        if "Maximum resident set size" in line:
            rss = float(line.split()[-1]) / 1024
    return rss, ([] if bad == "-" else bad.split(","))


# ------------------------------------------------------------------------ 3. live latency
def _vm_hwm_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def bench_live(seconds: float = 30.0) -> dict[str, float]:
    """Drive a real `onboard run` (shipped gPC gain) with a synthetic PX4-like stream."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mav

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "onboard", "run", "--connect",
                             f"udpin:127.0.0.1:{port}", "--out", "-", "--no-request-streams"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, bufsize=0)  # fmt: skip
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    pending = bytearray()

    def read_line(timeout_s: float) -> bytes | None:
        deadline = time.perf_counter() + timeout_s
        while b"\n" not in pending:
            left = deadline - time.perf_counter()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                return None
            chunk = os.read(fd, 65536)
            if not chunk:
                return None
            pending.extend(chunk)
        i = pending.index(b"\n")
        line = bytes(pending[: i + 1])
        del pending[: i + 1]
        return line

    header = read_line(60.0)  # written once the sinks are open
    if header is None or not header.startswith(b"time_s,"):
        proc.kill()
        raise SystemExit("bench: onboard run did not start")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(("127.0.0.1", port))
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)

    def send(msg: Any) -> None:
        with contextlib.suppress(ConnectionRefusedError):  # ICMP: the endpoint is not open yet
            tx.send(msg.pack(m))
        m.seq = (m.seq + 1) % 256

    send(mav.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3))  # fixed wing, PX4
    lat: list[float] = []
    n = int(seconds * 50)
    period_us = 20_000
    started = False  # the UDP endpoint opens after the sinks: send until rows come
    try:
        for k in range(1, 100 * n):
            if len(lat) >= n:
                break
            t_us = period_us * k
            # Straight and level at 20.3 m/s north. Position and actuators a little before
            # step k; the attitude sample at t_k is the one that completes step k.
            t_pre = t_us - 5_000
            send(mav.MAVLink_local_position_ned_message(t_pre // 1000, 20.3 * t_pre * 1e-6, 0.0, -76.0,
                                                        20.3, 0.0, 0.0))  # fmt: skip
            if k % 5 == 1:
                send(mav.MAVLink_servo_output_raw_message(t_pre, 0, 1500, 1500, 1500, 1567, 1567,
                                                          0, 0, 0))  # fmt: skip
            if k % 50 == 0:
                send(mav.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3))
            t_send = time.perf_counter()
            send(mav.MAVLink_attitude_message(t_us // 1000, 0.0, 0.006, 0.0, 0.0, 0.0, 0.0))
            line = read_line(0.5 if not started else 10.0)
            if line is None:
                if started:
                    raise SystemExit("bench: onboard run stopped writing rows")
                continue
            if not started:  # rows of earlier steps may still be coming: skip them
                started = True
                while read_line(0.2) is not None:
                    pass
                continue
            lat.append(time.perf_counter() - t_send)
            time.sleep(max(0.0, 0.02 - (time.perf_counter() - t_send)))
        hwm = _vm_hwm_mb(proc.pid)
    finally:
        proc.terminate()
        proc.wait(10)
        tx.close()
    a = np.array(lat[50:]) * 1e3  # the first second: start-up
    if a.size == 0:
        raise SystemExit("bench: no rows from onboard run")
    return {"samples": float(a.size), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()), "rss_mb": hwm}  # fmt: skip


# ------------------------------------------------------------------------ 4. footprint
# onboard.__main__ first: `python -m onboard` runs it (its BLAS thread settings come before numpy).
_IMPORT_CODE = ("import onboard.__main__, onboard.cli, onboard.pipeline, onboard.sources.tlog, "
                "onboard.sources.live, onboard.sinks.csv_sink")
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def bench_imports(reps: int = 3) -> dict[str, Any]:
    """Import time of what `replay`/`run` import: -X importtime (wall) and CPU time."""
    best = float("inf")
    # as a user starts it: no thread settings, and with the bytecode cache (an installed
    # package has its .pyc files; PYTHONDONTWRITEBYTECODE would recompile every edited module
    # at every start), which the first, untimed import brings up to date
    env = {k: v for k, v in os.environ.items() if k not in (*_THREAD_VARS, "PYTHONDONTWRITEBYTECODE")}
    subprocess.run([sys.executable, "-c", _IMPORT_CODE], check=True, env=env)
    for _ in range(reps):
        p = subprocess.run([sys.executable, "-X", "importtime", "-c", _IMPORT_CODE],
                           capture_output=True, text=True, check=True, env=env)  # fmt: skip
        total_us = 0
        roots = set(_IMPORT_CODE.removeprefix("import ").split(", "))
        for line in p.stderr.splitlines():
            mt = re.match(r"import time:\s+\d+\s+\|\s+(\d+)\s+\|\s(\S+)$", line)
            if mt and mt.group(2) in roots:  # top level: cumulative of each root import
                total_us += int(mt.group(1))
        best = min(best, total_us * 1e-6)
    cpu = float("inf")
    for _ in range(reps):  # CPU time of the imports: child CPU minus that of a bare interpreter
        c0 = _children_cpu()
        subprocess.run([sys.executable, "-c", "pass"], check=True, env=env)
        c1 = _children_cpu()
        subprocess.run([sys.executable, "-c", _IMPORT_CODE], check=True, env=env)
        cpu = min(cpu, (_children_cpu() - c1) - (c1 - c0))
    return {"import_wall_s": best, "import_cpu_s": cpu}


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


# ------------------------------------------------------------------------ report
def machine() -> str:
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError, subprocess.CalledProcessError):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{model}, {os.cpu_count()} cores, load average {load:.1f} at start"


def versions() -> str:
    import pymavlink

    pm = getattr(pymavlink, "__version__", None)
    if pm is None:
        from importlib.metadata import version

        pm = version("pymavlink")
    return f"python {platform.python_version()}, numpy {np.__version__}, pymavlink {pm}"


def _row(what: str, measured: str, goal: str, ok: bool | None) -> str:
    mark = "—" if ok is None else ("yes" if ok else "**no**")
    return f"| {what} | {measured} | {goal} | {mark} |"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the sitl flight")
    ap.add_argument("--tlog", type=Path, help="use this tlog instead of flying sitl")
    ap.add_argument("--reps", type=int, default=2, help="repetitions (best is kept)")
    ap.add_argument("--live-s", type=float, default=30.0, help="seconds of live stream")
    ap.add_argument("--skip-live", action="store_true")
    args = ap.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    head = [f"Onboard runtime benchmark, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
            "", f"Machine: {machine()}; {versions()}. CPU time unless marked wall; best of "
            f"{args.reps}. Python speed probe (bench_onboard.probe_s): {probe_s():.2f} s.", ""]  # fmt: skip
    print("\n".join(head), file=sys.stderr, flush=True)
    rows = ["| figure | measured | goal | met |", "|---|---|---|---|"]
    st = bench_step(reps=max(args.reps, 3))
    rows.append(_row(f"filter step ({st['n_states']:.0f} states) vs bare numpy matvec",
                     f"{st['step_us']:.1f} µs vs {st['bare_us']:.1f} µs = {st['ratio']:.2f}×",
                     "≤ 3×", st["ratio"] <= 3.0))  # fmt: skip
    rows.append(_row("the runtime's step (`WindFilter.step_ned`: lists in, NED mean and covariance out) "
                     "vs the same bare matvec", f"{st['ned_us']:.1f} µs = {st['ratio_ned']:.2f}×",
                     "≤ 3×", st["ratio_ned"] <= 3.0))  # fmt: skip
    print("\n".join(rows[-2:]), file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tlog = args.tlog
        if tlog is None:
            tlog = Path(tmp) / "flight.tlog"
            make_tlog(args.minutes, tlog)
        rp = bench_replay(tlog, args.reps)
        what = (f"{rp['flight_s']:.0f} s sitl tlog, {rp['frames']:.0f} frames, "
                f"{rp['rows']:.0f} rows")  # fmt: skip
        rows.append(_row(f"replay vs pymavlink's parser, `MAVLink.parse_buffer` of the same frames "
                         f"({what}; it returned {rp['parse_buffer_messages']:.0f} messages)",
                         f"{rp['replay_cpu_s']:.2f} s vs {rp['parse_buffer_cpu_s']:.2f} s = "
                         f"{rp['ratio_pb_cpu']:.2f}× (wall {rp['replay_wall_s']:.2f} s vs "
                         f"{rp['parse_buffer_wall_s']:.2f} s = {rp['ratio_pb_wall']:.2f}×)",
                         "≥ 0.7×", rp["ratio_pb_cpu"] >= 0.7))  # fmt: skip
        rows.append(_row(f"replay vs pymavlink's file reader, `mavutil` `recv_match()` to the end "
                         f"(same run; {rp['messages']:.0f} messages)",
                         f"{rp['replay_cpu_s']:.2f} s vs {rp['pymavlink_cpu_s']:.2f} s = "
                         f"{rp['ratio_cpu']:.2f}× (wall {rp['replay_wall_s']:.2f} s vs "
                         f"{rp['pymavlink_wall_s']:.2f} s = {rp['ratio_wall']:.2f}×)",
                         "—", None))  # fmt: skip
        rows.append(_row("replay, multiples of real time",
                         f"{rp['x_real_time_cpu']:.0f}× (wall {rp['x_real_time_wall']:.0f}×)",
                         "≥ 200×", rp["x_real_time_cpu"] >= 200))  # fmt: skip
        # 200x of a 50 Hz filter is 100 µs of replay per step, everything included.
        per_step_us = rp["replay_cpu_s"] / rp["rows"] * 1e6
        rows.append(_row("replay CPU per filter step, all included (decode, estimator, CSV; "
                         f"{rp['messages'] / rp['rows']:.1f} messages per step)", f"{per_step_us:.0f} µs",
                         "≤ 100 µs (= 200×)", per_step_us <= 100))  # fmt: skip
        print("\n".join(rows[-4:]), file=sys.stderr, flush=True)
        rss, bad = replay_footprint(tlog)
        rows.append(_row("peak RSS, `python -m onboard replay` of that tlog", f"{rss:.1f} MB",
                         "≤ 100 MB", rss <= 100))  # fmt: skip
    if not args.skip_live:
        lv = bench_live(args.live_s)
        rows.append(_row(f"live latency, datagram → CSV row, UDP loopback ({lv['samples']:.0f} steps)",
                         f"p50 {lv['p50_ms']:.2f} ms, p99 {lv['p99_ms']:.2f} ms, max {lv['max_ms']:.1f} ms "
                         "(wall)", "p99 ≤ 5 ms", lv["p99_ms"] <= 5.0))  # fmt: skip
        rows.append(_row("peak RSS, `python -m onboard run` (live, gPC gain)", f"{lv['rss_mb']:.1f} MB",
                         "≤ 100 MB", lv["rss_mb"] <= 100))  # fmt: skip
    im = bench_imports()
    rows.append(_row("import time of the replay + run modules (CPU: child process minus bare "
                     "python; wall: `-X importtime` cumulative)",
                     f"{im['import_cpu_s']:.3f} s (wall {im['import_wall_s']:.3f} s)", "≤ 0.6 s",
                     im["import_cpu_s"] <= 0.6))  # fmt: skip
    rows.append(_row("scipy / cvxpy / offline_synth / sitl imported by a replay",
                     ", ".join(bad) if bad else "none", "none", not bad))  # fmt: skip
    print("\n".join(head + rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
