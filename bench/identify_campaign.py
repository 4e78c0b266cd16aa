#!/usr/bin/env python3
"""Acceptance bench of issue #16: identification of the airframe from one flight log.

Longer than 700 lines because it holds the issue's three acceptance parts (the campaign, end to
end, JSBSim) and their tables in one command, as the other acceptance benches do.

Three parts, each from sitl flights kept in --work (a re-run reuses a flight whose files exist):

1. Campaign (`--flights N`, default 20; sitl seeds --seed-base .. +N-1, default 2000-2019, apart
   from the 900-904 and 1000-1099 of the other benches): `python -m sitl fly --scenario identify
   --params sampled --turbulence light --seed S --duration 300`, θ drawn from Table 5 (the truth
   sidecar's "theta"), then `python -m offline_synth identify flight.tlog [--base B] --out F.toml
   --report F.json`. Per coefficient, with e = estimate − truth and σ the reported sigma (for a
   coefficient the flight did not identify: the base mean and base σ it kept), over the flights
   that identified it (and over all flights):
   - coverage = fraction of flights with |e| <= 2σ; goal >= 0.90 pooled over every
     (coefficient, flight) pair;
   - sigma ratio = median σ / std(e) (sample std, ddof 1); goal within [0.5, 2] for each
     coefficient identified in >= 3 flights (the table also shows median σ / RMS(e) about zero,
     which counts a bias in the spread: the σ claims |e|, not only its scatter);
   - median relative error = median |e| / |truth|; goal <= 0.10 on CZa, Cma, Cmq, Cmde, Clp,
     Clda, Cnb, Cnr, Cndr and CYb, judged over all flights on the identified file's value (the
     estimate, or the base value it kept: the table says which).
2. End to end (`--e2e K`, default 5): the first K draws. sitl draws θ from the seed alone
   (sitl/scenario.py: SeedSequence(seed).spawn(3)[0], whatever the scenario), so a `passes` flight
   with the same --seed flies the same θ: the bench checks that both sidecars' "theta" are equal.
   Cruise: --scenario passes, moderate turbulence, --wind 3,-2,0, 240 s, truth low-passed at the
   gain's cutoff. Three gains from the same `python -m offline_synth synth` command (the options
   are read from the shipped onboard/data/mtd_gpc_va.npz's synth_config, so each gain is made the
   way the shipped one was): one from the identified TOML; the goal's reference, the true θ's
   file with the identified file's σ (its [coefficients] means replaced by θ: only the means
   differ, so the comparison is what identify's error in the means does to the estimate); and,
   beside it, the true θ with the base's σ (Table 5's: a gain's parametric variance follows its
   file's σ, so this one's coverage is the prior's, not the truth's). Each replays the cruise tlog
   (`python -m onboard replay --gain G --fallback-gain none`) and is scored by sitl/score.py:
   horizontal RMS of every valid row against the low-passed truth, and the ±2σ coverage of the
   total covariance, N and E. Goals, per draw: |RMS(identified) / RMS(true θ) − 1| <= 0.20 and
   |coverage(identified) − coverage(true θ)| <= 0.05 for N and for E.
3. JSBSim (`--jsbsim Rascal110`, off by default; no goal: a report): one identify flight with
   `--engine jsbsim --aircraft A --turbulence light` (seed --jsbsim-seed), identified with
   `--base offline_synth/data/airframes/<a>.toml`; both files' trims (offline_synth.trim); 3 JSBSim
   cruise flights (moderate, the same wind, 240 s) replayed with each file's gain, synthesized
   with the shipped <a>_gpc_va.npz's recipe, and with the shipped gain itself.

Outputs: the markdown tables on stdout and in WORK/identify_campaign.md; every number in
--json-out (default WORK/identify_campaign.json). Identifications, syntheses and replays are
redone on every run unless --reuse (flights are always reused). Exit status: 0 every goal met,
1 a goal failed or could not be evaluated (a flight, identification or synthesis failed: its
one-line reason is printed), 2 bad usage.

    .venv/bin/python bench/identify_campaign.py --work /tmp/idc           # 20 flights, 5 e2e
    .venv/bin/python bench/identify_campaign.py --work /tmp/idc --jsbsim Rascal110 --jobs 2
    .venv/bin/python bench/identify_campaign.py --work /tmp/idc --fly-only  # the flights only
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from numpy.typing import ArrayLike  # noqa: E402

PY = sys.executable
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
KEY_COEFFICIENTS = ("CZa", "Cma", "Cmq", "Cmde", "Clp", "Clda", "Cnb", "Cnr", "Cndr", "CYb")  # issue #16
COVERAGE_GOAL = 0.90  # issue #16: truth within ±2σ in >= 90 % of (coefficient, flight) pairs
SIGMA_RATIO_GOAL = (0.5, 2.0)  # issue #16: reported σ within a factor 2 of the spread of the errors
SIGMA_RATIO_MIN_FLIGHTS = 3  # a spread from fewer identified flights is not judged
REL_ERR_GOAL = 0.10  # issue #16: median relative error on KEY_COEFFICIENTS
E2E_RMS_GOAL = 0.20  # issue #16: RMS(identified) within 20 % of RMS(true θ)
E2E_COVERAGE_GOAL = 0.05  # issue #16: ±2σ coverage within 0.05 of the true θ's
OTHER_BENCH_SEEDS = (range(900, 905), range(1000, 1100))  # e2e_accuracy, calibration
REPORT_FORMATS = ("windgpc-identify-report/1", "windgpc-identify-report/2")  # /2 adds axial, thrust_scale
MTD_GAIN = REPO / "onboard" / "data" / "mtd_gpc_va.npz"
CRUISE_WIND = "3,-2,0"


class CommandError(Exception):
    """A subprocess failed: one line."""


class UsageError(Exception):
    """A bad argument: one line (exit 2)."""


# ---------------------------------------------------------------- statistics (pure)


def coverage(err: ArrayLike, sigma: ArrayLike, k: float = 2.0) -> float:
    """Fraction of |err| <= k σ; NaN when empty."""
    e, s = np.abs(np.asarray(err, float)), np.asarray(sigma, float)
    return float(np.mean(e <= k * s)) if e.size else math.nan


def sigma_ratio(sigma: ArrayLike, err: ArrayLike) -> float:
    """median(σ) / std(err) (sample std, ddof 1); NaN with fewer than 2 errors or 0 / 0."""
    s, e = np.asarray(sigma, float), np.asarray(err, float)
    if e.size < 2:
        return math.nan
    sd, med = float(np.std(e, ddof=1)), float(np.median(s))
    if sd == 0.0:
        return math.nan if med == 0.0 else math.inf
    return med / sd


def rms_ratio(sigma: ArrayLike, err: ArrayLike) -> float:
    """median(σ) / RMS(err) about zero (a bias counts in the spread); NaN without errors."""
    s, e = np.asarray(sigma, float), np.asarray(err, float)
    if e.size == 0 or not np.any(e):
        return math.nan
    return float(np.median(s) / np.sqrt(np.mean(e**2)))


def median_rel_error(est: ArrayLike, truth: ArrayLike) -> float:
    """median |est − truth| / |truth|; NaN when empty."""
    x, t = np.asarray(est, float), np.asarray(truth, float)
    if not x.size:
        return math.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.median(np.abs(x - t) / np.abs(t)))


@dataclass(frozen=True)
class Pair:
    """One (coefficient, flight): the report's entry and the truth."""

    name: str
    seed: int
    estimate: float
    sigma: float
    truth: float
    identified: bool
    base_sigma: float


