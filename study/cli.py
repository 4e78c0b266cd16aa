"""Command line of the study (`python -m study`). Every user error is one line on stderr and
exit status 2: a StudyError of the study, or a WindGpcSynthError of the syntheses it drives."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from offline_synth.errors import WindGpcSynthError
from study.errors import StudyError


def build_parser() -> argparse.ArgumentParser:
    """The options `python -m offline_synth study` took, unchanged."""
    p = argparse.ArgumentParser(
        prog="python -m study",
        description="The paper's study on a flight: Table 4 and Figs. 3, 5-8 (nominal vs gPC "
        "H-infinity). Synthesize the nominal and gPC H-infinity filters (or re-derive given gain "
        "files), run the flight through onboard's front end, Monte Carlo the nominal filter over "
        "xi (Eq. 55) with its gPC analysis as a cross-check, run the gPC filters once, and write "
        "DIR/report.md, DIR/report.json and the PNG figures. See study/__init__.py.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--flight", metavar="LOG", help="a .tlog or .ulg flight log")
    src.add_argument("--sitl", metavar="SCENARIO", help="fly this sitl scenario (passes, box, loiter)")
    p.add_argument("--truth", metavar="CSV", help="with --flight: its sitl truth CSV (mean-wind error)")
    p.add_argument("--seed", type=int, default=1, help="sitl seed and Monte Carlo seed (default 1)")
    p.add_argument("--duration", type=float, default=300.0, help="sitl flight seconds (default 300)")
    p.add_argument("--params", default="sampled", choices=("sampled", "nominal"),
                   help="sitl truth coefficients: a Table 5 draw (default) or nominal")  # fmt: skip
    p.add_argument("--samples", type=int, default=1000, help="Monte Carlo draws (default 1000)")
    unc = p.add_mutually_exclusive_group()
    unc.add_argument("--uncertain", nargs="+", metavar="ROW,COL",
                     help="uncertain A entries, 1-based (default: 7,7 9,7 11,7 as in the paper)")  # fmt: skip
    unc.add_argument("--uncertain-params", metavar="NAMES",
                     help="instead: uncertain Table 5 coefficients, comma separated (e.g. CX0,CZ0,Cm0), "
                     "or 'all' (correlated A and B entries)")  # fmt: skip
    p.add_argument("--order", type=int, default=2, help="gPC order p (default 2)")
    p.add_argument("--solver", default="dense", choices=("dense", "structured"),
                   help="gPC synthesis Riccati solver: dense, or structured (blockwise only; for "
                   "hundreds to thousands of states, e.g. 14 entries at p = 2)")  # fmt: skip
    p.add_argument("--formulation", default="blockwise", choices=("exact", "eps", "blockwise"),
                   help="the gPC filter of the figures and truth check (Table 4 shows all 3)")  # fmt: skip
    p.add_argument("--gain-nominal", metavar="FILE", help="use this nominal gain file")
    p.add_argument("--gain-gpc", metavar="FILE", help="use this gPC gain file")
    p.add_argument("--workers", type=int, default=None,
                   help="Monte Carlo / truth-check processes (--scheduler local: Dask workers, "
                   "default 2)")  # fmt: skip
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the Monte Carlo and the truth check on Dask distributed: a scheduler address "
                   "(tcp://HOST:8786), or 'local' for a LocalCluster on 127.0.0.1; same results as "
                   "without (needs windgpc[dask])")  # fmt: skip
    p.add_argument("--truth-flights", type=int, default=0, metavar="N",
                   help="also run the truth check with N sitl flights per condition (slow)")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    return p


def _study(args: argparse.Namespace) -> int:
    from offline_synth.uncertainty import parse_entries, parse_params
    from study.config import StudyConfig
    from study.run import run_study

    params = None
    if args.uncertain_params is not None:
        text = args.uncertain_params.strip()
        params = ("all",) if text == "all" else tuple(parse_params(text))
    cfg = StudyConfig(
        out_dir=args.out, flight=args.flight, truth=args.truth, sitl=args.sitl, seed=args.seed,
        duration_s=args.duration, params=args.params, samples=args.samples,
        uncertain=tuple(parse_entries(args.uncertain)) if args.uncertain else None, order=args.order,
        formulation=args.formulation, gain_nominal=args.gain_nominal, gain_gpc=args.gain_gpc,
        workers=args.workers, progress=not args.no_progress, truth_flights=args.truth_flights,
        uncertain_params=params, solver=args.solver, scheduler=args.scheduler,
    )  # fmt: skip
    r = run_study(cfg)
    t = r["table4"][cfg.formulation]
    print(
        f"study {args.out}: report.md, report.json, {len(r['figures'])} figures; "
        f"{cfg.formulation} w_N avg variance {t['nominal']['avg'][0]:.4g} -> {t['gpc']['avg'][0]:.4g} "
        f"({t['pct_reduction']['avg'][0]:.1f} % reduction); total {r['timing_s']['total']:.1f} s"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _study(args)
    except (StudyError, WindGpcSynthError) as exc:
        print(f"study: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("study: interrupted", file=sys.stderr)
        return 130
