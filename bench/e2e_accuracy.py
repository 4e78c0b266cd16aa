"""End-to-end accuracy over UDP loopback (issue #5 acceptance), for several seeds.

For each seed and each turbulence level (`none`, `moderate`):

1. start the onboard runtime live: `python -m onboard run --connect udpin:127.0.0.1:0 --out
   live.csv --summary-json live.json` (port 0: it picks a free port and says which on stderr);
2. fly `python -m sitl fly --scenario passes --params sampled --seed S --turbulence T
   --wind 3,-2,0 --udp 127.0.0.1:PORT --realtime --speed X --tlog flight.tlog --truth truth.csv
   --lowpass-hz FC`, with FC the gain's own low-pass cutoff (read from the gain file's
   synth_config), so the truth's low-passed wind is the quantity the gain's mean-wind model
   tracks (Eq. (19)-(21));
3. stop the runtime with SIGTERM (rows flushed, summary written);
4. replay the tlog the flight wrote: `python -m onboard replay flight.tlog --out replay.csv`;
   it must give the same rows as the live run (max |difference| <= 1e-9, same validity);
5. score with sitl/score.py (the one scoring definition, shared with `python -m sitl demo`):
   horizontal RMS error of the mean wind over the valid rows at least 20 s into their valid
   segment, against the commanded wind (goal <= 0.3 m/s with `--turbulence none`) and against
   the truth's low-passed wind (goal <= 0.5 m/s in moderate turbulence).

Prints one table row per seed and level; exit status 1 when a goal or the replay check fails.
The `along,cross` column (a diagnostic, not the metric) splits the scored error vs the
low-passed truth into its along-track and cross-track RMS.

    .venv/bin/python bench/e2e_accuracy.py [--seeds 1-5] [--duration 240] [--speed 6] [--jobs 2]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from sitl.score import Score, read_estimates, read_truth, score, segment_age  # noqa: E402

PY = sys.executable
GOAL_NONE_VS_MEAN_MPS = 0.3  # issue #5: --turbulence none, against the commanded wind
GOAL_MODERATE_VS_LOWPASS_MPS = 0.5  # issue #5: moderate turbulence, against the low-passed truth
REPLAY_TOL = 1e-9  # issue #5: replay of the tlog equals the live run
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


@dataclass(frozen=True)
class Case:
    seed: int
    turbulence: str
    sc: Score
    live_rows: int
    replay_rows: int
    replay_max_diff: float
    replay_same_validity: bool
    sitl_speedup: float
    link_lost: int
    along_cross_rms_mps: tuple[float, float]

    @property
    def metric_mps(self) -> float:
        return self.sc.hrms_vs_mean_mps if self.turbulence == "none" else self.sc.hrms_vs_lowpass_mps

    @property
    def goal_mps(self) -> float:
        return GOAL_NONE_VS_MEAN_MPS if self.turbulence == "none" else GOAL_MODERATE_VS_LOWPASS_MPS

    @property
    def replay_ok(self) -> bool:
        return (self.live_rows == self.replay_rows and self.replay_same_validity
                and self.replay_max_diff <= REPLAY_TOL)

    @property
    def ok(self) -> bool:
        return self.metric_mps <= self.goal_mps and self.replay_ok


def gain_cutoff_hz(gain: str | None) -> float:
    """The low-pass cutoff the gain was synthesised with (synth_config.augment)."""
    from onboard.cli import load_gain

    g = load_gain(gain)
    try:
        return float(g.extra["synth_config"]["augment"]["lowpass_cutoff_hz"])
    except (KeyError, TypeError):
        raise SystemExit("the gain file does not record lowpass_cutoff_hz (synth_config.augment)") from None


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def compare(live: Path, replay: Path) -> tuple[int, int, float, bool]:
    """(live rows, replay rows, max |difference| over numeric fields, same valid/reason)."""
    a, b = _rows(live), _rows(replay)
    worst = 0.0
    same = len(a) == len(b)
    for ra, rb in zip(a, b):
        same = same and ra["valid"] == rb["valid"] and ra["reason"] == rb["reason"]
        for k in ("time_s", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d"):
            x, y = float(ra[k]), float(rb[k])
            if math.isnan(x) and math.isnan(y):
                continue
            worst = max(worst, abs(x - y) if not (math.isnan(x) or math.isnan(y)) else math.inf)
    return len(a), len(b), worst, same


def _wait_port(errfile: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in errfile.read_text(errors="replace").splitlines():
            if "listening on udpin:" in line:
                return int(line.strip().rsplit(":", 1)[1])
        if proc.poll() is not None:
            raise RuntimeError(f"onboard run exited early: {errfile.read_text(errors='replace')}")
        time.sleep(0.05)
    raise RuntimeError("onboard run did not start listening in time")


def run_case(seed: int, turbulence: str, a: argparse.Namespace, cutoff_hz: float) -> Case:
    d = Path(a.out_dir) / f"seed{seed}_{turbulence}"
    d.mkdir(parents=True, exist_ok=True)
    live, live_json, live_err = d / "live.csv", d / "live.json", d / "live.stderr"
    tlog, truth = d / "flight.tlog", d / "truth.csv"
    gain = ["--gain", a.gain] if a.gain else []
    with live_err.open("wb") as err:
        proc = subprocess.Popen([PY, "-m", "onboard", "run", "--connect", "udpin:127.0.0.1:0",
                                 "--out", str(live), "--summary-json", str(live_json), *gain],
                                cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=err)
        try:
            port = _wait_port(live_err, proc, 60.0)
            fly = subprocess.run(
                [PY, "-m", "sitl", "fly", "--scenario", "passes", "--params", "sampled",
                 "--seed", str(seed), "--turbulence", turbulence, f"--wind={a.wind}",
                 "--duration", str(a.duration), "--udp", f"127.0.0.1:{port}", "--realtime",
                 "--speed", str(a.speed), "--tlog", str(tlog), "--truth", str(truth),
                 "--lowpass-hz", repr(cutoff_hz), "--json"],
                cwd=REPO, env=ENV, capture_output=True, text=True, check=False)
            if fly.returncode != 0:
                raise RuntimeError(f"sitl fly failed: {fly.stderr.strip()}")
            time.sleep(1.0)  # let the runtime drain its socket
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"onboard run exited {proc.returncode}: {live_err.read_text()[-2000:]}")
    rep, rep_json = d / "replay.csv", d / "replay.json"
    r = subprocess.run([PY, "-m", "onboard", "replay", str(tlog), "--out", str(rep),
                        "--summary-json", str(rep_json), *gain],
                       cwd=REPO, env=ENV, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"onboard replay exited {r.returncode}: {r.stderr.strip()}")
    (d / "fly.json").write_text(fly.stdout)
    return score_case(seed, turbulence, d)


def along_cross_rms(est: dict[str, np.ndarray], truth: dict[str, np.ndarray], first_boot_s: float,
                    settle_s: float = 20.0) -> tuple[float, float]:
    """Diagnostic (not the metric): the scored rows' error vs the low-passed truth split into
    along-track and cross-track components (track direction from the truth's ground track)."""
    valid = est["valid"] > 0.5
    age, _ = segment_age(est["time_s"], valid)
    sel = valid & (age >= settle_s)
    if not sel.any():
        return math.nan, math.nan
    tt = truth["time_boot_us"] * 1e-6
    t = est["time_s"][sel] + first_boot_s
    chi = np.unwrap(np.arctan2(np.gradient(truth["X_E_m"]), np.gradient(truth["X_N_m"])))
    chi_t = np.interp(t, tt, chi)
    e = [est[f"wind_{c}"][sel] - np.interp(t, tt, truth[f"wind_lowpass_{c}_mps"]) for c in "ne"]
    along = e[0] * np.cos(chi_t) + e[1] * np.sin(chi_t)
    cross = -e[0] * np.sin(chi_t) + e[1] * np.cos(chi_t)
    return float(np.sqrt(np.mean(along**2))), float(np.sqrt(np.mean(cross**2)))


def score_case(seed: int, turbulence: str, d: Path) -> Case:
    """Score one flight's outputs in `d` (also usable on an earlier run: --score-only)."""
    live, truth = d / "live.csv", d / "truth.csv"
    summary = json.loads((d / "live.json").read_text())
    first = float(summary.get("estimator", {}).get("first_sample_boot_s") or 0.0)
    est, tr = read_estimates(live), read_truth(truth)
    sc = score(est, tr, first)
    n_live, n_rep, worst, same = compare(live, d / "replay.csv")
    lost = int((summary.get("source", {}).get("decoder") or {}).get("lost", 0) or 0)
    fly_json = d / "fly.json"
    speedup = float(json.loads(fly_json.read_text())["speedup"]) if fly_json.exists() else math.nan
    return Case(seed, turbulence, sc, n_live, n_rep, worst, same, speedup, lost,
                along_cross_rms(est, tr, first))


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-", 1)
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


HEAD = (f"{'seed':>4} {'turbulence':>10} {'hRMS vs mean':>12} {'hRMS vs LP':>10} {'goal':>5} "
        f"{'scored/valid/rows':>18} {'segs':>4} {'bias N,E vs LP':>14} {'along,cross':>11} "
        f"{'replay max|d|':>13} "
        f"{'lost':>4} {'sitl x':>6} {'ok':>4}")


def fmt(c: Case) -> str:
    s = c.sc
    rows = f"{s.scored_rows}/{s.valid_rows}/{s.rows}"
    bias = f"{s.bias_vs_lowpass_ned_mps[0]:+.2f},{s.bias_vs_lowpass_ned_mps[1]:+.2f}"
    rep = f"{c.replay_max_diff:.1e}" + ("" if c.replay_ok else " !")
    ac = f"{c.along_cross_rms_mps[0]:.2f},{c.along_cross_rms_mps[1]:.2f}"
    return (f"{c.seed:>4} {c.turbulence:>10} {s.hrms_vs_mean_mps:>12.3f} {s.hrms_vs_lowpass_mps:>10.3f} "
            f"{c.goal_mps:>5.1f} {rows:>18} {s.segments:>4} {bias:>14} {ac:>11} {rep:>13} {c.link_lost:>4} "
            f"{c.sitl_speedup:>6.1f} {'yes' if c.ok else 'NO':>4}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="1-5", help="e.g. 1-5 or 1,3")
    p.add_argument("--turbulence", default="none,moderate")
    p.add_argument("--duration", type=float, default=240.0, help="simulated seconds per flight")
    p.add_argument("--speed", type=float, default=6.0, help="sitl pacing, x real time")
    p.add_argument("--wind", default="3,-2,0", help="commanded mean wind N,E,D (m/s)")
    p.add_argument("--gain", default=None, help="gain file (default: the shipped MTD gPC gain)")
    p.add_argument("--out-dir", default=str(REPO / "out" / "e2e"))
    p.add_argument("--jobs", type=int, default=2, help="flights at once (each = sitl + onboard)")
    p.add_argument("--score-only", action="store_true",
                   help="do not fly: re-score the outputs already in --out-dir")
    a = p.parse_args()
    cutoff = gain_cutoff_hz(a.gain)
    cases = [(s, t) for s in _seeds(a.seeds) for t in a.turbulence.split(",")]
    print(f"e2e: {len(cases)} flights of {a.duration:g} s, passes, params sampled, wind {a.wind} m/s NED, "
          f"truth low-pass = gain cutoff {cutoff:g} Hz, sitl paced at {a.speed:g}x, jobs {a.jobs}",
          flush=True)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        futs = [ex.submit(score_case, s, t, Path(a.out_dir) / f"seed{s}_{t}") if a.score_only
                else ex.submit(run_case, s, t, a, cutoff) for s, t in cases]
        results = []
        print(HEAD, flush=True)
        for f in futs:
            c = f.result()
            results.append(c)
            print(fmt(c), flush=True)
    print(f"e2e: {sum(c.ok for c in results)}/{len(results)} meet their goal "
          f"(none: hRMS vs commanded <= {GOAL_NONE_VS_MEAN_MPS}; moderate: hRMS vs low-passed "
          f"<= {GOAL_MODERATE_VS_LOWPASS_MPS}; replay == live to {REPLAY_TOL:g}); "
          f"wall {time.perf_counter() - t0:.0f} s; outputs in {a.out_dir}")
    return 0 if all(c.ok for c in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