@dataclass(frozen=True)
class CoefficientStats:
    name: str
    flights: int
    identified: int
    median_rel_err_identified: float
    median_rel_err_all: float
    coverage_identified: float
    coverage_all: float
    sigma_ratio_identified: float
    sigma_rms_ratio_identified: float  # median σ / RMS(e) about zero: the bias counted in the spread
    median_sigma_identified: float
    err_std_identified: float
    err_mean_identified: float
    base_sigma: float
    rel_err_goal: str  # pass | FAIL (median_rel_err_all, the file's value) | - (not a key coefficient)
    sigma_ratio_goal: str  # pass | FAIL | n/a (identified in < 3 flights) | - (never identified)


def coefficient_stats(name: str, pairs: Sequence[Pair]) -> CoefficientStats:
    """The statistics of one coefficient over its pairs (one per flight) and its goals."""
    ids = [p for p in pairs if p.identified]

    def arr(ps: Sequence[Pair], f: Callable[[Pair], float]) -> np.ndarray:
        return np.array([f(p) for p in ps], float)

    e_id = arr(ids, lambda p: p.estimate - p.truth)
    e_all = arr(pairs, lambda p: p.estimate - p.truth)
    rel_id = median_rel_error(arr(ids, lambda p: p.estimate), arr(ids, lambda p: p.truth))
    rel_all = median_rel_error(arr(pairs, lambda p: p.estimate), arr(pairs, lambda p: p.truth))
    ratio = sigma_ratio(arr(ids, lambda p: p.sigma), e_id)
    if name not in KEY_COEFFICIENTS:
        rel_goal = "-"
    else:  # on the identified file's value, whether identified or kept from the base
        rel_goal = "pass" if rel_all <= REL_ERR_GOAL else "FAIL"
    if not ids:
        ratio_goal = "-"
    elif len(ids) < SIGMA_RATIO_MIN_FLIGHTS:
        ratio_goal = "n/a"
    else:
        ratio_goal = "pass" if SIGMA_RATIO_GOAL[0] <= ratio <= SIGMA_RATIO_GOAL[1] else "FAIL"
    return CoefficientStats(
        name=name,
        flights=len(pairs),
        identified=len(ids),
        median_rel_err_identified=rel_id,
        median_rel_err_all=rel_all,
        coverage_identified=coverage(e_id, arr(ids, lambda p: p.sigma)),
        coverage_all=coverage(e_all, arr(pairs, lambda p: p.sigma)),
        sigma_ratio_identified=ratio,
        sigma_rms_ratio_identified=rms_ratio(arr(ids, lambda p: p.sigma), e_id),
        median_sigma_identified=float(np.median(arr(ids, lambda p: p.sigma))) if ids else math.nan,
        err_std_identified=float(np.std(e_id, ddof=1)) if e_id.size > 1 else math.nan,
        err_mean_identified=float(np.mean(e_id)) if e_id.size else math.nan,
        base_sigma=float(np.median(arr(pairs, lambda p: p.base_sigma))) if pairs else math.nan,
        rel_err_goal=rel_goal,
        sigma_ratio_goal=ratio_goal,
    )


