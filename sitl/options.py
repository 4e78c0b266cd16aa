"""The flight options shared by `python -m sitl fly` and `python -m sitl demo`.

Both subcommands take the same flight options and turn them into a `FlightConfig` with the
same checks; the code lives here, apart from the two commands, so that sitl/cli.py (which
builds the parser and dispatches) and sitl/demo.py (which runs the demo) both import it and
neither imports the other's internals. Every user error raises `SitlError`; sitl/cli.py
prints it as one line `sitl: error: ...` and exits 2.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

from sitl.errors import SitlError
from sitl.faults import FAULT_HELP, parse_faults
from sitl.scenario import ENGINES, PARAM_MODES, SCENARIOS, TURBULENCE_MODELS, FlightConfig, message_ids
from sitl.wind import TURBULENCE_LEVELS

# `--wind -3,5,0`: argparse would take "-3,5,0" for an option; a value that looks like a
# number list is glued to its option ("--wind=-3,5,0") before parsing.
_NUMLIST = re.compile(r"^-\d")
_VALUE_OPTIONS = ("--wind", "--wind-drift", "--seed", "--duration")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise `SitlError` (one line, exit 2) instead of exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise SitlError(message)


def glue_negative_values(argv: Sequence[str]) -> list[str]:
    """`--wind -3,5,0` -> `--wind=-3,5,0`, so argparse does not read the value as an option."""
    out: list[str] = []
    i = 0
    args = list(argv)
    while i < len(args):
        a = args[i]
        if a in _VALUE_OPTIONS and i + 1 < len(args) and _NUMLIST.match(args[i + 1]):
            out.append(f"{a}={args[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _vector3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E,D in m/s, got {text!r}") from None
    if len(vals) != 3 or not all(abs(v) < 1e3 for v in vals):
        raise argparse.ArgumentTypeError(f"expected three finite numbers N,E,D, got {text!r}")
    return vals  # type: ignore[return-value]


def _udp(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad port in {text!r}") from None
    if not 0 < p < 65536:
        raise argparse.ArgumentTypeError(f"port out of range in {text!r}")
    return host, p


def _writable(path: str | None, what: str) -> None:
    if path is None:
        return
    p = Path(path).expanduser()
    parent = p.resolve().parent
    if p.is_dir():
        raise SitlError(f"{what} path {path} is a directory")
    if not parent.is_dir():
        raise SitlError(f"cannot write {what} {path}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise SitlError(f"cannot write {what} {path}: permission denied")


def add_flight_options(p: argparse.ArgumentParser, *, duration: float) -> None:
    """The options of one flight, common to `fly` and `demo` (`duration`: its default, s)."""
    p.add_argument("--scenario", default="passes", help=f"one of {', '.join(SCENARIOS)}")
    p.add_argument("--seed", type=int, default=1, help="seeds theta draw, turbulence, noise")
    p.add_argument("--duration", type=float, default=duration, help="simulated seconds")
    p.add_argument("--tlog", default=None, help="write a .tlog of every MAVLink frame sent")
    p.add_argument("--truth", default=None, help="truth CSV (JSON sidecar beside it)")
    p.add_argument("--truth-rate", type=float, default=50.0, help="truth rows per second")
    p.add_argument(
        "--udp",
        type=_udp,
        default=None,
        metavar="HOST:PORT",
        help="stream MAVLink 2 over UDP to HOST:PORT (PX4 onboard: 127.0.0.1:14540)",
    )
    p.add_argument(
        "--udp-bind",
        type=_udp,
        default=("127.0.0.1", 0),
        metavar="HOST:PORT",
        help="local address of the UDP socket (default 127.0.0.1, any free port)",
    )
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="with --realtime: pace at X times real time (e.g. 10 for a quick live demo)")
    p.add_argument("--turbulence", default="moderate", help=", ".join(TURBULENCE_LEVELS))
    p.add_argument(
        "--wind",
        type=_vector3,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="mean wind NED (m/s), e.g. --wind 3,-2,0 or --wind=-3,5,0",
    )
    p.add_argument(
        "--wind-drift",
        type=_vector3,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="mean wind drift NED (m/s per s)",
    )
    p.add_argument(
        "--lowpass-hz", type=float, default=0.05, help="cutoff of the truth's low-passed wind (first order)"
    )
    p.add_argument("--params", default="nominal", help="nominal | sampled (Table 5 draw)")
    p.add_argument("--airframe", default=None, help="airframe TOML (default: shipped MTD)")
    p.add_argument(
        "--engine", default="windgpc", choices=ENGINES,
        help="flight model: windgpc (the shared nonlinear model of --airframe, default) or jsbsim "
        "(a JSBSim aircraft, --aircraft; needs windgpc[jsbsim]): trimmed by flying, the same "
        "autopilot, streams, tlog and truth",
    )  # fmt: skip
    p.add_argument(
        "--aircraft", default=None, metavar="NAME|DIR",
        help="with --engine jsbsim: a shipped aircraft (Rascal110, default; Talon) or a JSBSim "
        "aircraft directory DIR holding DIR/<name>.xml",
    )  # fmt: skip
    p.add_argument(
        "--turbulence-model", default="jsbsim", choices=TURBULENCE_MODELS,
        help="with --engine jsbsim: whose turbulence at the --turbulence level: jsbsim (its Milspec "
        "Dryden, with rotational components; default) or sitl (sitl's frozen Dryden field)",
    )  # fmt: skip
    p.add_argument("--fault", action="append", default=[], metavar="KIND@T[:ARGS]", help=FAULT_HELP)


def config_from_args(a: argparse.Namespace) -> FlightConfig:
    """Check the parsed flight options and build the `FlightConfig` (raises `SitlError`)."""
    if a.scenario not in SCENARIOS:
        raise SitlError(f"unknown scenario {a.scenario!r} (choose from {', '.join(SCENARIOS)})")
    if a.turbulence not in TURBULENCE_LEVELS:
        raise SitlError(f"unknown turbulence {a.turbulence!r} (choose from {', '.join(TURBULENCE_LEVELS)})")
    if a.params not in PARAM_MODES:
        raise SitlError(f"--params must be nominal or sampled, got {a.params!r}")
    if not (a.speed > 0 and math.isfinite(a.speed)):
        raise SitlError(f"--speed must be > 0, got {a.speed:g}")
    if not a.duration > 0:
        raise SitlError(f"--duration must be > 0 s, got {a.duration:g}")
    if a.engine == "jsbsim":
        if a.params != "nominal" or a.airframe is not None:
            raise SitlError("--engine jsbsim flies its JSBSim model as it is: --params sampled and "
                            "--airframe are for --engine windgpc")  # fmt: skip
        from offline_synth.jsbsim.model import jsbsim_available, resolve_aircraft

        resolve_aircraft(a.aircraft or "Rascal110")  # a bad name or directory: one line, exit 2
        if not jsbsim_available():
            raise SitlError("--engine jsbsim needs JSBSim: pip install 'windgpc[jsbsim]'")
    elif a.aircraft is not None or a.turbulence_model != "jsbsim":
        raise SitlError("--aircraft and --turbulence-model need --engine jsbsim")
    _writable(a.tlog, "tlog")
    _writable(a.truth, "truth")
    if a.truth:
        _writable(str(Path(a.truth).with_suffix(".json")), "truth sidecar")
    return FlightConfig(
        scenario=a.scenario,
        seed=a.seed,
        duration_s=a.duration,
        turbulence=a.turbulence,
        wind_ned_mps=a.wind,
        wind_drift_ned_mps2=a.wind_drift,
        lowpass_cutoff_hz=a.lowpass_hz,
        params=a.params,
        airframe_path=a.airframe,
        tlog_path=a.tlog,
        truth_path=a.truth,
        truth_rate_hz=a.truth_rate,
        udp_target=a.udp,
        udp_bind=a.udp_bind,
        realtime=a.realtime,
        speed=a.speed,
        faults=parse_faults(a.fault, message_ids()),
        engine=a.engine,
        aircraft=(a.aircraft or "Rascal110") if a.engine == "jsbsim" else None,
        turbulence_model=a.turbulence_model,
    )
