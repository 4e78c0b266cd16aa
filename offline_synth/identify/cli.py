"""``python -m offline_synth identify``: its argument parser and handler."""

from __future__ import annotations

import argparse
import shlex
import sys

EPILOG = """\
What it fits (offline_synth/identify/): the pitch, roll and yaw moment equations in the frequency
domain (0.1-2 Hz by default) over the maneuver windows found in the inputs, with the measured
specific force standing in for alpha and beta (so the gusts drop out), a servo model (lag, delay,
backlash) from the fits' likelihood, bias-compensated for the sensors' noise, sigmas corrected for
coloured residuals; the side force against the kinematic sideslip (GNSS velocity minus the log's
wind, instrumental variables: CYb, beta's scale, so Clb and Cnb too); the lift constant from the
flight path's alpha (CZ0 or CL0); the axial force balance (CX0 or CD0, and the thrust's scale,
written into the propulsion's ct0 / ct). Identified: Cma, Cmq, Cmde, Clb, Clp, Clda, Cnb, Cnr,
Cnda, Cndr, CYb, CZ0, CX0 (and Clr, Cldr, Cnp, Cmad where the base declares them), each only when
the flight's sigma is below the base's. Kept at the base's mean and sigma, with the reason: the
other force derivatives (CZa, the CX alpha terms, the CY rate and control terms) and the
moments' constants.

Logs: .tlog (SERVO_OUTPUT_RAW at >= 50 Hz, better 100 Hz; HIGHRES_IMU; ATTITUDE; LOCAL_POSITION_NED;
VFR_HUD) or .ulg; fly docs/identification-flight.md's sequence.

Exit status: 0 written; 2 bad usage, a log that cannot be used (the message says what is
missing: excitation, airspeed, actuator outputs, too short) or an output that cannot be written.

Example:
  python -m sitl fly --scenario identify --params sampled --turbulence light --seed 1 \\
      --duration 300 --tlog id.tlog
  python -m offline_synth identify id.tlog --out mine.toml --report mine.json
  python -m offline_synth synth --airframe mine.toml --out mine_gpc.npz
"""


def add_identify(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "identify",
        help="identify an airframe's coefficients, with sigmas, from flight logs (issue #16)",
        description="Read flight logs (.tlog or .ulg) with excitation maneuvers through the runtime's "
        "decoders, fit the airframe's coefficients (moment and side-force equations, steady balances) "
        "and write "
        "an airframe TOML (the base's, with the identified coefficients' means and sigmas) that "
        "`synth` takes unchanged.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "logs", nargs="+", metavar="LOG", help="flight logs (.tlog, .ulg); several are fitted together"
    )
    p.add_argument(
        "--base",
        metavar="AIRFRAME",
        help="airframe TOML giving mass, inertia, geometry, propulsion, actuator map and every "
        "coefficient not identified (default: the built-in MTD)",
    )
    p.add_argument("--out", required=True, metavar="F.toml", help="identified airframe file to write")
    p.add_argument("--report", metavar="F.json", help="also write the fit's report (JSON)")
    p.add_argument(
        "--band", default="0.1,2.0", metavar="FMIN,FMAX", help="frequency band in Hz (default 0.1,2.0)"
    )
    p.add_argument(
        "--servo",
        metavar="LAG[,DELAY[,BACKLASH]]",
        help="the surfaces' first-order lag and pure delay in seconds and their backlash in rad, e.g. "
        "0.04,0.005,0 (default: estimated from the logs)",
    )
    p.add_argument("--progress", action="store_true", help="say what it is doing on stderr")
    p.set_defaults(handler=cmd_identify)


def cmd_identify(args: argparse.Namespace) -> int:
    from offline_synth.airframe import load_airframe
    from offline_synth.errors import ConfigError
    from offline_synth.identify.equations import ServoModel
    from offline_synth.identify.output import summary_text, write_outputs
    from offline_synth.identify.run import IdentifyConfig, identify

    try:
        fmin, fmax = (float(x) for x in args.band.split(","))
    except ValueError:
        raise ConfigError(f"--band {args.band!r}: expected FMIN,FMAX in Hz, e.g. 0.1,2.0") from None
    if not 0.0 < fmin < fmax <= 10.0:
        raise ConfigError(f"--band {args.band!r}: needs 0 < FMIN < FMAX <= 10 Hz")
    servo = None
    if args.servo is not None:
        try:
            v = [float(x) for x in args.servo.split(",")]
            if len(v) not in (1, 2, 3):
                raise ValueError
        except ValueError:
            raise ConfigError(f"--servo {args.servo!r}: expected LAG[,DELAY[,BACKLASH]]") from None
        if not all(0.0 <= x <= 0.5 for x in v):
            raise ConfigError(
                f"--servo {args.servo!r}: lag, delay (s) and backlash (rad) must be within 0..0.5"
            )
        servo = ServoModel(*v)
    base = load_airframe(args.base)
    cfg = IdentifyConfig(f_min_hz=fmin, f_max_hz=fmax, servo=servo)

    def progress(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    result = identify(args.logs, base, cfg, progress if args.progress else None)
    opts = [
        *args.logs,
        *(["--base", args.base] if args.base else []),
        "--out",
        args.out,
        *(["--report", args.report] if args.report else []),
        "--band",
        args.band,
        *(["--servo", args.servo] if args.servo is not None else []),
    ]
    command = "python -m offline_synth identify " + " ".join(shlex.quote(a) for a in opts)
    write_outputs(result, args.out, args.report, command)
    print(summary_text(result))
    print(f"wrote {args.out}" + (f" and {args.report}" if args.report else ""))
    return 0