def pooled_coverage(pairs: Sequence[Pair], identified_only: bool = False) -> tuple[float, int]:
    """±2σ coverage over every (coefficient, flight) pair (or the identified ones), and their count."""
    ps = [p for p in pairs if p.identified or not identified_only]
    return coverage([p.estimate - p.truth for p in ps], [p.sigma for p in ps]), len(ps)


def pairs_of(report: dict[str, Any], theta: dict[str, float], seed: int) -> list[Pair]:
    """The pairs of one flight: every reported coefficient that has a true value."""
    if report.get("format") not in REPORT_FORMATS:
        fmt = report.get("format")
        raise ValueError(f"report format {fmt!r}, expected one of {', '.join(REPORT_FORMATS)}")
    out = []
    for name, c in report["coefficients"].items():
        if name in theta:
            out.append(
                Pair(
                    name,
                    seed,
                    float(c["estimate"]),
                    float(c["sigma"]),
                    float(theta[name]),
                    bool(c["identified"]),
                    float(c["base_sigma"]),
                )
            )
    return out


def e2e_verdict(rms_id: float, rms_true: float, cov_id: Sequence[float], cov_true: Sequence[float]) -> bool:
    """Issue #16's end-to-end goals for one draw (N and E coverage each); NaN fails."""
    ok_rms = abs(rms_id / rms_true - 1.0) <= E2E_RMS_GOAL if rms_true > 0 else False
    return bool(
        ok_rms and all(abs(a - b) <= E2E_COVERAGE_GOAL for a, b in zip(cov_id, cov_true, strict=True))
    )


# ---------------------------------------------------------------- airframe files


def with_means(base_text: str, means: dict[str, float]) -> str:
    """The airframe file `base_text` with the `mean` of each named [coefficients] entry replaced
    (stds, families, comments and every other table untouched). Each name must be in the file."""
    lines, section, done = base_text.splitlines(keepends=True), "", set()
    for i, line in enumerate(lines):
        m = re.match(r"\s*\[([^\]]+)\]", line)
        if m:
            section = m.group(1).strip()
            continue
        m = re.match(r"(\s*([A-Za-z0-9_]+)\s*=\s*\{[^}]*?\bmean\s*=\s*)([^,}\s]+)", line)
        if section == "coefficients" and m and m.group(2) in means:
            lines[i] = m.group(1) + repr(float(means[m.group(2)])) + line[m.end(3) :]
            done.add(m.group(2))
    missing = sorted(set(means) - done)
    if missing:
        raise ValueError(f"not in the base file's [coefficients]: {', '.join(missing)}")
    return "".join(lines)


def base_text(base: str | None) -> str:
    if base is None:
        from importlib import resources

        return resources.files("offline_synth").joinpath("data/mtd.toml").read_text()
    return Path(base).read_text()


def trim_summary(path: Path) -> dict[str, float]:
    """The file's straight and level trim (offline_synth.trim at its [trim] airspeed)."""
    from offline_synth.airframe import load_airframe
    from offline_synth.trim import trim

    t = trim(load_airframe(path))
    return {"airspeed_mps": t.airspeed_mps, "alpha_deg": math.degrees(t.alpha_rad), "throttle": float(t.u[0]),
            "elevator_deg": math.degrees(float(t.u[2])), "aileron_deg": math.degrees(float(t.u[1])),
            "rudder_deg": math.degrees(float(t.u[3])), "thrust_N": t.thrust_N}  # fmt: skip


