"""Command line of offline_synth. Every user error is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from offline_synth.errors import WindGpcSynthError

Handler = Callable[[argparse.Namespace], int]


def _cmd_linearize(args: argparse.Namespace) -> int:
    from offline_synth.airframe import load_airframe
    from offline_synth.linearize import linearize
    from offline_synth.report import report_dict, report_text

    af = load_airframe(args.airframe)
    lin = linearize(af)
    if args.json:
        print(json.dumps(report_dict(af, lin), indent=2))
    else:
        print(report_text(af, lin))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m offline_synth",
        description="Offline part of windgpc: airframe model, trim, linearization with parameter "
        "uncertainty, gPC Galerkin system, H-infinity gain synthesis and studies.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser(
        "linearize",
        help="trim and linearize the airframe; print every uncertain A entry (Table 3 layout)",
        description="Trim the airframe for straight and level flight, linearize (Eq. 16) and "
        "print the mean, sigma and CV of every A entry that the uncertain aerodynamic "
        "coefficients move (Eq. 25-26), next to the paper's Table 3.",
    )
    p.add_argument("--airframe", metavar="FILE", help="airframe TOML (default: built-in MTD)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(handler=_cmd_linearize)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except WindGpcSynthError as exc:
        print(f"offline_synth: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("offline_synth: interrupted", file=sys.stderr)
        return 130
