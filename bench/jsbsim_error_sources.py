#!/usr/bin/env python3
"""Where a JSBSim aircraft's wind error comes from (issue #15): the same flight flown with one of
JSBSim's effects taken away at a time, each flight replayed with one or more gains.

Variants (`--variants`; each a copy of the shipped aircraft directory with one edit, flown with
`python -m sitl fly --engine jsbsim --aircraft COPY`, or a sitl option):

  jsbsim             the shipped model in JSBSim's Milspec turbulence (translational and rotational)
  no-rotation        the model's aerodynamics read the body rates velocities/{p,q,r}-rad_sec instead
                     of the aero rates velocities/{p,q,r}-aero-rad_sec (= body rates less JSBSim's
                     turbulence rates p_g, q_g, r_g, FGAuxiliary): the rotational turbulence no
                     longer reaches the forces and moments. The translational gust is JSBSim's
                     same draw (same seed; its generator draws the same numbers each step)
  pitch-rotation     only q_g reaches the aerodynamics
  roll-yaw-rotation  only p_g and r_g
  no-hysteresis      every actuator's hysteresis_width 0 (its lag, delay and limits kept)
  sitl-turbulence    sitl's frozen Dryden field (translational only; --turbulence-model sitl)

Each flight: `--scenario passes --seed S --turbulence T --wind W --duration D`, unpaced, into a
tlog and truth (low-pass at the first gain's cutoff); each replay `python -m onboard replay TLOG
--gain G [--replay-args]`; scored as issue #15's acceptance (sitl.score: every valid row against
the low-passed truth) with the error split along and across the track (e2e_accuracy's
diagnostic, every valid row). Flights are cached in --out-dir (re-flown unless --reuse).

    .venv/bin/python bench/jsbsim_error_sources.py [--aircraft Rascal110] [--seeds 1]
        [--turbulence moderate,none] [--variants all] [--gains G1_va.npz,G2_va.npz]
        [--replay-args="--config c.toml"] [--jobs 2] [--reuse]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.e2e_accuracy import along_cross_rms, gain_cutoff_hz  # noqa: E402
from sitl.score import read_estimates, read_truth, score  # noqa: E402

PY = sys.executable
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
SHIPPED = ("Rascal110", "Talon")
_RATE = r"velocities/([{axes}])-aero-rad_sec"
#: variant -> (edits: [(file glob, regex, replacement)], sitl turbulence model)
VARIANTS: dict[str, tuple[tuple[tuple[str, str, str], ...], str]] = {
    "jsbsim": ((), "jsbsim"),
    "no-rotation": ((("*.xml", _RATE.format(axes="pqr"), r"velocities/\1-rad_sec"),), "jsbsim"),
    "pitch-rotation": ((("*.xml", _RATE.format(axes="pr"), r"velocities/\1-rad_sec"),), "jsbsim"),
    "roll-yaw-rotation": ((("*.xml", _RATE.format(axes="q"), r"velocities/\1-rad_sec"),), "jsbsim"),
    "no-hysteresis": (
        (("*.xml", r"<hysteresis_width>[^<]*</hysteresis_width>", "<hysteresis_width>0</hysteresis_width>"),),
        "jsbsim",
    ),
    "sitl-turbulence": ((), "sitl"),
}


class SourcesError(Exception):
    """A flight or replay failed, or a variant cannot be made: one line (exit 3)."""


@dataclass(frozen=True)
class Row:
    variant: str
    seed: int
    turbulence: str
    gain: str
    hrms_all_mps: float
    along_mps: float
    cross_mps: float
    coverage2_ne: tuple[float, float]
    valid_fraction: float

    def line(self) -> str:
        c = self.coverage2_ne
        cov = "n/a" if math.isnan(c[0]) else f"{c[0]:.2f}, {c[1]:.2f}"
        return (
            f"| {self.variant} | {self.seed} | {self.turbulence} | {self.gain} | {self.hrms_all_mps:.3f} "
            f"| {self.along_mps:.3f}, {self.cross_mps:.3f} | {cov} | {self.valid_fraction:.2f} |"
        )


HEAD = (
    "| variant | seed | turbulence | gain | horizontal RMS, all valid rows (m/s) | along, cross (m/s) "
    "| ±2σ N, E | valid rows |\n|---|---|---|---|---|---|---|---|"
)


def variant_aircraft(name: str, variant: str, root: Path) -> str:
    """The --aircraft argument of a variant: the shipped name, or an edited copy under root."""
    from offline_synth.jsbsim.model import resolve_aircraft

    edits, _ = VARIANTS[variant]
    if not edits:
        return name
    src = resolve_aircraft(name)
    dst = root / "aircraft" / variant / src.name
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    for glob, pattern, repl in edits:
        n = 0
        for f in sorted(dst.rglob(glob)):
            text = f.read_text()
            new, k = re.subn(pattern, repl, text)
            if k:
                f.write_text(new)
                n += k
        if n == 0:
            raise SourcesError(f"variant {variant}: {name}'s files have no {pattern!r} to edit")
    return str(dst)


def _run(cmd: list[str], what: str) -> None:
    r = subprocess.run(cmd, cwd=REPO, env=ENV, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise SourcesError(f"{what} exited {r.returncode}: {tail}")


def fly(a: argparse.Namespace, variant: str, seed: int, level: str, cutoff_hz: float) -> Path:
    d = Path(a.out_dir) / "flights" / f"{variant}-s{seed}-{level}"
    if a.reuse and (d / "flight.tlog").is_file() and (d / "truth.csv").is_file():
        return d
    d.mkdir(parents=True, exist_ok=True)
    aircraft = a.aircraft_of[variant]
    _run(
        [
            PY,
            "-m",
            "sitl",
            "fly",
            "--scenario",
            "passes",
            "--engine",
            "jsbsim",
            "--aircraft",
            aircraft,
            "--turbulence-model",
            VARIANTS[variant][1],
            "--seed",
            str(seed),
            "--turbulence",
            level,
            f"--wind={a.wind}",
            "--duration",
            str(a.duration),
            "--lowpass-hz",
            repr(cutoff_hz),
            "--tlog",
            str(d / "flight.tlog"),
            "--truth",
            str(d / "truth.csv"),
        ],
        f"sitl fly {d.name}",
    )
    return d


def replay_score(d: Path, gain: str, extra: list[str], variant: str, seed: int, level: str) -> Row:
    o = d / f"replay-{_label(gain).replace('/', '-')}"
    o.mkdir(exist_ok=True)
    _run(
        [
            PY,
            "-m",
            "onboard",
            "replay",
            str(d / "flight.tlog"),
            "--out",
            str(o / "replay.csv"),
            "--summary-json",
            str(o / "replay.json"),
            "--gain",
            gain,
            *extra,
        ],
        f"onboard replay {d.name}",
    )
    summary = json.loads((o / "replay.json").read_text())
    first = float((summary.get("estimator") or {}).get("first_sample_boot_s") or 0.0)
    est, tr = read_estimates(o / "replay.csv"), read_truth(d / "truth.csv")
    sc = score(est, tr, first)
    along, cross = along_cross_rms(est, tr, first, settle_s=0.0)  # every valid row
    return Row(
        variant,
        seed,
        level,
        _label(gain),
        sc.hrms_all_vs_lowpass_mps,
        along,
        cross,
        (sc.coverage2_all_ned[0], sc.coverage2_all_ned[1]),
        sc.valid_rows / max(sc.rows, 1),
    )


def _label(gain: str) -> str:
    """A gain's name in the table: its directory and file names (two gains may share a name)."""
    g = Path(gain)
    return f"{g.parent.name}/{g.name}"