def synth_args(cfg: dict[str, Any]) -> list[str]:
    """`python -m offline_synth synth` options that reproduce a gain's synth_config (the options
    the CLI has; the rest of synth_config are its fixed defaults)."""
    aug = cfg.get("augment", {})
    out = ["--order", str(cfg["order"]), "--family", cfg["family"], "--rate", repr(cfg["rate_hz"]),
           "--method", cfg["method"], "--formulation", cfg["formulation"], "--eps", repr(cfg["eps"]),
           "--gamma-factor", repr(cfg["gamma_factor"]), "--cutoff", repr(aug["lowpass_cutoff_hz"]),
           "--rate-noise", repr(aug["noise_rate_radps"])]  # fmt: skip
    if cfg.get("solver"):
        out += ["--solver", cfg["solver"]]
    if aug.get("measure_airspeed"):
        out += ["--airspeed", "--airspeed-noise", repr(aug["noise_airspeed_mps"])]
    kind = cfg.get("uncertain_kind", "entries")
    if kind == "entries":
        out += ["--uncertain", *(f"{r},{c}" for r, c in cfg["entries"])]
    elif kind == "params":
        out += ["--uncertain-params", ",".join(cfg["params"])]
    else:
        out += ["--nominal"]
    return out


def gain_config(path: Path) -> dict[str, Any]:
    from onboard.cli import load_gain

    return dict(load_gain(str(path)).extra["synth_config"])


# ---------------------------------------------------------------- commands


