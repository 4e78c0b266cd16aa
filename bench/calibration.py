#!/usr/bin/env python3
"""Calibration of the runtime's total error covariance against sitl truth (issue #14, Acceptance).

Flies sitl `passes` and `box` with θ drawn from Table 5 (`python -m sitl fly --params sampled`),
at turbulence none / light / moderate / severe, --seeds flights per (scenario, level), each with a
mean wind drawn from a numpy Generator seeded by (--seed-base, scenario, level, seed): speed
uniform in 2-8 m/s, the direction it blows FROM uniform in 0-360° (w_N = −V cos ψ, w_E = −V sin ψ,
w_D = 0). The sitl seed of flight i is --seed-base + i in every scenario and level, so flight i
has the same θ draw everywhere (a paired comparison). The truth's low-passed wind uses the
replay gain's own cutoff (its synth_config), the quantity the gain's mean-wind model tracks.

Each tlog is replayed through the runtime (`python -m onboard replay TLOG --jsonl F --summary-json
S [--replay-args]`, a subprocess, OPENBLAS_NUM_THREADS=1) and EVERY valid row, from the first,
is scored against the truth (study/calibration.py has the definitions: coverage, NEES, the
reliability curve, the bootstrap over flights). Flights run on the study's executors
(study/executors.run_jobs: a forked process pool by default, or Dask) and are cached in --out:
a flight whose tlog and truth exist (same seed, level, duration, wind and cutoff) is not flown
again; replays are re-run unless --reuse-replays (and then only with the same --replay-args).

With `--engine jsbsim --aircraft NAME` (issue #15) the same flights are flown by JSBSim
(`python -m sitl fly --engine jsbsim --aircraft NAME --turbulence-model M`: the aircraft flies
its own model, so θ is not drawn; the sitl seed draws the turbulence and the sensor noise) and
replayed with the aircraft's gain: onboard/data/<name>_gpc_va.npz for a shipped aircraft unless
--replay-args gives a --gain (the runtime takes its no-airspeed companion <name>_gpc.npz by
name). The flight cache is keyed by the engine, aircraft and turbulence model too (the flight's
directory name and its sidecar's config), and the default --out is out/calibration_jsbsim_<name>.

Outputs in --out: calibration.md (the tables, ready for the README), calibration.json (every
number, per flight too) and reliability.png. Exit status: 0 every goal met; 1 a goal failed or
could not be evaluated (n/a: e.g. no total σ in the rows); 2 bad arguments; 3 a flight or a
replay failed (its one-line reason).

    .venv/bin/python bench/calibration.py                  # 2 × 4 × 10 = 80 flights of 180 s
    .venv/bin/python bench/calibration.py --quick          # 8 flights of 60 s (a smoke run)
    .venv/bin/python bench/calibration.py --reuse-replays  # re-score the cached replays
    .venv/bin/python bench/calibration.py --replay-args "--config my.toml"
    .venv/bin/python bench/calibration.py --engine jsbsim --aircraft Talon --seeds 5
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from study.calibration import (  # noqa: E402
    COMPONENTS,
    RELIABILITY_LEVELS,
    TURBULENCE_LEVELS,
    evaluate_goals,
    fmt_est,
    read_jsonl_rows,
    score_flight,
    summarize_calibration,
)

PY = sys.executable
SCENARIOS = ("passes", "box")
WIND_SPEED_MPS = (2.0, 8.0)
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
OWNED_REPLAY_OPTIONS = ("jsonl", "summary_json")  # the bench's own outputs
ENGINES = ("windgpc", "jsbsim")  # sitl fly --engine
SHIPPED_AIRCRAFT = ("Rascal110", "Talon")  # sitl fly --engine jsbsim --aircraft NAME
TURBULENCE_MODELS = ("jsbsim", "sitl")  # sitl fly --turbulence-model (jsbsim engine)


class CalibrationError(Exception):
    """A flight or a replay failed: one line (exit 3)."""


class UsageError(Exception):
    """A bad argument: one line (exit 2)."""


@dataclass(frozen=True)
class FlightSpec:
    """One sitl flight of the campaign (hashable: a job of study.executors.run_jobs)."""

    scenario: str
    level: str
    seed: int  # index within (scenario, level)
    sitl_seed: int  # θ, turbulence and noise of sitl
    duration_s: float
    wind_ned_mps: tuple[float, float, float]
    lowpass_hz: float  # the truth's low-pass cutoff = the replay gain's
    engine: str = "windgpc"  # ENGINES
    aircraft: str | None = None  # jsbsim: a shipped name or a JSBSim aircraft directory
    turbulence_model: str | None = None  # jsbsim: TURBULENCE_MODELS

    @property
    def name(self) -> str:
        """The flight's cache directory (the MTD's names are unchanged)."""
        base = f"{self.scenario}-{self.level}-s{self.sitl_seed}-d{self.duration_s:g}"
        if self.engine == "windgpc":
            return base
        return f"{self.engine}-{Path(str(self.aircraft)).name}-{self.turbulence_model}-{base}"

    def engine_args(self) -> list[str]:
        """sitl fly's flight-model arguments: θ drawn from Table 5 on the MTD; a JSBSim aircraft
        flies its own model (sitl's --params nominal, its default)."""
        if self.engine == "windgpc":
            return ["--params", "sampled"]
        return ["--engine", self.engine, "--aircraft", str(self.aircraft),
                "--turbulence-model", str(self.turbulence_model)]  # fmt: skip


def flight_specs(scenarios: Sequence[str], levels: Sequence[str], seeds: int, seed_base: int,
                 duration_s: float, lowpass_hz: float, engine: str = "windgpc", aircraft: str | None = None,
                 turbulence_model: str | None = None) -> list[FlightSpec]:  # fmt: skip
    """Every flight, the wind of each drawn from default_rng([seed_base, scenario index, level
    index, seed]) (indices into SCENARIOS and TURBULENCE_LEVELS: stable across runs; the same
    winds for every engine and aircraft)."""
    out = []
    for sc in scenarios:
        for lv in levels:
            for s in range(seeds):
                rng = np.random.default_rng([seed_base, SCENARIOS.index(sc), TURBULENCE_LEVELS.index(lv), s])
                speed = float(rng.uniform(*WIND_SPEED_MPS))
                psi = math.radians(float(rng.uniform(0.0, 360.0)))
                wind = (round(-speed * math.cos(psi), 6), round(-speed * math.sin(psi), 6), 0.0)
                out.append(FlightSpec(sc, lv, s, seed_base + s, duration_s, wind, lowpass_hz,
                                      engine, aircraft, turbulence_model))  # fmt: skip
    return out


def _run(cmd: list[str], what: str) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise CalibrationError(f"{what} exited {r.returncode}: {tail}")
    return r


def _cached_flight(d: Path, spec: FlightSpec) -> bool:
    """The flight's tlog, truth and sidecar exist and the sidecar's config is this flight's."""
    if not all((d / f).exists() for f in ("flight.tlog", "truth.csv", "truth.json")):
        return False
    try:
        c = json.loads((d / "truth.json").read_text())["config"]
    except (OSError, ValueError, KeyError):
        return False
    jsb = spec.engine == "jsbsim"  # the MTD's sidecar has no engine fields (scenario.ENGINE_FIELDS)
    same_engine = (c.get("engine", "windgpc") == spec.engine and c.get("aircraft") == spec.aircraft
                   and (c.get("turbulence_model") == spec.turbulence_model if jsb else True))  # fmt: skip
    return (same_engine and c.get("scenario") == spec.scenario and c.get("seed") == spec.sitl_seed
            and c.get("turbulence") == spec.level and c.get("params") == ("nominal" if jsb else "sampled")
            and c.get("duration_s") == spec.duration_s and c.get("lowpass_cutoff_hz") == spec.lowpass_hz
            and np.allclose(c.get("wind_ned_mps", [math.nan] * 3), spec.wind_ned_mps,
                            atol=1e-9, rtol=0))  # fmt: skip


def fly(spec: FlightSpec, d: Path) -> float:
    """Fly the flight into d (tlog and truth written under .part names, renamed when whole);
    returns the wall time (s)."""
    t0 = time.perf_counter()
    d.mkdir(parents=True, exist_ok=True)
    n, e, w = spec.wind_ned_mps
    r = _run([PY, "-m", "sitl", "fly", "--scenario", spec.scenario, *spec.engine_args(),
              "--seed", str(spec.sitl_seed), "--turbulence", spec.level, f"--wind={n!r},{e!r},{w!r}",
              "--duration", repr(spec.duration_s), "--lowpass-hz", repr(spec.lowpass_hz),
              "--tlog", str(d / "flight.part.tlog"), "--truth", str(d / "truth.part.csv"), "--json"],
             f"sitl fly {spec.name}")  # fmt: skip
    (d / "fly.json").write_text(r.stdout)
    (d / "truth.part.json").replace(d / "truth.json")
    (d / "truth.part.csv").replace(d / "truth.csv")
    (d / "flight.part.tlog").replace(d / "flight.tlog")
    return time.perf_counter() - t0


def replay(d: Path, replay_args: Sequence[str], reuse: bool) -> float | None:
    """Replay d/flight.tlog into d/replay.jsonl and d/replay_summary.json; with `reuse`, keep a
    finished replay made with the same args. Returns the wall time (s), None when reused."""
    jl, summ, args_file = d / "replay.jsonl", d / "replay_summary.json", d / "replay_args.json"
    if reuse and jl.exists() and summ.exists() and args_file.exists():
        with contextlib.suppress(OSError, ValueError):
            if json.loads(args_file.read_text()) == list(replay_args):
                return None
    args_file.unlink(missing_ok=True)
    t0 = time.perf_counter()
    _run([PY, "-m", "onboard", "replay", str(d / "flight.tlog"), "--jsonl", str(jl),
          "--summary-json", str(summ), *replay_args], f"onboard replay {d.name}")  # fmt: skip
    args_file.write_text(json.dumps(list(replay_args)) + "\n")
    return time.perf_counter() - t0


def flight_job(spec: FlightSpec, shared: dict[str, Any]) -> dict[str, Any]:
    """Fly (unless cached), replay (unless reused), score: one flight's result."""
    from sitl.score import read_truth

    d = Path(shared["out"]) / "flights" / spec.name
    cached = _cached_flight(d, spec)
    fly_s = None if cached else fly(spec, d)
    replay_s = replay(d, shared["replay_args"], shared["reuse_replays"])
    try:
        summary = json.loads((d / "replay_summary.json").read_text())
        first = float((summary.get("estimator") or {}).get("first_sample_boot_s") or 0.0)
        table = read_jsonl_rows(d / "replay.jsonl", first)
        sums = score_flight(table, read_truth(d / "truth.csv"))
    except (OSError, ValueError, KeyError, TypeError) as exc:  # a damaged cache file
        raise CalibrationError(f"cannot score {d}: {type(exc).__name__}: {exc}") from None
    a = sums["all"]
    valid_t = table.time_s[table.valid]

    def hit2(tag: str) -> float:  # pooled ±2σ coverage of the flight
        n = float(a[f"n_{tag}"].sum())
        return float(a[f"hit2_{tag}"].sum()) / n if n else math.nan

    return {
        **asdict(spec), "name": spec.name, "flown": not cached, "fly_wall_s": fly_s,
        "replay_wall_s": replay_s,
        "rows": int(a["rows"]), "valid_fraction": float(a["valid_fraction"]),
        "first_valid_s": float(valid_t[0]) if valid_t.size else None, "has_total_sigma": table.has_total,
        "hrms_all_mps": math.sqrt(float(a["sh2"] / a["n_h"])) if a["n_h"] else math.nan,
        "pooled_2sigma_total": hit2("t"), "pooled_2sigma_parametric": hit2("p"),
        "sums": sums,
    }  # fmt: skip


# ---------------------------------------------------------------------------- report


def _git() -> str:
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}  # read-only: no index refresh
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=REPO, env=env,
                              capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, env=env,
                               capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" (with uncommitted changes)" if dirty else "")