def _list(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="bench/jsbsim_error_sources.py",
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--aircraft", default="Rascal110", choices=SHIPPED)
    p.add_argument("--seeds", default="1", help="comma separated sitl seeds")
    p.add_argument(
        "--turbulence", default="moderate", help="comma separated, of none, light, moderate, severe"
    )
    p.add_argument("--variants", default="all", help=f"comma separated, of {', '.join(VARIANTS)}; or all")
    p.add_argument(
        "--gains",
        default=None,
        help="comma separated gain files (default the aircraft's shipped "
        "onboard/data/<name>_gpc_va.npz); the first one's cutoff low-passes the truth",
    )
    p.add_argument(
        "--replay-args",
        default="",
        metavar="ARGS",
        help='extra arguments of every replay, one shell-quoted string (--replay-args="--config c.toml")',
    )
    p.add_argument("--duration", type=float, default=240.0, help="simulated seconds per flight")
    p.add_argument("--wind", default="3,-2,0", help="mean wind N,E,D (m/s)")
    p.add_argument("--out-dir", default=None, help="default out/jsbsim_error_sources_<name>")
    p.add_argument("--jobs", type=int, default=2, help="flights at once")
    p.add_argument("--reuse", action="store_true", help="reuse the flights already in --out-dir")
    a = p.parse_args(argv)
    a.variant_list = list(VARIANTS) if a.variants.strip() == "all" else _list(a.variants)
    bad = [v for v in a.variant_list if v not in VARIANTS]
    levels = _list(a.turbulence)
    bad_lv = [x for x in levels if x not in ("none", "light", "moderate", "severe")]
    if bad or not a.variant_list:
        p.error(f"--variants: {', '.join(bad) or 'empty'} not of {', '.join(VARIANTS)}")
    if bad_lv or not levels:
        p.error(f"--turbulence: {', '.join(bad_lv) or 'empty'} not of none, light, moderate, severe")
    try:
        a.seed_list = [int(s) for s in _list(a.seeds)]
        a.replay_extra = shlex.split(a.replay_args)
    except ValueError as exc:
        p.error(f"--seeds / --replay-args: {exc}")
    a.levels = levels
    gains = (
        _list(a.gains) if a.gains else [str(REPO / "onboard" / "data" / f"{a.aircraft.lower()}_gpc_va.npz")]
    )
    missing = [g for g in gains if not Path(g).is_file()]
    if missing:
        p.error(f"--gains: no such file {missing[0]}")
    a.gain_list = [str(Path(g).resolve()) for g in gains]
    a.out_dir = a.out_dir or str(REPO / "out" / f"jsbsim_error_sources_{a.aircraft.lower()}")
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    cutoff = gain_cutoff_hz(a.gain_list[0])
    cases = [(v, s, lv) for v in a.variant_list for s in a.seed_list for lv in a.levels]
    try:  # the edited copies, once each before the flights (jobs share them)
        a.aircraft_of = {v: variant_aircraft(a.aircraft, v, Path(a.out_dir)) for v in a.variant_list}
    except (SourcesError, OSError) as exc:
        print(f"error sources: error: {exc}", file=sys.stderr)
        return 3

    def job(case: tuple[str, int, str]) -> list[Row]:
        d = fly(a, *case, cutoff)
        return [replay_score(d, g, a.replay_extra, *case) for g in a.gain_list]

    print(
        f"error sources: {a.aircraft}, {len(cases)} flights of {a.duration:g} s, wind {a.wind}, "
        f"gains {', '.join(Path(g).name for g in a.gain_list)}, out {a.out_dir}",
        flush=True,
    )
    print(HEAD, flush=True)
    lines = [HEAD]
    try:
        with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as ex:
            for rows in ex.map(job, cases):
                for r in rows:
                    print(r.line(), flush=True)
                    lines.append(r.line())
    except SourcesError as exc:
        print(f"error sources: error: {exc}", file=sys.stderr)
        return 3
    (Path(a.out_dir) / "error_sources.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