def run(cmd: Sequence[str], what: str) -> str:
    r = subprocess.run(list(cmd), cwd=REPO, env=ENV, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise CommandError(f"{what} exited {r.returncode}: {tail}")
    return r.stdout


def _same_flight(sidecar: Path, args: Sequence[str]) -> bool:
    """The cached sidecar's config has the scenario, seed, turbulence and duration of `args`."""
    try:
        c = json.loads(sidecar.read_text())["config"]
    except (OSError, ValueError, KeyError):
        return False
    want = dict(zip(args[::2], args[1::2]))
    return (
        c.get("scenario") == want.get("--scenario")
        and str(c.get("seed")) == want.get("--seed")
        and c.get("turbulence") == want.get("--turbulence")
        and c.get("duration_s") == float(want.get("--duration", "nan"))
    )


def fly(d: Path, args: Sequence[str], what: str) -> dict[str, Any]:
    """A sitl flight into d (flight.tlog, truth.csv, truth.json), skipped when they exist; the
    sidecar. Written under .part names and renamed when whole."""
    files = [d / "flight.tlog", d / "truth.csv", d / "truth.json"]
    if not (all(f.exists() for f in files) and _same_flight(files[2], args)):
        d.mkdir(parents=True, exist_ok=True)
        part = [str(d / "flight.part.tlog"), str(d / "truth.part.csv")]
        run([PY, "-m", "sitl", "fly", *args, "--tlog", part[0], "--truth", part[1]], what)
        for f in (files[2], files[1], files[0]):
            f.with_name(f.name.replace(".", ".part.", 1)).replace(f)
    return dict(json.loads((d / "truth.json").read_text()))


def identify(d: Path, base: str | None, reuse: bool) -> dict[str, Any]:
    toml, rep = d / "identified.toml", d / "identify_report.json"
    if not (reuse and toml.exists() and rep.exists()):
        b = ["--base", base] if base else []
        run([PY, "-m", "offline_synth", "identify", str(d / "flight.tlog"), *b, "--out", str(toml),
             "--report", str(rep)], f"identify {d.name}")  # fmt: skip
    return dict(json.loads(rep.read_text()))


def synth(airframe: Path, gain: Path, args: Sequence[str], reuse: bool) -> Path:
    if not (reuse and gain.exists()):
        run(
            [PY, "-m", "offline_synth", "synth", "--airframe", str(airframe), *args, "--out", str(gain)],
            f"synth {airframe.name}",
        )
    return gain


@dataclass(frozen=True)
class Scored:
    gain: str
    hrms_all_mps: float
    coverage2_ne: tuple[float, float]
    valid_rows: int
    rows: int


def replay_score(d: Path, gain: Path, tag: str, reuse: bool, extra: Sequence[str] = ()) -> Scored:
    """Replay d/flight.tlog with the gain (no fallback; `extra`: onboard options), score by sitl/score.py."""
    from sitl.score import read_estimates, read_truth, score

    rows, summ = d / f"replay_{tag}.csv", d / f"replay_{tag}.json"
    if not (reuse and rows.exists() and summ.exists()):
        out = [
            "--gain",
            str(gain),
            "--fallback-gain",
            "none",
            "--out",
            str(rows),
            "--summary-json",
            str(summ),
        ]
        run([PY, "-m", "onboard", "replay", str(d / "flight.tlog"), *out, *extra], f"replay {tag}")
    first = float((json.loads(summ.read_text()).get("estimator") or {}).get("first_sample_boot_s") or 0.0)
    s = score(read_estimates(rows), read_truth(d / "truth.csv"), first)
    cov = (s.coverage2_all_ned[0], s.coverage2_all_ned[1])
    return Scored(str(gain), s.hrms_all_vs_lowpass_mps, cov, s.valid_rows, s.rows)


# ---------------------------------------------------------------- the three parts


def identify_flight(seed: int, a: argparse.Namespace) -> dict[str, Any]:
    d = a.work / "identify" / f"s{seed}"
    args = [
        *"--scenario identify --params sampled --turbulence light --duration 300".split(),
        "--seed",
        str(seed),
    ]
    side = fly(d, args, f"sitl fly identify seed {seed}")
    if a.fly_only:
        return {"seed": seed, "theta": side["theta"]}
    return {"seed": seed, "theta": side["theta"], "report": identify(d, a.base, a.reuse), "dir": str(d)}


def cruise_args(seed: int, lowpass_hz: float, engine: list[str]) -> list[str]:
    return [*"--scenario passes --turbulence moderate --duration 240 --wind".split(), CRUISE_WIND, *engine,
            "--seed", str(seed), "--lowpass-hz", repr(lowpass_hz)]  # fmt: skip


def e2e_draw(flight: dict[str, Any], a: argparse.Namespace) -> dict[str, Any]:
    seed = flight["seed"]
    d = a.work / "cruise" / f"s{seed}"
    side = fly(d, cruise_args(seed, a.lowpass_hz, ["--params", "sampled"]), f"sitl fly cruise seed {seed}")
    if side["theta"] != flight["theta"]:
        raise CommandError(f"cruise seed {seed}: its θ differs from the identify flight's (sitl's draw)")
    if a.fly_only:
        return {"seed": seed}
    true_toml = d / "true_theta.toml"
    true_toml.write_text(with_means(base_text(a.base), flight["theta"]))
    ident = Path(flight["dir"]) / "identified.toml"
    # the goal's reference: the true means with the identified file's sigmas (only the means differ)
    same_toml = d / "true_theta_identified_sigma.toml"
    same_toml.write_text(with_means(ident.read_text(encoding="utf-8"), flight["theta"]))
    g_true = synth(true_toml, d / "gain_true_va.npz", a.synth_args, a.reuse)
    g_same = synth(same_toml, d / "gain_true_idsigma_va.npz", a.synth_args, a.reuse)
    g_id = synth(ident, d / "gain_identified_va.npz", a.synth_args, a.reuse)
    st, si = replay_score(d, g_true, "true", a.reuse), replay_score(d, g_id, "identified", a.reuse)
    ss = replay_score(d, g_same, "true_idsigma", a.reuse)
    ok = e2e_verdict(si.hrms_all_mps, ss.hrms_all_mps, si.coverage2_ne, ss.coverage2_ne)
    ok_base = e2e_verdict(si.hrms_all_mps, st.hrms_all_mps, si.coverage2_ne, st.coverage2_ne)
    return {"seed": seed, "true": asdict(st), "true_identified_sigma": asdict(ss), "identified": asdict(si),
            "ok": ok, "ok_vs_base_sigma": ok_base}  # fmt: skip


def jsbsim_part(a: argparse.Namespace) -> dict[str, Any]:
    name = a.jsbsim
    base = REPO / "offline_synth" / "data" / "airframes" / f"{name.lower()}.toml"
    shipped_gain = REPO / "onboard" / "data" / f"{name.lower()}_gpc_va.npz"
    cfg = gain_config(shipped_gain)
    lp = float(cfg["augment"]["lowpass_cutoff_hz"])
    eng = ["--engine", "jsbsim", "--aircraft", name]
    tm = a.jsbsim_turbulence_model
    w = a.work / (f"jsbsim_{name.lower()}" + ("" if tm == "jsbsim" else f"_{tm}"))
    d = w / f"identify_s{a.jsbsim_seed}"
    args = [
        *"--scenario identify --turbulence light --duration 300".split(),
        *eng,
        "--turbulence-model",
        tm,
        "--seed",
        str(a.jsbsim_seed),
    ]
    fly(d, args, f"sitl fly jsbsim identify seed {a.jsbsim_seed}")
    cruises = [w / f"cruise_s{a.jsbsim_seed + 1 + i}" for i in range(3)]
    for i, c in enumerate(cruises):
        fly(c, cruise_args(a.jsbsim_seed + 1 + i, lp, eng), f"sitl fly jsbsim cruise {c.name}")
    if a.fly_only:
        return {"aircraft": name}
    report = identify(d, str(base), a.reuse)
    ident = d / "identified.toml"
    sa = synth_args(cfg)
    gains = {"identified": synth(ident, w / "gain_identified_va.npz", sa, a.reuse),
             "from_jsbsim": synth(base, w / "gain_from_jsbsim_va.npz", sa, a.reuse),
             "shipped_gain": shipped_gain}  # fmt: skip
    ro = ["--consistency-report-only"]  # a fresh gain has no fitted consistency_bounds (see the table's note)
    flights = [{"flight": c.name, **{k: asdict(replay_score(c, g, k, a.reuse, ro)) for k, g in gains.items()}}
               for c in cruises]  # fmt: skip
    return {"aircraft": name, "base": str(base), "synth_args": sa, "report": report, "flights": flights,
            "trim": {"identified": trim_summary(ident), "from_jsbsim": trim_summary(base)}}  # fmt: skip


# ---------------------------------------------------------------- tables


def _f(x: float, nd: int = 3) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{nd}f}"


