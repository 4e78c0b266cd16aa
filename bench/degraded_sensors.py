#!/usr/bin/env python3
"""Degraded-sensor acceptance figures of issue #17 item 10, from sitl flights and replays.

1. Pitot failure: sitl `passes` (light turbulence) with `--fault pitot@T:D` (the airspeed sticks
   at its value at T for D s, then reads NaN), replayed with the default gain (airspeed measured,
   its no-airspeed companion beside it). Reported: the rows' gain and airspeed status around the
   switch, whether every row within +-2 s of it is valid, the largest row-to-row change of the
   horizontal wind there (goal <= 0.3 m/s), and the horizontal RMS error against the truth's
   low-passed wind (sitl.score: valid rows >= 20 s into their segment).
2. No pitot: the same flight with `--fault no-airspeed@0` (no VFR_HUD at all), replayed with the
   default gain and with `--gain onboard/data/mtd_gpc.npz` (the paper's no-airspeed gain): the two
   RMS errors (goal: within 10 %) and whether the rows are identical.

    python bench/degraded_sensors.py [--seed 3] [--duration 240] [--out-dir out/degraded]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from sitl.score import read_estimates, read_truth, score  # noqa: E402

PY = sys.executable
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
PAPER_GAIN = REPO / "onboard" / "data" / "mtd_gpc.npz"


def _run(cmd: list[str]) -> None:
    p = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:4])} ... failed ({p.returncode}): {p.stderr.strip()[-400:]}")


def _fly(d: Path, a: argparse.Namespace, fault: str) -> tuple[Path, Path]:
    tlog, truth = d / "flight.tlog", d / "truth.csv"
    _run([PY, "-m", "sitl", "fly", "--scenario", "passes", "--seed", str(a.seed), "--duration",
          str(a.duration), "--turbulence", "light", "--wind=4,-3,0", "--fault", fault,
          "--tlog", str(tlog), "--truth", str(truth)])  # fmt: skip
    return tlog, truth


def _replay(tlog: Path, d: Path, name: str, *gain: str) -> tuple[Path, Path, dict[str, object]]:
    csv, jsonl, summ = d / f"{name}.csv", d / f"{name}.jsonl", d / f"{name}.json"
    _run([PY, "-m", "onboard", "replay", str(tlog), "--out", str(csv), "--jsonl", str(jsonl),
          "--summary-json", str(summ), *gain])  # fmt: skip
    return csv, jsonl, json.loads(summ.read_text())


def _score(csv: Path, truth: Path, summary: dict[str, object]) -> float:
    est_summary = summary.get("estimator", {})
    first = float(est_summary.get("first_sample_boot_s") or 0.0) if isinstance(est_summary, dict) else 0.0
    return score(read_estimates(csv), read_truth(truth), first).hrms_vs_lowpass_mps


def pitot(a: argparse.Namespace, d: Path) -> dict[str, object]:
    tlog, truth = _fly(d, a, f"pitot@{a.fault_at}:{a.stuck_s}")
    csv, jsonl, summ = _replay(tlog, d, "pitot")
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    gains = [r.get("gain", "airspeed") if r["valid"] else None for r in rows]
    switch = next((i for i in range(1, len(rows)) if gains[i - 1] == "airspeed"
                   and gains[i] not in (None, "airspeed")), None)  # fmt: skip
    out: dict[str, object] = {"rows": len(rows), "valid": sum(bool(r["valid"]) for r in rows)}
    if switch is not None:
        t0 = rows[switch]["time_s"]
        near = [r for r in rows if abs(r["time_s"] - t0) <= 2.0]
        w = np.array([[r["wind_n"], r["wind_e"]] for r in near], dtype=float)
        steps = np.hypot(*np.diff(w, axis=0).T) if len(near) > 1 else np.zeros(0)
        biggest = float(np.nanmax(steps)) if steps.size else math.nan
        out.update(switch_time_s=t0, switch_status=rows[switch].get("airspeed"),
                   all_valid_within_2s=all(bool(r["valid"]) for r in near),
                   max_row_change_within_2s_mps=biggest)  # fmt: skip
    out["hrms_vs_lowpass_mps"] = _score(csv, truth, summ)
    est = summ.get("estimator", {})
    out["airspeed_summary"] = est.get("airspeed") if isinstance(est, dict) else None
    return out


def no_pitot(a: argparse.Namespace, d: Path) -> dict[str, object]:
    tlog, truth = _fly(d, a, "no-airspeed@0")
    csv_d, _, s_d = _replay(tlog, d, "default")
    csv_p, _, s_p = _replay(tlog, d, "paper", "--gain", str(PAPER_GAIN))
    e_d, e_p = _score(csv_d, truth, s_d), _score(csv_p, truth, s_p)
    rows_d = read_estimates(csv_d)
    return {"valid_default": int(rows_d["valid"].sum()), "rows": int(rows_d["valid"].size),
            "hrms_default_mps": e_d, "hrms_paper_gain_mps": e_p, "ratio": e_d / e_p,
            "csv_identical": csv_d.read_bytes() == csv_p.read_bytes()}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=240.0)
    ap.add_argument("--fault-at", type=float, default=100.0, help="pitot fault start (s)")
    ap.add_argument("--stuck-s", type=float, default=20.0, help="stuck this long, then NaN (s)")
    ap.add_argument("--out-dir", type=Path, default=REPO / "out" / "degraded")
    a = ap.parse_args()
    for sub in ("pitot", "no_pitot"):
        (a.out_dir / sub).mkdir(parents=True, exist_ok=True)
    res = {"pitot": pitot(a, a.out_dir / "pitot"), "no_pitot": no_pitot(a, a.out_dir / "no_pitot")}
    print(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
