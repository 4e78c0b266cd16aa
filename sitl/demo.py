"""`python -m sitl demo`: fly `passes` and print what the truth says.

The lead wires the onboard estimator in here later; until then this flies the scenario
(default 120 s) with the given options and prints the flight summary and the mean of the
true low-passed wind over the straight passes (the quantity an estimate will be compared with).
"""

from __future__ import annotations

import argparse
import csv
import tempfile
from pathlib import Path

import numpy as np

from sitl.cli import config_from_args
from sitl.scenario import fly


def run_demo(args: argparse.Namespace) -> int:
    """Fly the configured scenario (to a temporary truth CSV unless --truth is given)."""
    with tempfile.TemporaryDirectory(prefix="sitl-demo-") as tmp:
        if args.truth is None:
            args.truth = str(Path(tmp) / "truth.csv")
        cfg = config_from_args(args)
        s = fly(cfg)
        with open(cfg.truth_path or args.truth, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r["segment_kind"] == "straight"]
        print(
            f"demo: flew {s.scenario} {s.duration_s:.0f} s at {s.speedup:.1f}x real time, "
            f"{sum(s.messages_sent.values())} MAVLink messages, theta draws {s.draws}"
        )
        if rows:
            lp = np.array([[float(r[f"wind_lowpass_{c}_mps"]) for c in "ned"] for r in rows])
            tot = np.array([[float(r[f"wind_total_{c}_mps"]) for c in "ned"] for r in rows])
            print(
                "demo: true wind on the passes (NED, m/s): low-passed mean "
                + ", ".join(f"{v:+.2f}" for v in lp.mean(axis=0))
                + "; total std "
                + ", ".join(f"{v:.2f}" for v in tot.std(axis=0))
            )
        print(
            f"demo: cross-track on straights rms {s.rms_cross_track_straight_m:.2f} m, "
            f"max {s.max_abs_cross_track_straight_m:.2f} m"
        )
    return 0