def campaign_table(stats: Sequence[CoefficientStats]) -> list[str]:
    lines = [
        "| Coefficient | Identified (flights) | Median rel. error identified / all "
        "| ±2σ coverage identified / all | Sigma ratio (median σ / std e) | median σ / RMS e "
        "| Median σ / base σ | Goals |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in stats:
        ident = f"{s.identified}/{s.flights}" + (" (kept base value)" if s.identified == 0 else "")
        if s.identified == 0:
            goals = "kept base" + (f": rel. error {s.rel_err_goal}" if s.rel_err_goal != "-" else "")
        else:
            parts = [f"rel. error {s.rel_err_goal}"] if s.rel_err_goal != "-" else []
            few = " (< 3 flights)" if s.sigma_ratio_goal == "n/a" else ""
            parts.append(f"σ ratio {s.sigma_ratio_goal}{few}")
            goals = ", ".join(parts)
        key = "**" if s.name in KEY_COEFFICIENTS else ""
        rel = f"{_f(s.median_rel_err_identified)} / {_f(s.median_rel_err_all)}"
        lines.append(
            f"| {key}{s.name}{key} | {ident} | {rel} "
            f"| {_f(s.coverage_identified, 2)} / {_f(s.coverage_all, 2)} | {_f(s.sigma_ratio_identified, 2)} "
            f"| {_f(s.sigma_rms_ratio_identified, 2)} "
            f"| {_f(s.median_sigma_identified / s.base_sigma if s.base_sigma else math.nan, 3)} "
            f"| {goals} |"
        )
    return lines


def e2e_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The e2e rows: the goal against the true θ with the identified file's σ ("true θ"); the
    true θ with the base's σ beside it ("true θ, base σ": its parametric variance is the prior's)."""
    lines = [
        "| Draw (seed) | hRMS true θ m/s | hRMS identified m/s | ratio − 1 | ±2σ N,E true θ "
        "| ±2σ N,E identified | Goal | hRMS, ±2σ N,E true θ with the base's σ | Goal vs it | valid rows |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t, i = r.get("true_identified_sigma", r["true"]), r["identified"]
        b = r["true"]
        lines.append(
            f"| {r['seed']} | {_f(t['hrms_all_mps'])} | {_f(i['hrms_all_mps'])} "
            f"| {i['hrms_all_mps'] / t['hrms_all_mps'] - 1:+.3f} "
            f"| {_f(t['coverage2_ne'][0], 2)},{_f(t['coverage2_ne'][1], 2)} "
            f"| {_f(i['coverage2_ne'][0], 2)},{_f(i['coverage2_ne'][1], 2)} "
            f"| {'pass' if r['ok'] else 'FAIL'} "
            f"| {_f(b['hrms_all_mps'])}, {_f(b['coverage2_ne'][0], 2)},{_f(b['coverage2_ne'][1], 2)} "
            f"| {'pass' if r.get('ok_vs_base_sigma', r['ok']) else 'FAIL'} "
            f"| {t['valid_rows']} / {i['valid_rows']} of {t['rows']} |"
        )
    return lines


def jsbsim_tables(j: dict[str, Any]) -> list[str]:
    tr, name = j["trim"], j["aircraft"].lower()
    keys = ("airspeed_mps", "alpha_deg", "throttle", "elevator_deg", "aileron_deg", "rudder_deg", "thrust_N")
    lines = [f"JSBSim {j['aircraft']}: trims (offline_synth.trim)", "", "| File | " + " | ".join(keys) + " |",
             "|---|" + "---|" * len(keys)]  # fmt: skip
    for k in ("from_jsbsim", "identified"):
        lines.append(f"| {k} | " + " | ".join(f"{tr[k][x]:.4g}" for x in keys) + " |")
    lines += ["", "Cruise flights (passes, moderate, wind 3,-2,0, 240 s): from_jsbsim, identified: gains "
              "synthesized with the shipped gain's recipe (no fitted uncertainty_terms, consistency_bounds: "
              "the runtime's defaults, which call their rows a model mismatch); shipped_gain: "
              f"onboard/data/{name}_gpc_va.npz as is. Every replay here: --consistency-report-only.", "",
              "| Cruise flight | Gain | hRMS all valid rows m/s | ±2σ N,E | valid rows |",
              "|---|---|---|---|---|"]  # fmt: skip
    for f in j["flights"]:
        for k in ("from_jsbsim", "identified", "shipped_gain"):
            s, fl = f[k], f["flight"]
            cov = f"{_f(s['coverage2_ne'][0], 2)},{_f(s['coverage2_ne'][1], 2)}"
            lines.append(f"| {fl} | {k} | {_f(s['hrms_all_mps'])} | {cov} | {s['valid_rows']}/{s['rows']} |")
    lines += ["", "| Coefficient | from-jsbsim mean ± σ | identified estimate ± σ | identified |",
              "|---|---|---|---|"]  # fmt: skip
    for n, c in j["report"]["coefficients"].items():
        why = "yes" if c["identified"] else "no: " + str(c.get("reason", ""))
        b, e = f"{c['base_mean']:.4g} ± {c['base_sigma']:.3g}", f"{c['estimate']:.4g} ± {c['sigma']:.3g}"
        lines.append(f"| {n} | {b} | {e} | {why} |")
    return lines


# ---------------------------------------------------------------- main


def json_ready(x: Any) -> Any:
    """NaN and ±inf as null (strict JSON); tuples as lists; paths as strings."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_ready(v) for v in x]
    return str(x) if isinstance(x, Path) else x


