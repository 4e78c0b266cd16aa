"""End-to-end accuracy over UDP loopback (issue #5 and issue #15 acceptance), for several seeds.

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

With `--engine jsbsim --aircraft NAME` (issue #15) the flights are flown by JSBSim
(`python -m sitl fly --engine jsbsim --aircraft NAME --turbulence-model M`, θ not drawn: the
aircraft flies its own model), the runtime runs the aircraft's own gain
(onboard/data/<name>_gpc_va.npz unless --gain; the runtime takes its no-airspeed companion
<name>_gpc.npz by name) and the metric is issue #15's: the horizontal RMS error of ALL valid
rows, from the first one (no settling cut), against the truth's low-passed wind (goal
<= 0.3 m/s with `--turbulence none`, <= 0.6 m/s in moderate turbulence). The MTD's default path
(`--engine windgpc`) and its goals are unchanged; its table shows the all-rows figure too.

Prints one table row per seed and level; exit status 1 when a goal or the replay check fails.
The `along,cross` column (a diagnostic, not the metric) splits the scored error vs the
low-passed truth into its along-track and cross-track RMS.

    .venv/bin/python bench/e2e_accuracy.py [--seeds 1-5] [--duration 240] [--speed 6] [--jobs 2]
    .venv/bin/python bench/e2e_accuracy.py --engine jsbsim --aircraft Talon
    .venv/bin/python bench/e2e_accuracy.py --engine jsbsim --gain G_va.npz --onboard-args="--config c.toml"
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
GOAL_JSBSIM_NONE_ALL_MPS = 0.3  # issue #15: still air, every valid row vs the low-passed truth
GOAL_JSBSIM_MODERATE_ALL_MPS = 0.6  # issue #15: moderate turbulence, the same metric
REPLAY_TOL = 1e-9  # issue #5: replay of the tlog equals the live run
ENGINES = ("windgpc", "jsbsim")
SHIPPED_AIRCRAFT = ("Rascal110", "Talon")  # sitl fly --engine jsbsim --aircraft NAME
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


@dataclass(frozen=True)
class Case:
    seed: int
    turbulence: str
    engine: str  # ENGINES: which metric and goal (windgpc: issue #5's; jsbsim: issue #15's)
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
        if self.engine == "jsbsim":
            return self.sc.hrms_all_vs_lowpass_mps
        return self.sc.hrms_vs_mean_mps if self.turbulence == "none" else self.sc.hrms_vs_lowpass_mps

    @property
    def goal_mps(self) -> float:
        if self.engine == "jsbsim":
            return GOAL_JSBSIM_NONE_ALL_MPS if self.turbulence == "none" else GOAL_JSBSIM_MODERATE_ALL_MPS
        return GOAL_NONE_VS_MEAN_MPS if self.turbulence == "none" else GOAL_MODERATE_VS_LOWPASS_MPS

    @property
    def replay_ok(self) -> bool:
        return (self.live_rows == self.replay_rows and self.replay_same_validity
                and self.replay_max_diff <= REPLAY_TOL)

    @property
    def ok(self) -> bool:
        return self.metric_mps <= self.goal_mps and self.replay_ok  # NaN (no valid row): not ok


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


NUMERIC_FIELDS = ("time_s", "wind_n", "wind_e", "wind_d", "var_n", "var_e", "var_d")
TOTAL_FIELDS = ("var_total_n", "var_total_e", "var_total_d")  # CSV version 2 (issue #14)


def compare(live: Path, replay: Path) -> tuple[int, int, float, bool]:
    """(live rows, replay rows, max |difference| over numeric fields, same valid/reason); the
    total variance columns are compared too when both files have them (CSV version 2)."""
    a, b = _rows(live), _rows(replay)
    worst = 0.0
    same = len(a) == len(b)
    keys: tuple[str, ...] = NUMERIC_FIELDS
    if a and b and all(k in a[0] and k in b[0] for k in TOTAL_FIELDS):
        keys = NUMERIC_FIELDS + TOTAL_FIELDS
    for ra, rb in zip(a, b):
        same = same and ra["valid"] == rb["valid"] and ra["reason"] == rb["reason"]
        for k in keys:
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
    gain = (["--gain", a.gain] if a.gain else []) + a.onboard_extra  # run and replay alike
    with live_err.open("wb") as err:
        proc = subprocess.Popen([PY, "-m", "onboard", "run", "--connect", "udpin:127.0.0.1:0",
                                 "--out", str(live), "--summary-json", str(live_json), *gain],
                                cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=err)
        try:
            port = _wait_port(live_err, proc, 60.0)
            fly = subprocess.run(
                [PY, "-m", "sitl", "fly", "--scenario", "passes", *engine_args(a),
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
    return score_case(seed, turbulence, d, a.engine)


def engine_args(a: argparse.Namespace) -> list[str]:
    """sitl fly's flight-model arguments: the MTD with θ drawn from Table 5 (issue #5's bench,
    unchanged), or a JSBSim aircraft flying its own model (θ is not drawn: --params nominal)."""
    if a.engine == "jsbsim":
        return ["--engine", "jsbsim", "--aircraft", a.aircraft, "--turbulence-model", a.turbulence_model]
    return ["--params", "sampled"]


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


def score_case(seed: int, turbulence: str, d: Path, engine: str) -> Case:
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
    return Case(seed, turbulence, engine, sc, n_live, n_rep, worst, same, speedup, lost,
                along_cross_rms(est, tr, first))


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-", 1)
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


HEAD = (f"{'seed':>4} {'turbulence':>10} {'hRMS vs mean':>12} {'hRMS vs LP':>10} {'all vs LP':>9} "
        f"{'±2σ N,E,D (all)':>15} {'goal':>5} "
        f"{'scored/valid/rows':>18} {'segs':>4} {'bias N,E vs LP':>14} {'along,cross':>11} "
        f"{'replay max|d|':>13} "
        f"{'lost':>4} {'sitl x':>6} {'ok':>4}")


def fmt(c: Case) -> str:
    s = c.sc
    rows = f"{s.scored_rows}/{s.valid_rows}/{s.rows}"
    bias = f"{s.bias_vs_lowpass_ned_mps[0]:+.2f},{s.bias_vs_lowpass_ned_mps[1]:+.2f}"
    rep = f"{c.replay_max_diff:.1e}" + ("" if c.replay_ok else " !")
    ac = f"{c.along_cross_rms_mps[0]:.2f},{c.along_cross_rms_mps[1]:.2f}"
    cov = "n/a" if math.isnan(s.coverage2_all_ned[0]) else ",".join(f"{x:.2f}" for x in s.coverage2_all_ned)
    return (f"{c.seed:>4} {c.turbulence:>10} {s.hrms_vs_mean_mps:>12.3f} {s.hrms_vs_lowpass_mps:>10.3f} "
            f"{s.hrms_all_vs_lowpass_mps:>9.3f} {cov:>15} {c.goal_mps:>5.1f} {rows:>18} {s.segments:>4} "
            f"{bias:>14} {ac:>11} {rep:>13} {c.link_lost:>4} "
            f"{c.sitl_speedup:>6.1f} {'yes' if c.ok else 'NO':>4}")


def level_summary(results: list[Case]) -> list[str]:
    """Per turbulence level over the seeds: mean and max of the goal's metric, of the all-rows
    hRMS and of the >= 20 s subset's, pooled ±2σ (total) coverage of the all-rows scoring."""
    lines = []
    for lv in dict.fromkeys(c.turbulence for c in results):
        cs = [c for c in results if c.turbulence == lv]
        m = np.array([c.metric_mps for c in cs])
        al = np.array([c.sc.hrms_all_vs_lowpass_mps for c in cs])
        st = np.array([c.sc.hrms_vs_lowpass_mps for c in cs])
        cov = np.array([c.sc.coverage2_all_ned for c in cs])
        lines.append(
            f"e2e: {lv}: {len(cs)} flights, metric mean {np.mean(m):.3f} max {np.max(m):.3f} m/s "
            f"(goal {cs[0].goal_mps:g}); all valid rows vs LP mean {np.mean(al):.3f} max {np.max(al):.3f}; "
            f">= 20 s vs LP mean {np.nanmean(st) if np.isfinite(st).any() else math.nan:.3f} "
            f"({int(np.isfinite(st).sum())} flights with such rows); ±2σ (all rows) mean N,E,D "
            f"{','.join(f'{x:.2f}' for x in np.mean(cov, axis=0))}; "
            f"{sum(c.ok for c in cs)}/{len(cs)} ok")  # fmt: skip
    return lines