def _level_table(summary: dict[str, Any], subset: str) -> list[str]:
    lines = [
        "| Level | Flights | Valid rows (of flight time) | Component | RMS error m/s | Mean total σ m/s "
        "| ±1σ | ±2σ | NEES | Parametric σ m/s | Param. ±1σ | Param. ±2σ |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for lv, g in summary["levels"].items():
        s = g[subset]
        t, p, rms = s["total"], s["parametric"], s["rms_error_mps"]
        for i, c in enumerate((*COMPONENTS, "pooled")):
            head = f"| {lv} | {g['flights']} | {fmt_est(g['valid_fraction'], 2)} " if i == 0 else "| | | "
            pooled = c == "pooled"
            r = rms["H"] if pooled else rms[c]
            nees = fmt_est(t["nees"][c], 2) + (f" (3-D {fmt_est(t['nees_3d'], 2)})" if pooled else "")
            sig = "" if pooled else fmt_est(t["mean_sigma_mps"][c])
            psig = "" if pooled else fmt_est(p["mean_sigma_mps"][c], 4)
            lines.append(
                f"{head}| {'pooled (RMS: horizontal)' if pooled else c} | {fmt_est(r)} | {sig} "
                f"| {fmt_est(t['coverage_1sigma'][c])} | {fmt_est(t['coverage_2sigma'][c])} | {nees} "
                f"| {psig} | {fmt_est(p['coverage_1sigma'][c])} | {fmt_est(p['coverage_2sigma'][c])} |"
            )
    return lines


def _scenario_table(summary: dict[str, Any]) -> list[str]:
    lines = ["| Scenario | Level | Flights | Valid rows | Horizontal RMS m/s (all valid rows) "
             "| Pooled ±2σ (total) | Pooled ±2σ (parametric) | Horizontal RMS m/s (≥ 20 s) |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for sc, per in summary["by_scenario"].items():
        for lv, g in per.items():
            lines.append(
                f"| {sc} | {lv} | {g['flights']} | {fmt_est(g['valid_fraction'], 2)} "
                f"| {fmt_est(g['all']['rms_error_mps']['H'])} "
                f"| {fmt_est(g['all']['total']['coverage_2sigma']['pooled'])} "
                f"| {fmt_est(g['all']['parametric']['coverage_2sigma']['pooled'])} "
                f"| {fmt_est(g['settled']['rms_error_mps']['H'])} |"
            )  # fmt: skip
    return lines


def _terms_lines(t: dict[str, Any] | None) -> list[str]:
    """The report's line on the total covariance's empirical terms (onboard/error_cov.py)."""
    if not t:
        return []
    fit = f" ({t['fit']})" if t.get("fit") else ""
    return [f"Empirical terms of the total covariance, from the {t['source']}{fit}: "
            f"a_h {t['floor_h_mps']:g}, "
            f"b_h {t['floor_h_per_turb']:g}, a_v {t['floor_v_mps']:g} m/s, b_v {t['floor_v_per_turb']:g}, "
            f"κ_h {t['transient_inflation_h']:g}, κ_v {t['transient_inflation_v']:g}.", ""]  # fmt: skip


def report_markdown(rep: dict[str, Any]) -> str:
    """calibration.md from calibration.json's dict."""
    m, summary, goals = rep["meta"], rep["summary"], rep["goals"]
    extra = "".join(" " + shlex.quote(x) for x in m["replay_args"])
    jsb = m.get("engine", "windgpc") == "jsbsim"
    title = f", JSBSim {Path(str(m['aircraft'])).name}" if jsb else ""
    model = (f"flown by JSBSim's {m['aircraft']} (its own model, θ not drawn; {m['turbulence_model']} "
             "turbulence)" if jsb else "θ drawn from Table 5")  # fmt: skip
    out = [
        f"# Calibration of the total error covariance (issue #14{title})",
        "",
        f"Created {m['created_utc']} on {m['machine']}, git {m['git']}; {m['flights']} sitl flights "
        f"({', '.join(m['scenarios'])} × {', '.join(m['levels'])} × {m['seeds']} "
        f"seed{'s' * (m['seeds'] != 1)}, {m['duration_s']:g} s each, "
        f"{model}, mean wind 2-8 m/s from a random direction), replayed with "
        f"`python -m onboard replay TLOG --jsonl F --summary-json S{extra}`"
        f"{'' if m['replay_args'] else ' (the default gain)'}; truth low-passed at "
        f"{m['lowpass_hz']:g} Hz (the gain's cutoff). This run: {m['flown']} flown, "
        f"{m['replayed']} replayed, wall time {m['wall_s']:.0f} s.",
        "",
        *_terms_lines(m.get("uncertainty_terms")),
        "Every valid row from the first one (no settling cut). Error = estimate − the truth's low-passed "
        "wind. Total σ = sqrt of `cov_total`'s diagonal (n/a: the rows carry none); parametric σ = "
        "sqrt(var_n, var_e, var_d), the gPC part alone. Coverage: the fraction of rows with |error| ≤ kσ "
        "(a calibrated Gaussian: 0.683 at ±1σ, 0.954 at ±2σ). NEES: the mean of error²/σ² (1 when "
        "calibrated); 3-D: eᵀΣ⁻¹e/3 with "
        f"the full `cov_total`. Each figure ± its standard error, a bootstrap over flights "
        f"({m['bootstrap']} resamples; rows within a flight are correlated).",
        "",
        "## Every valid row",
        "",
        *_level_table(summary, "all"),
        "",
        "## Rows ≥ 20 s into their valid run (the README's earlier subset), for comparison",
        "",
        *_level_table(summary, "settled"),
        "",
        "## Goals (total σ, every valid row)",
        "",
        "A pooled coverage goal passes when its window and the estimate ± 2 SE overlap; the component "
        "floor (none below 0.85), the RMS and the valid-row goals compare the estimate itself.",
        "",
        "| Level | Goal | Value | Verdict |",
        "|---|---|---|---|",
        *[f"| {lv} | {g['goal']} | {g['value']} | {g['verdict']} |" for lv, gs in goals.items() for g in gs],
        "",
        "## Per scenario",
        "",
        *_scenario_table(summary),
        "",
        "![reliability diagram](reliability.png)",
        "",
        "`reliability.png`: expected coverage of the central interval ±Φ⁻¹((1+p)/2)σ against the observed "
        f"one at p = {', '.join(f'{p:g}' for p in RELIABILITY_LEVELS)}, pooled over N, E, D, per turbulence "
        "level (solid: total σ; dashed: parametric σ; bars: ± 2 SE).",
        "",
    ]
    return "\n".join(out)


def reliability_png(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0), dpi=120)
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, label="calibrated")
    colors = dict(zip(TURBULENCE_LEVELS, ("tab:blue", "tab:green", "tab:orange", "tab:red")))
    any_total = False
    for lv, g in summary["levels"].items():
        for tag, style in (("total", "-"), ("parametric", "--")):
            rel = g["all"][tag]["reliability"]
            y = np.array([o["est"] for o in rel["observed"]], dtype=float)  # None (JSON) -> NaN
            if not np.isfinite(y).any():
                continue
            any_total |= tag == "total"
            se = np.array([o["se"] for o in rel["observed"]], dtype=float)
            ax.errorbar(rel["expected"], y, yerr=2 * np.nan_to_num(se), ls=style, marker="o", ms=3,
                        capsize=2, color=colors.get(lv), label=f"{lv} ({tag} σ)")  # fmt: skip
    ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="expected coverage", ylabel="observed coverage",
           title="Reliability, every valid row" + ("" if any_total else " (total σ: n/a)"))  # fmt: skip
    ax.grid(alpha=0.3)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _json_ready(x: Any) -> Any:
    from study.report import json_safe

    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, dict):
        return {str(k): _json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_ready(v) for v in x]
    return json_safe(x)