def _map(
    f: Callable[[Any], dict[str, Any]], items: Sequence[Any], jobs: int, errors: list[str]
) -> list[dict[str, Any]]:
    """f over items (jobs threads, each running subprocesses); a CommandError is recorded, not raised."""
    out = []
    with ThreadPoolExecutor(max_workers=jobs) as ex:
        for fut in [ex.submit(f, x) for x in items]:
            try:
                out.append(fut.result())
                print(f"identify_campaign: {len(out)}/{len(items)} done", file=sys.stderr, flush=True)
            except (CommandError, OSError, ValueError, KeyError, TypeError) as exc:
                errors.append(str(exc) if isinstance(exc, CommandError) else f"{type(exc).__name__}: {exc}")
                print(f"identify_campaign: error: {errors[-1]}", file=sys.stderr, flush=True)
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench/identify_campaign.py", description=__doc__.split("\n\n")[0],
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add = p.add_argument
    add("--flights", type=int, default=20, metavar="N", help="identification flights (default 20)")
    add(
        "--seed-base", type=int, default=2000, metavar="S", help="sitl seed of flight i: S + i (default 2000)"
    )
    add("--e2e", type=int, default=5, metavar="K", help="end-to-end draws, the first K (default 5; 0: none)")
    add("--base", default=None, metavar="AIRFRAME.toml", help="identify's --base (default: the built-in MTD)")
    add("--jsbsim", default=None, metavar="AIRCRAFT", help="also the JSBSim part on this shipped aircraft")
    add("--jsbsim-seed", type=int, default=2100, metavar="S",
        help="the JSBSim identify flight's seed; its cruise flights S+1..S+3 (default 2100)")  # fmt: skip
    add("--jsbsim-turbulence-model", default="jsbsim", choices=("jsbsim", "sitl"),
        help="the JSBSim identify flight's turbulence: JSBSim's Milspec Dryden with its rotational "
             "components (default) or sitl's translational field, as the MTD campaign's")  # fmt: skip
    add("--jobs", type=int, default=1, help="commands at once (1 or 2; default 1)")
    add("--work", default=None, metavar="DIR", help="flights and outputs (default: a new temp dir)")
    add("--json-out", default=None, metavar="F", help="every number (default WORK/identify_campaign.json)")
    add("--reuse", action="store_true", help="keep identifications, gains and replays already in --work")
    add("--fly-only", action="store_true", help="fly the flights (into --work) and stop")
    return p


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    a = build_parser().parse_args(argv)
    if a.flights < 1:
        raise UsageError(f"--flights must be >= 1, got {a.flights}")
    if not 0 <= a.e2e <= a.flights:
        raise UsageError(f"--e2e must be in 0..--flights ({a.flights}), got {a.e2e}")
    if a.jobs not in (1, 2):
        raise UsageError(f"--jobs must be 1 or 2, got {a.jobs}")
    seeds = range(a.seed_base, a.seed_base + a.flights)
    if any(s in r for r in OTHER_BENCH_SEEDS for s in seeds):
        print(
            "identify_campaign: warning: seeds overlap 900-904 / 1000-1099 (other benches' draws)",
            file=sys.stderr,
        )
    if a.base is not None and not Path(a.base).is_file():
        raise UsageError(f"--base {a.base}: no such file")
    if a.jsbsim is not None:
        for f in (
            REPO / "offline_synth" / "data" / "airframes" / f"{a.jsbsim.lower()}.toml",
            REPO / "onboard" / "data" / f"{a.jsbsim.lower()}_gpc_va.npz",
        ):
            if not f.is_file():
                raise UsageError(f"--jsbsim {a.jsbsim}: no shipped {f.relative_to(REPO)}")
    if not a.fly_only:
        try:
            run([PY, "-m", "offline_synth", "identify", "--help"], "identify --help")
        except CommandError:
            raise UsageError("`python -m offline_synth identify` is not available (use --fly-only)") from None
    try:
        a.work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="identify_campaign_"))
        a.work.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--work {a.work}: {exc.strerror or exc}") from None
    a.work = a.work.resolve()
    a.json_out = Path(a.json_out) if a.json_out else a.work / "identify_campaign.json"
    cfg = gain_config(MTD_GAIN)
    a.synth_args, a.lowpass_hz = synth_args(cfg), float(cfg["augment"]["lowpass_cutoff_hz"])
    return a


