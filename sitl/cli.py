"""`python -m sitl fly ...` and `python -m sitl demo ...`: the parser and one-line errors.

Every user error (bad option, unknown scenario, negative duration, unwritable path, bad wind
vector) prints one line `sitl: error: ...` on stderr and exits with status 2, no traceback.
The flight options both subcommands share, and their checks, are in sitl/options.py; the
demo's own options and its run are in sitl/demo.py.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict

from offline_synth.errors import WindGpcSynthError
from sitl.demo import add_demo_arguments, run_demo
from sitl.errors import SitlError
from sitl.flight import fly
from sitl.options import Parser, add_flight_options, config_from_args, glue_negative_values


def build_parser() -> argparse.ArgumentParser:
    """`python -m sitl` with its two subcommands, `fly` and `demo`."""
    parser = Parser(prog="python -m sitl", description=(
        "Software-in-the-loop flight of the nonlinear MTD (or, with --engine jsbsim, a JSBSim "
        "aircraft: Rascal110, Talon) in gusty wind, streaming PX4-like MAVLink 2, with the true "
        "wind and states."))  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    f = sub.add_parser("fly", help="fly a scenario; write tlog / truth, stream UDP")
    add_flight_options(f, duration=300.0)
    f.add_argument("--json", action="store_true", help="print the summary as JSON")
    d = sub.add_parser(
        "demo",
        help="end-to-end demo: sitl streams live over UDP loopback into `python -m onboard run`",
        description="Fly the paper's passes (Table 5 draw, moderate turbulence, wind 3,-2,0 m/s) "
        "paced at --speed x real time, streaming MAVLink over UDP loopback into the onboard "
        "runtime, then print the wind error against the truth, rows written and rates seen.",
    )
    add_flight_options(d, duration=240.0)
    add_demo_arguments(d)
    # params: sampled for the windgpc engine, nominal for a JSBSim aircraft (demo.run_demo)
    d.set_defaults(params=None, wind=(3.0, -2.0, 0.0), speed=8.0)
    return parser


def _cmd_fly(a: argparse.Namespace) -> int:
    """Fly the configured scenario and print its summary (one line, or JSON with --json)."""
    cfg = config_from_args(a)
    s = fly(cfg)
    if a.json:
        print(json.dumps(asdict(s), indent=2, default=str))
    else:
        what = f"JSBSim {cfg.aircraft}" if cfg.engine == "jsbsim" else f"theta draws {s.draws}"
        print(
            f"flew {s.scenario} for {s.duration_s:.1f} s in {s.wall_s:.2f} s "
            f"({s.speedup:.1f}x real time); {what}; "
            f"cross-track on straights rms {s.rms_cross_track_straight_m:.2f} m, "
            f"max {s.max_abs_cross_track_straight_m:.2f} m; "
            f"airspeed {s.airspeed_mean_mps:.2f}+-{s.airspeed_std_mps:.2f} m/s"
        )
        if s.faults:
            print("faults: " + ", ".join(f"{k} {v}" for k, v in s.faults.items() if v))
        if cfg.scenario == "identify":
            done = ", ".join(f"{k} {v}" for k, v in s.maneuvers.items()) or "none (no leg long enough)"
            print(f"identification maneuvers completed: {done}")
        for path in (s.tlog_path, s.truth_path, s.sidecar_path):
            if path:
                print(f"wrote {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run `python -m sitl ARGV`; returns the exit status (0, 2 on a user error, 130 on ^C)."""
    args = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        a = parser.parse_args(glue_negative_values(args))
        if a.command == "fly":
            return _cmd_fly(a)
        return run_demo(a)
    except (SitlError, WindGpcSynthError) as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sitl: interrupted", file=sys.stderr)
        return 130