# ---------------------------------------------------------------------------- command line


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:
        self.exit(2, f"calibration: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bench/calibration.py", description=__doc__.split("\n\n")[0],
                epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument(
        "--seeds",
        type=int,
        default=None,
        metavar="N",
        help="flights per (scenario, level) (default 10; --quick: 1)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds per flight (default 180; --quick: 60)",
    )
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma separated, of passes, box")
    p.add_argument("--engine", choices=ENGINES, default="windgpc",
                   help="flight model: windgpc (the MTD, θ from Table 5; default) or jsbsim")  # fmt: skip
    p.add_argument("--aircraft", default=None, metavar="NAME|DIR",
                   help=f"with --engine jsbsim: {', '.join(SHIPPED_AIRCRAFT)} (default Rascal110) or a "
                   "JSBSim aircraft directory (then give the gain in --replay-args)")  # fmt: skip
    p.add_argument("--turbulence-model", choices=TURBULENCE_MODELS, default=None,
                   help="with --engine jsbsim: JSBSim's Milspec Dryden (jsbsim, default) or sitl's "
                   "frozen field")  # fmt: skip
    p.add_argument(
        "--levels",
        default=",".join(TURBULENCE_LEVELS),
        help="turbulence levels, comma separated, of none, light, moderate, severe",
    )
    p.add_argument(
        "--seed-base",
        type=int,
        default=1000,
        metavar="B",
        help="sitl seed of flight i is B + i; the winds are drawn from (B, scenario, level, i)",
    )
    p.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="output directory and flight cache (default out/calibration; with --engine jsbsim "
        "out/calibration_jsbsim_<name>)",
    )
    p.add_argument(
        "--executor",
        choices=("pool", "serial", "dask"),
        default="pool",
        help="where the flights run: a forked process pool (default), this process, or Dask "
        "(study/executors.py)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="pool processes (default min(cpu count, 8)); with --executor dask and --scheduler "
        "local: Dask workers (default 2)",
    )
    p.add_argument(
        "--scheduler",
        default="local",
        metavar="ADDRESS",
        help="with --executor dask: a scheduler address (tcp://HOST:8786; its workers must see "
        "--out and this checkout) or 'local' (a LocalCluster on 127.0.0.1, the default)",
    )
    p.add_argument(
        "--replay-args",
        default="",
        metavar="ARGS",
        help="extra arguments for `python -m onboard replay`, one shell-quoted string (write it with '=' "
        "when it starts with '-': --replay-args=\"--gain g.npz\"; e.g. "
        '"--gain g.npz" or "--config c.toml"); not --jsonl or --summary-json (the '
        "bench's own)",
    )
    p.add_argument(
        "--reuse-replays",
        action="store_true",
        help="keep the cached replays made with the same --replay-args (default: re-run every "
        "replay, the runtime changes while it is tuned)",
    )
    p.add_argument(
        "--bootstrap",
        type=int,
        default=2000,
        metavar="B",
        help="bootstrap resamples over flights for the standard errors (>= 1000, default 2000)",
    )
    p.add_argument(
        "--bootstrap-seed",
        type=int,
        default=0,
        metavar="S",
        help="seed of the bootstrap's Generator (default 0)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run: 1 seed, 60 s flights (explicit --seeds / --duration win)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _check_replay_args(text: str) -> tuple[list[str], str | None]:
    """The extra replay arguments (shlex), checked by onboard's own parser; and their --gain."""
    from onboard.cli import build_parser as onboard_parser

    try:
        extra = shlex.split(text)
    except ValueError as exc:
        raise UsageError(f"--replay-args: {exc}") from None
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            ns = onboard_parser().parse_args(["replay", "flight.tlog", *extra])
    except SystemExit:
        msg = " ".join(err.getvalue().split()) or "rejected by python -m onboard replay"
        raise UsageError(f"--replay-args: {msg}") from None
    for k in OWNED_REPLAY_OPTIONS:
        if getattr(ns, k, None) is not None:
            raise UsageError(f"--replay-args may not set --{k.replace('_', '-')} "
                             "(the bench writes it)")  # fmt: skip
    return extra, ns.gain


def terms_in_use(extra: Sequence[str], gain: str | None) -> dict[str, Any]:
    """The total covariance's empirical terms the replays use (UncertaintyConfig.for_gain: the
    replay gain's own, its --config's keys over them, else the MTD's defaults), where they came
    from (``source``) and, for a gain's own, its fit (``fit``: the gain's record)."""
    from onboard.cli import build_parser as onboard_parser
    from onboard.cli import load_gain
    from onboard.config import estimator_config, load_config
    from onboard.error_cov import GAIN_TERMS_KEY
    from onboard.errors import OnboardError

    ns = onboard_parser().parse_args(["replay", "flight.tlog", *extra])
    try:
        g = load_gain(gain)
        u = estimator_config(load_config(ns.config).estimator).uncertainty.for_gain(g)
    except OnboardError as exc:
        raise UsageError(f"--replay-args: {exc}") from None
    own = g.extra.get(GAIN_TERMS_KEY)
    fit = own.get("source") if isinstance(own, dict) else None
    return {**u.terms(), "source": u.terms_source, "fit": fit}


def _lowpass_hz(gain: str | None) -> float:
    """The low-pass cutoff the replay gain was synthesised with (synth_config.augment)."""
    from onboard.cli import load_gain
    from onboard.errors import OnboardError

    try:
        g = load_gain(gain)
        return float(g.extra["synth_config"]["augment"]["lowpass_cutoff_hz"])
    except OnboardError as exc:
        raise UsageError(f"--replay-args --gain: {exc}") from None
    except (KeyError, TypeError, ValueError):
        raise UsageError("the gain file does not record lowpass_cutoff_hz "
                         "(synth_config.augment)") from None  # fmt: skip


def _choices(text: str, allowed: Sequence[str], what: str) -> list[str]:
    v = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in v if x not in allowed]
    if not v or bad:
        got = ", ".join(bad) or "empty"
        raise UsageError(f"--{what}: {got} not of {', '.join(allowed)}")
    return list(dict.fromkeys(v))


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    a = build_parser().parse_args(argv)
    a.seeds = a.seeds if a.seeds is not None else (1 if a.quick else 10)
    a.duration = a.duration if a.duration is not None else (60.0 if a.quick else 180.0)
    if a.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {a.seeds}")
    if not (math.isfinite(a.duration) and 10.0 <= a.duration <= 3600.0):
        raise UsageError(f"--duration must be in 10..3600 s, got {a.duration:g}")
    if a.bootstrap < 1000:
        raise UsageError(f"--bootstrap must be >= 1000, got {a.bootstrap}")
    if a.workers is not None and a.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {a.workers}")
    a.scenarios = _choices(a.scenarios, SCENARIOS, "scenarios")
    a.levels = _choices(a.levels, TURBULENCE_LEVELS, "levels")
    _engine_args(a)
    a.replay_extra, gain = _check_replay_args(a.replay_args)
    if a.engine == "jsbsim" and gain is None:
        gain = _shipped_gain(a.aircraft)
        a.replay_extra = [*a.replay_extra, "--gain", gain]
    a.lowpass_hz = _lowpass_hz(gain)
    a.terms = terms_in_use(a.replay_extra, gain)
    return a


