#!/usr/bin/env python3
"""Fit the model-consistency bounds of a gain from matched training flights (issue #18 item 4).

The bounds of onboard/consistency.py are not χ² quantiles (the windowed NIS of a fixed-gain
filter's correlated innovations is not χ²-distributed, and the error model leaves out what the
total covariance's empirical floor covers): they are fitted here, on flights where the gain IS
the aircraft's, and scored elsewhere (bench/consistency.py, other seeds). The rule: per group,
the largest windowed mean NIS (``nis`` of the JSON lines, version 4, rows with a verdict, i.e.
``nis_ratio`` set) over all the flights, times ``--margin`` (default 1.5), rounded up to two
significant digits; the position group is reported and not judged (``--judge-position`` to fit
it too). The sequential actuator test's bounds (onboard.consistency, per rival map and group):
the largest CUSUM G of the run (``actuator_max_cusum`` of the replay's summary,
``replay_summary.json`` beside its ``replay.jsonl``) over the flights, times ``--cusum-margin``
(default 2.5), at least CUSUM_FLOOR (a group the rival does not reach, whose G stays 0). Why 2.5,
not the windows' 1.5: a CUSUM's largest value over a flight is heavy-tailed (one gusty stretch
pushes it up), so the largest of 24 training flights says little about the next 24. Split the
MTD's 24 training flights in halves at random (2000 splits, 15 rival × group cells that move):
the largest G of the unseen half exceeds 1.5 × the seen half's in 15 % of the cells and splits,
2.0 × in 6.6 %, 2.5 × in 3.5 %, 3.0 × in 1.2 %. (The held-out bench, seeds 1000+, at 1.5:
4 of 24 matched flights flagged, 3.5 % of their time; the largest held-out G was 2.6 × the
training one, the elevator's rival on the airspeed of a severe-turbulence flight.)

The flights are replays made by bench/calibration.py (its ``<out>/flights/*/replay.jsonl``), e.g.
the defaults' training set (the MTD in sitl, θ drawn from Table 5, seeds 900–902)::

    .venv/bin/python bench/calibration.py --seeds 3 --seed-base 900 --out out/consistency_train
    .venv/bin/python bench/consistency_fit.py out/consistency_train

and a JSBSim aircraft's own (its gain on flights JSBSim flies)::

    .venv/bin/python bench/calibration.py --engine jsbsim --aircraft Rascal110 --seeds 3 \\
        --seed-base 900 --out out/consistency_train_rascal110
    .venv/bin/python bench/consistency_fit.py out/consistency_train_rascal110 \\
        --write-gain onboard/data/rascal110_gpc_va.npz

``--write-gain G`` stores the bounds in G's metadata (``extra["consistency_bounds"]``, which the
runtime reads: ConsistencyConfig.for_gain), rewriting G with a new checksum; its arrays and the
rest of its metadata stay as they were. Exit 0; 2 on bad arguments or no usable replay.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from onboard.consistency import (  # noqa: E402
    ACTUATOR_KEYS,
    CUSUM_FLOOR,
    CUSUM_GROUPS,
    GAIN_BOUNDS_KEY,
    GROUP_NAMES,
    ConsistencyConfig,
)

Z_FLOOR = 0.1  # the actuator z bound when every matched window is below it
MIN_WINDOW_S = ConsistencyConfig().min_window_s  # the monitor judges the NIS from this window on


def _f3(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def round_up(x: float, digits: int = 2) -> float:
    """x rounded up to ``digits`` significant digits (42.01 → 43; 3.96 → 4.0)."""
    if not x > 0:
        return x
    e = math.floor(math.log10(x)) - digits + 1
    return round(math.ceil(x / 10**e - 1e-9) * 10**e, 12)


def flight_maxima(path: Path) -> dict[str, float | None]:
    """The largest windowed mean NIS per group over the rows of one replay that have a
    verdict (the window held ``min_window_s``), None for a group never measured; and under
    ``actuators`` the largest z of a decided window over the rival actuator maps."""
    out: dict[str, float | None] = dict.fromkeys((*GROUP_NAMES, *(f"z:{k}" for k in ACTUATOR_KEYS)))
    with path.open() as f:
        for line in f:
            d = json.loads(line)
            if d.get("nis_ratio") is None:
                continue
            # A row can carry a verdict before its window holds min_window_s (the sequential
            # test's, which needs no window); its NIS is not judged then, so it is not fitted.
            judged = float(d.get("nis_window_s") or 0.0) >= MIN_WINDOW_S - 1e-9
            vals = [(g, v) for g, v in (d.get("nis") or {}).items() if g in out and judged]
            vals += [(f"z:{k}", z) for k, z in (d.get("actuator_z") or {}).items()]
            for g, v in vals:
                if v is not None:
                    m = out[g]
                    out[g] = v if m is None else max(m, v)
    return out


def cusum_maxima(summary_path: Path) -> dict[str, float | None]:
    """The run's largest CUSUM G per rival map and group (``c:<rival>:<group>``) from a replay's
    summary JSON; None where the summary has none (no such file, a runtime before the test)."""
    out: dict[str, float | None] = {f"c:{k}:{g}": None for k in ACTUATOR_KEYS for g in CUSUM_GROUPS}
    try:
        con = json.loads(summary_path.read_text())["estimator"]["consistency"]
    except (OSError, ValueError, KeyError, TypeError):
        return out
    mc = con.get("actuator_max_cusum") if isinstance(con, dict) else None
    for k, row in (mc or {}).items():
        for g, v in (row or {}).items():
            if f"c:{k}:{g}" in out and isinstance(v, (int, float)) and math.isfinite(v):
                out[f"c:{k}:{g}"] = float(v)
    return out


def fit(
    replays: Sequence[Path], margin: float, judge_position: bool, cusum_margin: float = 2.5
) -> dict[str, Any]:
    """Per-flight maxima, their maximum, and the bounds (module docstring)."""
    per = {
        str(p.parent.name): {**flight_maxima(p), **cusum_maxima(p.parent / "replay_summary.json")}
        for p in replays
    }
    worst: dict[str, float | None] = {}
    for g in per[next(iter(per))] if per else ():
        vals = [v for m in per.values() if (v := m[g]) is not None]
        worst[g] = max(vals) if vals else None
    bounds: dict[str, float | None] = {}
    for g in GROUP_NAMES:
        w = worst[g]
        bounds[g] = None if w is None or (g == "position" and not judge_position) else round_up(w * margin)
    # the actuator maps' z (onboard.actuator_check): a right map's windows sit near −1, a wrong
    # one's near +1; the bound is margin × the largest matched window, at least Z_FLOOR (a rival
    # must explain the motion better than the map in use to trip)
    z_bounds: dict[str, float | None] = {}
    for k in ACTUATOR_KEYS:
        z = worst[f"z:{k}"]
        z_bounds[k] = Z_FLOOR if z is None or z * margin <= Z_FLOOR else round_up(z * margin)
    # the sequential test's: margin × the largest G, at least CUSUM_FLOOR; none when no summary had it
    c_bounds: dict[str, dict[str, float | None]] | None = None
    if any(worst.get(f"c:{k}:{g}") is not None for k in ACTUATOR_KEYS for g in CUSUM_GROUPS):
        c_bounds = {}
        for k in ACTUATOR_KEYS:
            c_bounds[k] = {}
            for g in CUSUM_GROUPS:
                c = worst.get(f"c:{k}:{g}")
                c_bounds[k][g] = None if c is None else max(CUSUM_FLOOR, round_up(c * cusum_margin))
    return {"flights": per, "max": worst, "margin": margin, "bounds": bounds, "actuator_z_bounds": z_bounds,
            "cusum_margin": cusum_margin, "actuator_cusum_bounds": c_bounds}  # fmt: skip


def write_gain(path: Path, bounds: dict[str, float | None]) -> None:
    from onboard.gain_file import read_gain_file, write_gain_file

    g = read_gain_file(path)
    extra = {**dict(g.extra), GAIN_BOUNDS_KEY: bounds}
    write_gain_file(path, dataclasses.replace(g, extra=extra))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="bench/consistency_fit.py",
        description="Fit the model-consistency bounds (issue #18) from matched training replays: the "
        "largest windowed NIS per group times --margin.",
    )
    ap.add_argument(
        "dirs",
        nargs="+",
        metavar="DIR",
        help="bench/calibration.py output directories (their flights/*/replay.jsonl)",
    )
    ap.add_argument("--margin", type=float, default=1.5, help="bound = margin × the largest window (1.5)")
    ap.add_argument("--cusum-margin", type=float, default=2.5,
                    help="the actuator maps' CUSUM bound = this × the largest G (2.5)")  # fmt: skip
    ap.add_argument("--judge-position", action="store_true", help="fit a bound for the position group too")
    ap.add_argument(
        "--write-gain",
        metavar="GAIN",
        type=Path,
        help="store the bounds in this gain file's metadata (extra['consistency_bounds'])",
    )
    ap.add_argument("--json", metavar="FILE", type=Path, help="also write the fit as JSON")
    a = ap.parse_args(argv)
    if not all(m >= 1.0 and math.isfinite(m) for m in (a.margin, a.cusum_margin)):
        print("consistency_fit: --margin and --cusum-margin must be numbers >= 1", file=sys.stderr)
        return 2
    replays = sorted(p for d in a.dirs for p in Path(d).glob("flights/*/replay.jsonl"))
    if not replays:
        print(f"consistency_fit: no flights/*/replay.jsonl under {', '.join(a.dirs)}", file=sys.stderr)
        return 2
    res = fit(replays, a.margin, a.judge_position, a.cusum_margin)
    if all(res["max"].get(g) is None for g in GROUP_NAMES):
        print(
            "consistency_fit: no row with a verdict (nis_ratio) in the replays: JSON lines "
            "version 4 from `python -m onboard replay --jsonl` is needed",
            file=sys.stderr,
        )
        return 2
    for name, m in res["flights"].items():
        print(f"{name:44s} " + "  ".join(f"{g} {'-' if v is None else f'{v:7.2f}'}" for g, v in m.items()
                                          if not g.startswith("c:")))  # fmt: skip
    print(
        f"largest windows ({len(replays)} flights): "
        + ", ".join(
            f"{g} {'-' if v is None else f'{v:.2f}'}" for g, v in res["max"].items() if not g.startswith("c:")
        )
    )
    print("bounds: " + ", ".join(f"{g} {v}" for g, v in res["bounds"].items()))
    zs = res["actuator_z_bounds"]
    print(
        "actuator maps, largest matched z -> bound: "
        + ", ".join(f"{k} {_f3(res['max'][f'z:{k}'])} -> {b}" for k, b in zs.items())
    )
    cb = res["actuator_cusum_bounds"]
    if cb is None:
        print("actuator maps' sequential test: no replay summary with actuator_max_cusum (not fitted)")
    else:
        per = "; ".join(f"{k} " + " ".join(str(cb[k][g]) for g in CUSUM_GROUPS) for k in ACTUATOR_KEYS)
        print(f"actuator maps' CUSUM bounds ({', '.join(CUSUM_GROUPS)}): {per}")
    print(
        "[estimator] keys: "
        + ", ".join(f"nis_bound_{g} = {0.0 if v is None else v}" for g, v in res["bounds"].items())
    )
    if a.json:
        a.json.write_text(json.dumps(res, indent=1) + "\n")
    if a.write_gain:
        try:
            own: dict[str, Any] = {**res["bounds"], "actuator_z": res["actuator_z_bounds"]}
            if cb is not None:
                own["actuator_cusum"] = cb
            write_gain(a.write_gain, own)
        except Exception as exc:
            print(f"consistency_fit: {a.write_gain}: {exc}", file=sys.stderr)
            return 2
        print(f"wrote the bounds into {a.write_gain} (extra['{GAIN_BOUNDS_KEY}'])")
    return 0


if __name__ == "__main__":
    sys.exit(main())