OWNED_ONBOARD_OPTIONS = ("--gain", "--out", "--summary-json", "--connect")


def onboard_extra(text: str, p: argparse.ArgumentParser) -> list[str]:
    """--onboard-args split (shlex); the bench's own options refused (one line, exit 2)."""
    import shlex

    try:
        extra = shlex.split(text)
    except ValueError as exc:
        p.error(f"--onboard-args: {exc}")
    own = [x for x in extra if x.split("=", 1)[0] in OWNED_ONBOARD_OPTIONS]
    if own:
        p.error(f"--onboard-args may not set {own[0].split('=', 1)[0]} (the bench's own)")
    return extra


def _default_gain(aircraft: str) -> str:
    """The shipped gain of a JSBSim aircraft: onboard/data/<name>_gpc_va.npz."""
    g = REPO / "onboard" / "data" / f"{aircraft.lower()}_gpc_va.npz"
    if not g.exists():
        raise SystemExit(f"e2e: error: no shipped gain for aircraft {aircraft!r} ({g}): give --gain")
    return str(g)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="1-5", help="e.g. 1-5 or 1,3")
    p.add_argument("--turbulence", default="none,moderate")
    p.add_argument("--duration", type=float, default=240.0, help="simulated seconds per flight")
    p.add_argument("--speed", type=float, default=6.0, help="sitl pacing, x real time")
    p.add_argument("--wind", default="3,-2,0", help="commanded mean wind N,E,D (m/s)")
    p.add_argument("--engine", choices=ENGINES, default="windgpc",
                   help="sitl's flight model: windgpc (the MTD, θ drawn; default) or jsbsim (--aircraft)")
    p.add_argument("--aircraft", default=None, metavar="NAME|DIR",
                   help=f"with --engine jsbsim: {', '.join(SHIPPED_AIRCRAFT)} (default Rascal110) or a "
                        "JSBSim aircraft directory (then give --gain)")  # fmt: skip
    p.add_argument("--turbulence-model", choices=("jsbsim", "sitl"), default="jsbsim",
                   help="with --engine jsbsim: JSBSim's Milspec Dryden (default) or sitl's frozen field")
    p.add_argument("--gain", default=None,
                   help="gain file (default: the shipped MTD gPC gain; with --engine jsbsim the aircraft's "
                        "onboard/data/<name>_gpc_va.npz)")  # fmt: skip
    p.add_argument("--out-dir", default=None,
                   help="outputs (default out/e2e; with --engine jsbsim out/e2e_jsbsim_<name>)")
    p.add_argument("--jobs", type=int, default=2, help="flights at once (each = sitl + onboard)")
    p.add_argument("--score-only", action="store_true",
                   help="do not fly: re-score the outputs already in --out-dir")
    p.add_argument("--onboard-args", default="", metavar="ARGS",
                   help="extra arguments for both `python -m onboard run` and `replay`, one shell-quoted "
                        "string (write it with '=': --onboard-args=\"--config c.toml\"); not --gain (use "
                        "--gain), --out, --summary-json, --connect (the bench's own)")  # fmt: skip
    a = p.parse_args()
    a.onboard_extra = onboard_extra(a.onboard_args, p)
    if a.engine == "windgpc" and a.aircraft is not None:
        p.error("--aircraft needs --engine jsbsim")
    if a.engine == "jsbsim":
        a.aircraft = a.aircraft or "Rascal110"
        a.gain = a.gain or _default_gain(a.aircraft)
    tag = "" if a.engine == "windgpc" else f"_jsbsim_{Path(a.aircraft).name.lower()}"
    a.out_dir = a.out_dir or str(REPO / "out" / f"e2e{tag}")
    cutoff = gain_cutoff_hz(a.gain)
    cases = [(s, t) for s in _seeds(a.seeds) for t in a.turbulence.split(",")]
    model = ("params sampled (MTD)" if a.engine == "windgpc" else
             f"JSBSim {a.aircraft} ({a.turbulence_model} turbulence)")  # fmt: skip
    gain_name = a.gain or "the shipped MTD gain"
    extra = f" (onboard {' '.join(a.onboard_extra)})" if a.onboard_extra else ""
    print(f"e2e: {len(cases)} flights of {a.duration:g} s, passes, {model}, gain {gain_name}{extra}, "
          f"wind {a.wind} m/s NED, "
          f"truth low-pass = gain cutoff {cutoff:g} Hz, sitl paced at {a.speed:g}x, jobs {a.jobs}",
          flush=True)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        futs = [ex.submit(score_case, s, t, Path(a.out_dir) / f"seed{s}_{t}", a.engine) if a.score_only
                else ex.submit(run_case, s, t, a, cutoff) for s, t in cases]
        results = []
        print(HEAD, flush=True)
        for f in futs:
            c = f.result()
            results.append(c)
            print(fmt(c), flush=True)
    for line in level_summary(results):
        print(line)
    if a.engine == "windgpc":
        goals = (f"none: hRMS vs commanded <= {GOAL_NONE_VS_MEAN_MPS}; moderate: hRMS vs low-passed "
                 f"<= {GOAL_MODERATE_VS_LOWPASS_MPS}; rows >= 20 s into their segment")  # fmt: skip
    else:
        goals = (f"every valid row vs the low-passed truth: none <= {GOAL_JSBSIM_NONE_ALL_MPS}, "
                 f"moderate <= {GOAL_JSBSIM_MODERATE_ALL_MPS}")  # fmt: skip
    print(f"e2e: {sum(c.ok for c in results)}/{len(results)} meet their goal "
          f"({goals}; replay == live to {REPLAY_TOL:g}); "
          f"wall {time.perf_counter() - t0:.0f} s; outputs in {a.out_dir}")
    return 0 if all(c.ok for c in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