def _engine_args(a: argparse.Namespace) -> None:
    """--engine, --aircraft, --turbulence-model and the default --out, checked and filled in."""
    if a.engine == "windgpc":
        if a.aircraft is not None or a.turbulence_model is not None:
            raise UsageError("--aircraft and --turbulence-model need --engine jsbsim")
        a.out = a.out or str(REPO / "out" / "calibration")
        return
    a.aircraft = a.aircraft or SHIPPED_AIRCRAFT[0]
    a.turbulence_model = a.turbulence_model or TURBULENCE_MODELS[0]
    if a.aircraft not in SHIPPED_AIRCRAFT and not Path(a.aircraft).is_dir():
        raise UsageError(f"--aircraft {a.aircraft!r}: not a shipped aircraft ({', '.join(SHIPPED_AIRCRAFT)}) "
                         "nor a directory")  # fmt: skip
    a.out = a.out or str(REPO / "out" / f"calibration_jsbsim_{Path(a.aircraft).name.lower()}")


def _shipped_gain(aircraft: str) -> str:
    """The gain shipped for a JSBSim aircraft: onboard/data/<name>_gpc_va.npz."""
    g = REPO / "onboard" / "data" / f"{Path(aircraft).name.lower()}_gpc_va.npz"
    if not g.is_file():
        raise UsageError(f"no shipped gain for --aircraft {aircraft!r} ({g}): give one with "
                         '--replay-args="--gain G.npz"')  # fmt: skip
    return str(g)