def main(argv: Sequence[str] | None = None) -> int:
    try:
        a = parse_args(argv)
    except UsageError as exc:
        print(f"identify_campaign: error: {exc}", file=sys.stderr)
        return 2
    t0, errors = time.perf_counter(), list[str]()
    seeds = list(range(a.seed_base, a.seed_base + a.flights))
    print(f"identify_campaign: {len(seeds)} identify flights, {a.e2e} e2e draws"
          f"{', JSBSim ' + a.jsbsim if a.jsbsim else ''}; work {a.work}", flush=True)  # fmt: skip
    flights = _map(lambda s: identify_flight(s, a), seeds, a.jobs, errors)
    e2e = _map(lambda f: e2e_draw(f, a), flights[: a.e2e], a.jobs, errors)
    jsb = _map(lambda _: jsbsim_part(a), [a.jsbsim], 1, errors) if a.jsbsim else []
    if a.fly_only:
        print(f"identify_campaign: flights in {a.work}; {len(errors)} errors")
        return 1 if errors else 0
    text, out = summarize(flights, e2e, jsb, errors, a)
    out["wall_s"] = time.perf_counter() - t0
    (a.work / "identify_campaign.md").write_text(text)
    a.json_out.write_text(json.dumps(json_ready(out), indent=1, allow_nan=False) + "\n")
    print(text, end="")
    print(f"identify_campaign: wall {out['wall_s']:.0f} s; {a.work}/identify_campaign.md, {a.json_out}")
    return 0 if all(out["goals"].values()) else 1


def summarize(flights: list[dict[str, Any]], e2e: list[dict[str, Any]], jsb: list[dict[str, Any]],
              errors: list[str], a: argparse.Namespace) -> tuple[str, dict[str, Any]]:  # fmt: skip
    """The markdown report and the JSON document (with the goals) of the three parts."""
    seeds = list(range(a.seed_base, a.seed_base + a.flights))
    pairs = [p for f in flights for p in pairs_of(f["report"], f["theta"], f["seed"])]
    names = list(dict.fromkeys(p.name for p in pairs))
    stats = [coefficient_stats(n, [p for p in pairs if p.name == n]) for n in names]
    (cov_all, n_all), (cov_id, n_id) = pooled_coverage(pairs), pooled_coverage(pairs, identified_only=True)
    goals = {"pooled_coverage": cov_all >= COVERAGE_GOAL,
             "sigma_ratio": all(s.sigma_ratio_goal != "FAIL" for s in stats),
             "median_rel_error": all(s.rel_err_goal != "FAIL" for s in stats)
             and all(k in names for k in KEY_COEFFICIENTS),
             "e2e": all(r["ok"] for r in e2e) and len(e2e) == a.e2e,
             "all_flights_done": not errors and len(flights) == a.flights}  # fmt: skip
    kept = [s.name for s in stats if s.identified == 0]
    md = [f"## Identification campaign: {len(flights)} sitl flights (seeds {seeds[0]}-{seeds[-1]}, "
          "identify, light turbulence, 300 s, θ from Table 5)", "", *campaign_table(stats), "",
          f"Pooled ±2σ coverage: {_f(cov_all)} over all {n_all} (coefficient, flight) pairs (goal >= "
          f"{COVERAGE_GOAL}), {_f(cov_id)} over the {n_id} identified pairs. Bold: the ten of the median "
          "relative error goal.",
          f"Never identified (kept their base value and σ in every flight): {', '.join(kept) or 'none'}.",
          ""]  # fmt: skip
    if e2e:
        md += [f"## End to end: {len(e2e)} draws, cruise (passes, moderate, wind {CRUISE_WIND}, 240 s)", "",
               *e2e_table(e2e), ""]  # fmt: skip
    if jsb:
        jt = jsbsim_tables(jsb[0])
        md += ["## " + jt[0], *jt[1:], ""]
    md += ["Goals: " + ", ".join(f"{k} {'pass' if v else 'FAIL'}" for k, v in goals.items())]
    md += [f"Errors: {e}" for e in errors]
    pooled = {"all": cov_all, "all_pairs": n_all, "identified": cov_id, "identified_pairs": n_id}
    out = {"format": "windgpc-identify-campaign/1", "work": str(a.work), "seeds": seeds,
           "synth_args": a.synth_args, "goals": goals, "errors": errors, "pooled_coverage": pooled,
           "coefficients": [asdict(s) for s in stats], "pairs": [asdict(p) for p in pairs], "e2e": e2e,
           "jsbsim": jsb[0] if jsb else None}  # fmt: skip
    return "\n".join(md) + "\n", out


if __name__ == "__main__":
    raise SystemExit(main())
