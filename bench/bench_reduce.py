#!/usr/bin/env python3
"""The reduced-order filter (issue #19 item 4; offline_synth/reduce.py). Prints a markdown table.

1. the 4 140-state gain: the 22 MTD coefficients at p = 2 with the airspeed measured
   (``python -m offline_synth synth --uncertain-params all --order 2 --airspeed``), made once
   into ``--workdir`` (or ``--gain FILE``);
2. its reduction to each ``--orders`` r (in this process: time, peak RSS), the Hankel singular
   values' decay and the a-priori bound 2 Σ_{i>r} σ_i;
3. a sitl flight with θ drawn from Table 5 (``python -m sitl fly --scenario passes --params
   sampled --turbulence moderate``), replayed through the ``replay`` command's code in-process
   (onboard.cli.main, as bench/bench_onboard.py) with the full gain and each reduced one, and
   pymavlink's ``MAVLink.parse_buffer`` of the same frames in the same run: CPU seconds, ×
   real time (flight s / replay CPU s), the same-run ratios, and the gain's read time (the full
   gain's stability check of Φ, Gelfand squaring of a 4 140 × 4 140 matrix, dominates it);
4. the rows' differences, reduced − full, over the steps valid in both: max and RMS of the
   wind mean and of the parametric σ (√var, Eq. (31c)) per NED component.

Times are CPU time of this process (``time.process_time``); the machine may be shared (the
load average is printed).

  python bench/bench_reduce.py [--workdir DIR] [--gain FILE] [--orders 64,100,150]
                               [--reset-weight W] [--duration 300] [--seed 7] [--reps 2]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_onboard import _pymavlink_parse_buffer, tlog_frames


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def make_gain(path: Path) -> float:
    t0 = time.perf_counter()
    cmd = ["synth", "--uncertain-params", "all", "--order", "2", "--airspeed", "--out", str(path)]
    subprocess.run([sys.executable, "-m", "offline_synth", *cmd], check=True, capture_output=True)
    return time.perf_counter() - t0


def make_flight(path: Path, duration_s: float, seed: int) -> None:
    subprocess.run([sys.executable, "-m", "sitl", "fly", "--scenario", "passes", "--seed", str(seed),
                    "--duration", str(duration_s), "--params", "sampled", "--turbulence", "moderate",
                    "--wind", "4,-3,0", "--tlog", str(path)], check=True, capture_output=True)  # fmt: skip


def replay(tlog: Path, gain: Path, out: Path) -> float:
    import onboard.cli

    t0 = time.process_time()
    with contextlib.redirect_stderr(io.StringIO()):
        rc = onboard.cli.main(["replay", str(tlog), "--gain", str(gain), "--fallback-gain", "none",
                               "--no-consistency-check", "--out", str(out)])  # fmt: skip
    if rc != 0:
        raise SystemExit(f"bench: replay of {tlog} with {gain} exited {rc}")
    return time.process_time() - t0


def rows(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        got = list(csv.DictReader(fh))
    keys = ("time_s", "valid", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")
    return {k: np.array([float(r[k]) if r[k] else np.nan for r in got]) for k in keys}


def differences(full: dict[str, np.ndarray], red: dict[str, np.ndarray]) -> dict[str, float]:
    v = (full["valid"] == 1) & (red["valid"] == 1)
    out = {"valid_both": float(v.sum()), "valid_same": float(np.array_equal(full["valid"], red["valid"]))}
    for c in "ned":
        dm = red[f"wind_{c}"][v] - full[f"wind_{c}"][v]
        ds = np.sqrt(red[f"var_{c}"][v]) - np.sqrt(full[f"var_{c}"][v])
        out[f"mean_max_{c}"], out[f"mean_rms_{c}"] = float(np.abs(dm).max()), float(np.sqrt(np.mean(dm**2)))
        out[f"sigma_max_{c}"], out[f"sigma_rms_{c}"] = float(np.abs(ds).max()), float(np.sqrt(np.mean(ds**2)))
        out[f"sigma_full_{c}"] = float(np.sqrt(full[f"var_{c}"][v]).mean())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path("out/bench_reduce"))
    ap.add_argument("--gain", type=Path, help="the full gain (default: made by synth in --workdir)")
    ap.add_argument("--orders", default="64,100,150", help="reduced orders, comma separated")
    ap.add_argument("--reset-weight", type=float, default=0.03, help="reduce --reset-weight")
    ap.add_argument("--duration", type=float, default=300.0, help="flight seconds")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--reps", type=int, default=2, help="replays of each reduced gain (best kept)")
    args = ap.parse_args()
    try:
        orders = [int(s) for s in args.orders.split(",")]
    except ValueError:
        ap.error(f"--orders must be integers separated by commas, got {args.orders!r}")
    from offline_synth.reduce import error_norm_sweep, reduce_gain
    from onboard.gain_file import read_gain_file, write_gain_file

    wd = args.workdir
    wd.mkdir(parents=True, exist_ok=True)
    gpath = args.gain or wd / "mtd22_va.npz"
    synth_s = make_gain(gpath) if not gpath.exists() else float("nan")
    t0 = time.process_time()
    gain = read_gain_file(gpath)
    read_s = time.process_time() - t0
    made = f", synth {synth_s:.0f} s wall" if synth_s == synth_s else ""
    print(f"load average {os.getloadavg()[0]:.2f}; full gain {gpath}: {gain.n_states} states, "
          f"read {read_s:.1f} s{made}")  # fmt: skip
    reds = {}
    for r in orders:
        t0 = time.process_time()
        red = reduce_gain(gain, order=r, reset_weight=args.reset_weight)
        cpu = time.process_time() - t0
        t0 = time.process_time()
        swept, at = error_norm_sweep(gain, red.gain)
        print(f"r = {red.order}: reduced in {cpu:.1f} s CPU, bound {red.bound:.3g}, swept ||G - G_r||inf "
              f">= {swept:.3g} at {at:.3g} rad/s ({time.process_time() - t0:.1f} s)")  # fmt: skip
        p = wd / f"mtd22_va_r{red.order}.npz"
        write_gain_file(p, red.gain)
        reds[red.order] = (p, red, cpu, _peak_mb())
    h = next(iter(reds.values()))[1].hsv
    print(
        f"Hankel singular values: {int(np.sum(h > 0))} > 0; sigma_1 {h[0]:.3g}; "
        + ", ".join(f"sigma_{k} {h[k - 1]:.3g}" for k in (10, 20, 50, 100, 150, 200, 300) if k <= h.size)
    )
    tlog = wd / f"passes_s{args.seed}_{int(args.duration)}.tlog"
    if not tlog.exists():
        make_flight(tlog, args.duration, args.seed)
    frames, _ = tlog_frames(tlog)
    import onboard.cli  # noqa: F401  (imports before timing)

    pb = min(_pymavlink_parse_buffer(frames)[1] for _ in range(args.reps))
    full_csv = wd / "full.csv"
    full_cpu = replay(tlog, gpath, full_csv)
    full = rows(full_csv)
    flight_s = float(full["time_s"][-1] - full["time_s"][0]) + 0.02
    print(f"\nflight {tlog.name}: {flight_s:.0f} s; pymavlink parse_buffer {pb:.2f} s CPU\n")
    print(
        "| filter | states | reduce CPU s (peak RSS MB) | bound 2Σσ_dropped | replay CPU s (gain read) | "
        "× real time | vs full | vs parse_buffer | max/RMS Δmean N,E,D m/s | max/RMS Δσ N,E,D m/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    print(f"| full | {gain.n_states} | – | – | {full_cpu:.1f} ({read_s:.1f}) | "
          f"{flight_s / full_cpu:.1f}× | 1 | {pb / full_cpu:.2f}× | – | – |")  # fmt: skip
    for r, (p, red, cpu, peak) in reds.items():
        t0 = time.process_time()
        read_gain_file(p)
        r_read = time.process_time() - t0
        best = min(replay(tlog, p, wd / f"r{r}.csv") for _ in range(args.reps))
        d = differences(full, rows(wd / f"r{r}.csv"))
        dm = ", ".join(f"{d[f'mean_max_{c}']:.2g}/{d[f'mean_rms_{c}']:.2g}" for c in "ned")
        ds = ", ".join(f"{d[f'sigma_max_{c}']:.2g}/{d[f'sigma_rms_{c}']:.2g}" for c in "ned")
        same = "" if d["valid_same"] else " (valid rows differ)"
        print(f"| reduced{same} | {r} | {cpu:.1f} ({peak:.0f}) | {red.bound:.3g} | {best:.2f} "
              f"({r_read:.2f}) | {flight_s / best:.0f}× | {full_cpu / best:.0f}× | {pb / best:.2f}× | "
              f"{dm} | {ds} |")  # fmt: skip
    sf = ", ".join(f"{d[f'sigma_full_{c}']:.3g}" for c in "ned")
    print(
        f"\n(the full filter's mean parametric σ over the valid rows, N, E, D: {sf} m/s; "
        f"load average now {os.getloadavg()[0]:.2f})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