def _machine() -> str:
    return (f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, "
            f"python {platform.python_version()}")  # fmt: skip


def _runner(a: argparse.Namespace) -> Any:
    """The Dask runner of ``--executor dask`` (None otherwise); UsageError if it cannot connect."""
    if a.executor != "dask":
        return None
    from study.errors import SchedulerError
    from study.executors import connect_scheduler

    try:
        return connect_scheduler(a.scheduler, a.workers)
    except SchedulerError as exc:
        raise UsageError(f"{exc}") from None


def run_flights(job: Any, specs: Sequence[Any], shared: dict[str, Any], a: argparse.Namespace, runner: Any,
                name: str) -> list[Any] | None:  # fmt: skip
    """``job`` of every spec on the study's executors (``--executor``, ``--workers``), with a
    progress bar unless ``--no-progress``; None after printing the one-line reason of a
    CalibrationError (a flight or a replay failed). The runner is closed."""
    from study.executors import run_jobs

    bar = None
    if not a.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), desc="flights", unit="flight")
    try:
        tick = (lambda _r: bar.update(1)) if bar is not None else None
        return run_jobs(job, specs, shared, workers=1 if a.executor == "serial" else a.workers,
                        runner=runner, on_result=tick)  # fmt: skip
    except CalibrationError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return None
    finally:
        if bar is not None:
            bar.close()
        if runner is not None:
            runner.close()


