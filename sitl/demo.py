"""`python -m sitl demo`: the end-to-end demo (README's main job).

1. starts the onboard runtime as a separate process, live on UDP loopback:
   `python -m onboard run --connect udpin:127.0.0.1:PORT --out ... --jsonl ... --rerun wind.rrd`;
2. flies the paper's `passes` scenario in sitl (nonlinear MTD, coefficients drawn from Table 5,
   Dryden turbulence) streaming PX4-like MAVLink to that port, paced at `--speed` x real time,
   writing the tlog and the truth;
3. stops the runtime (SIGTERM: rows flushed, summary written) and prints the wind error
   against the truth, the rows written and the message rates the runtime saw.
Everything lands in `--out-dir` (default out/demo).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from sitl.errors import SitlError
from sitl.flight import fly
from sitl.options import config_from_args
from sitl.score import read_estimates, read_truth, score


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_listening(proc: subprocess.Popen[bytes], port: int, timeout_s: float) -> None:
    """Wait until the runtime has bound its UDP port (or exited)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SitlError(f"the onboard runtime exited early with status {proc.returncode}")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return  # taken: the runtime holds it
        time.sleep(0.05)
    raise SitlError("the onboard runtime did not start listening in time")


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo for the parsed `demo` options (see the module docstring); returns 0."""
    out = Path(args.out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SitlError(f"cannot create {out}: {exc.strerror}") from None
    if args.params is None:  # the demo's default: a Table 5 draw of the MTD, a JSBSim model as it is
        args.params = "nominal" if args.engine == "jsbsim" else "sampled"
    args.tlog = args.tlog or str(out / "flight.tlog")
    args.truth = args.truth or str(out / "truth.csv")
    port = _free_udp_port()
    cfg = replace(config_from_args(args), udp_target=("127.0.0.1", port), realtime=True,
                  speed=args.speed)  # fmt: skip
    est_csv, est_jsonl = out / "estimates.csv", out / "estimates.jsonl"
    rrd, summary_json = out / "wind.rrd", out / "summary.json"
    cmd = [
        sys.executable, "-m", "onboard", "run", "--connect", f"udpin:127.0.0.1:{port}",
        "--out", str(est_csv), "--jsonl", str(est_jsonl), "--rerun", str(rrd),
        "--summary-json", str(summary_json),
    ]  # fmt: skip
    if args.gain:
        cmd += ["--gain", args.gain]
    print(f"demo: starting the onboard runtime: {' '.join(cmd[1:])}", flush=True)
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE)
    try:
        _wait_listening(proc, port, 30.0)
        print(
            f"demo: flying {cfg.scenario} for {cfg.duration_s:.0f} s at {cfg.speed:g}x real time, "
            f"params {cfg.params} (seed {cfg.seed}), turbulence {cfg.turbulence}, "
            f"wind {','.join(f'{v:g}' for v in cfg.wind_ned_mps)} m/s NED",
            flush=True,
        )
        s = fly(cfg)
        time.sleep(1.0)  # let the runtime drain its socket
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
    if proc.returncode != 0:
        sys.stderr.write(err.decode(errors="replace"))
        raise SitlError(f"the onboard runtime exited with status {proc.returncode}")
    summary = json.loads(summary_json.read_text()) if summary_json.exists() else {}
    first = summary.get("estimator", {}).get("first_sample_boot_s") or 0.0
    sc = score(read_estimates(est_csv), read_truth(cfg.truth_path or args.truth), float(first))
    rates = summary.get("rates_hz", {})
    print(f"demo: sitl ran at {s.speedup:.1f}x real time, theta draws {s.draws}, "
          f"cross-track on straights rms {s.rms_cross_track_straight_m:.2f} m")  # fmt: skip
    print(f"demo: {sc.line()}")
    print(
        "demo: mean 1-sigma of the valid rows (N, E, D): total "
        + ", ".join(f"{v:.3f}" for v in sc.mean_total_sigma_ned_mps)
        + " m/s; from parameter uncertainty alone (>= 20 s rows) "
        + ", ".join(f"{v:.3f}" for v in sc.mean_sigma_ned_mps) + " m/s"
    )
    con = summary.get("estimator", {}).get("consistency")
    if isinstance(con, dict):  # (issue #18: does the gain fit the aircraft?)
        nis = con.get("max_nis") or {}
        print(f"demo: model consistency: {con.get('verdict')}; largest 20 s windowed NIS per dimension: "
              + ", ".join(f"{g} {v:.1f}" for g, v in nis.items() if v is not None)
              + " (bounds: " + ", ".join(f"{g} {b:g}" for g, b in (con.get("bounds") or {}).items() if b)
              + ")")  # fmt: skip
    if rates:
        # Counts over the flight's simulated duration: the autopilot's clock, not the wall
        # clock (the demo runs faster than real time).
        print("demo: message rates seen by the runtime (Hz of flight time, after its "
              "SET_MESSAGE_INTERVAL requests): "
              + ", ".join(f"{k} {_rate(v, cfg.duration_s)}" for k, v in sorted(rates.items())
                          if k != "COMMAND_ACK"))  # fmt: skip
    print(f"demo: rows written {sc.rows} -> {est_csv}, {est_jsonl}")
    print(f"demo: open the estimate in rerun: rerun {rrd}")
    return 0


def _rate(v: object, duration_s: float) -> str:
    """A stream's rate in flight time: its message count over the flight's duration."""
    if isinstance(v, dict) and isinstance(v.get("count"), int) and duration_s > 0:
        return f"{v['count'] / duration_s:.1f}"
    return "?"


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    """The demo's own options, added to the shared flight options of sitl/options.py."""
    p.add_argument("--out-dir", default=os.path.join("out", "demo"),
                   help="where the estimates, tlog, truth and .rrd go (default out/demo)")  # fmt: skip
    p.add_argument("--gain", help="gain file for the runtime (default: the shipped MTD gPC gain)")
