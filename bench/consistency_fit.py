#!/usr/bin/env python3
"""Fit the model-consistency bounds of a gain from matched training flights (issue #18 item 4).

The bounds of onboard/consistency.py are not χ² quantiles (the windowed NIS of a fixed-gain
filter's correlated innovations is not χ²-distributed, and the error model leaves out what the
total covariance's empirical floor covers): they are fitted here, on flights where the gain IS
the aircraft's, and scored elsewhere (bench/consistency.py, other seeds). The rule: per group,
the largest windowed mean NIS (``nis`` of the JSON lines, version 4, rows with a verdict, i.e.
``nis_ratio`` set) over all the flights, times ``--margin`` (default 1.5), rounded up to two
significant digits; the position group is reported and not judged (``--judge-position`` to fit
it too).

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

from onboard.consistency import ACTUATOR_KEYS, GAIN_BOUNDS_KEY, GROUP_NAMES  # noqa: E402

Z_FLOOR = 0.1  # the actuator z bound when every matched window is below it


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
            vals = [(g, v) for g, v in (d.get("nis") or {}).items() if g in out]
            vals += [(f"z:{k}", z) for k, z in (d.get("actuator_z") or {}).items()]
            for g, v in vals:
                if v is not None:
                    m = out[g]
                    out[g] = v if m is None else max(m, v)
    return out


def fit(replays: Sequence[Path], margin: float, judge_position: bool) -> dict[str, Any]:
    """Per-flight maxima, their maximum, and the bounds (module docstring)."""
    per = {str(p.parent.name): flight_maxima(p) for p in replays}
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
    return {"flights": per, "max": worst, "margin": margin, "bounds": bounds, "actuator_z_bounds": z_bounds}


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
    ap.add_argument("--judge-position", action="store_true", help="fit a bound for the position group too")
    ap.add_argument(
        "--write-gain",
        metavar="GAIN",
        type=Path,
        help="store the bounds in this gain file's metadata (extra['consistency_bounds'])",
    )
    ap.add_argument("--json", metavar="FILE", type=Path, help="also write the fit as JSON")
    a = ap.parse_args(argv)
    if not (a.margin >= 1.0 and math.isfinite(a.margin)):
        print("consistency_fit: --margin must be a number >= 1", file=sys.stderr)
        return 2
    replays = sorted(p for d in a.dirs for p in Path(d).glob("flights/*/replay.jsonl"))
    if not replays:
        print(f"consistency_fit: no flights/*/replay.jsonl under {', '.join(a.dirs)}", file=sys.stderr)
        return 2
    res = fit(replays, a.margin, a.judge_position)
    if all(res["max"].get(g) is None for g in GROUP_NAMES):
        print(
            "consistency_fit: no row with a verdict (nis_ratio) in the replays: JSON lines "
            "version 4 from `python -m onboard replay --jsonl` is needed",
            file=sys.stderr,
        )
        return 2
    for name, m in res["flights"].items():
        print(f"{name:44s} " + "  ".join(f"{g} {'-' if v is None else f'{v:7.2f}'}" for g, v in m.items()))
    print(
        f"largest windows ({len(replays)} flights): "
        + ", ".join(f"{g} {'-' if v is None else f'{v:.2f}'}" for g, v in res["max"].items())
    )
    print("bounds: " + ", ".join(f"{g} {v}" for g, v in res["bounds"].items()))
    zs = res["actuator_z_bounds"]
    print(
        "actuator maps, largest matched z -> bound: "
        + ", ".join(f"{k} {_f3(res['max'][f'z:{k}'])} -> {b}" for k, b in zs.items())
    )
    print(
        "[estimator] keys: "
        + ", ".join(f"nis_bound_{g} = {0.0 if v is None else v}" for g, v in res["bounds"].items())
    )
    if a.json:
        a.json.write_text(json.dumps(res, indent=1) + "\n")
    if a.write_gain:
        try:
            write_gain(a.write_gain, {**res["bounds"], "actuator_z": res["actuator_z_bounds"]})
        except Exception as exc:
            print(f"consistency_fit: {a.write_gain}: {exc}", file=sys.stderr)
            return 2
        print(f"wrote the bounds into {a.write_gain} (extra['{GAIN_BOUNDS_KEY}'])")
    return 0


if __name__ == "__main__":
    sys.exit(main())