def run(a: argparse.Namespace) -> int:
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create --out {out}: {exc.strerror or exc}") from None
    specs = flight_specs(a.scenarios, a.levels, a.seeds, a.seed_base, a.duration, a.lowpass_hz,
                         a.engine, a.aircraft, a.turbulence_model)  # fmt: skip
    runner = _runner(a)
    model = "" if a.engine == "windgpc" else f"JSBSim {a.aircraft} ({a.turbulence_model} turbulence), "
    print(f"calibration: {model}{len(specs)} flights of {a.duration:g} s ({', '.join(a.scenarios)} × "
          f"{', '.join(a.levels)} × {a.seeds}), truth low-pass {a.lowpass_hz:g} Hz, executor {a.executor}, "
          f"out {out}", flush=True)  # fmt: skip
    shared = {"out": str(out.resolve()), "replay_args": tuple(a.replay_extra),
              "reuse_replays": a.reuse_replays}  # fmt: skip
    t0 = time.perf_counter()
    results = run_flights(flight_job, specs, shared, a, runner, "calibration")
    if results is None:
        return 3
    wall = time.perf_counter() - t0
    summary = summarize_calibration(results, np.random.default_rng(a.bootstrap_seed), a.bootstrap)
    goals = evaluate_goals(summary)
    flown = [r for r in results if r["flown"]]
    replayed = [r for r in results if r["replay_wall_s"] is not None]
    meta = {
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": _machine(),
        "git": _git(),
        "engine": a.engine, "aircraft": a.aircraft, "turbulence_model": a.turbulence_model,
        "flights": len(results), "scenarios": a.scenarios, "levels": a.levels, "seeds": a.seeds,
        "seed_base": a.seed_base, "duration_s": a.duration, "lowpass_hz": a.lowpass_hz,
        "replay_args": a.replay_extra, "bootstrap": a.bootstrap, "bootstrap_seed": a.bootstrap_seed,
        "executor": a.executor if runner is None else f"dask {a.scheduler}", "wall_s": wall,
        "flown": len(flown),
        "mean_fly_wall_s": float(np.mean([r["fly_wall_s"] for r in flown])) if flown else None,
        "replayed": len(replayed),
        "mean_replay_wall_s": float(np.mean([r["replay_wall_s"] for r in replayed])) if replayed else None,
        "total_sigma_in_rows": any(r["has_total_sigma"] for r in results),
        "uncertainty_terms": a.terms,
    }  # fmt: skip
    per_flight = list(results)  # with each flight's sums (study.calibration.flight_sums): re-summarizable
    rep = _json_ready({"format": "windgpc-calibration/1", "meta": meta, "summary": summary, "goals": goals,
                       "flights": per_flight})  # fmt: skip
    (out / "calibration.json").write_text(json.dumps(rep, indent=1, allow_nan=False) + "\n")
    md = report_markdown(rep)
    (out / "calibration.md").write_text(md)
    reliability_png(rep["summary"], out / "reliability.png")
    verdicts = [g["verdict"] for gs in goals.values() for g in gs]
    print(md.split("\n## Per scenario")[0].split("## Every valid row", 1)[1].strip())
    print(f"calibration: {verdicts.count('pass')} goals pass, {verdicts.count('FAIL')} fail, "
          f"{verdicts.count('n/a')} n/a; {len(flown)} flown, {len(replayed)} replayed, wall {wall:.0f} s; "
          f"{out}/calibration.md, calibration.json, reliability.png")  # fmt: skip
    return 0 if verdicts and all(v == "pass" for v in verdicts) else 1


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return run(parse_args(argv))
    except UsageError as exc:
        print(f"calibration: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("calibration: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
