"""Command line of offline_synth. Every user error is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from offline_synth.errors import WindGpcSynthError

Handler = Callable[[argparse.Namespace], int]
# commands that moved out of offline_synth: one line pointing to where they went, exit status 2
MOVED = {"study": "python -m study"}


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
        "uncertainty, gPC Galerkin system and H-infinity gain synthesis (the paper's study is "
        "`python -m study`).",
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
    _add_synth(sub)
    _add_airframe(sub)
    _add_reduce(sub)
    from offline_synth.identify.cli import add_identify

    add_identify(sub)
    return parser


AIRFRAME_EPILOG = """\
How (offline_synth/jsbsim/fit.py): the centre is the trim flown in still air at the model's cruise
airspeed; the design moves one variable at a time by -2h, -h, +h, +2h (alpha 0.5 deg, beta 1 deg,
p^ and r^ 0.01, q^ 0.005, each surface input 1 deg, airspeed 1 m/s, bank 30 deg for alpha_dot),
plus a throttle x airspeed grid for the propulsion. Nothing is read from the model's aerodynamic
XML: coefficients are least-squares fits of JSBSim's own forces and moments about the CG,
non-dimensionalised with the model's S, b, c-bar and the dynamic pressure.

Residual of each fit: RMS of (JSBSim - the written file's model) over the range of JSBSim's value
on the design (C_X .. C_n, thrust, torque), printed and in the file's header.

Sigma of each coefficient: max(F |mean|, F * C, the fit's standard error), Gaussian, with
F = --sigma-fraction and C = --sigma-floor (default 20 %, so a near-zero coefficient gets 0.002).

Actuators: by default the MTD's AERT order (aileron 1, elevator 2, rudder 3, throttle 4; a V-tail's
left ruddervator on 2 and right on 3, each de +- dr), 1000-2000 us, surfaces +-500 us about
1500 us over the model's deflection limits, positive above 1500 us in the MTD's signs: the map
sitl's JSBSim engine writes.

Example:
  python -m offline_synth airframe --from-jsbsim Rascal110 --out rascal110.toml
  python -m offline_synth synth --airframe rascal110.toml --airspeed --rate-noise 0.05 \
      --out rascal110_gpc_va.npz
"""


def _add_airframe(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "airframe",
        help="make a windgpc airframe file from a JSBSim model (fitted to JSBSim's own forces)",
        description="Fly the JSBSim model's trim, evaluate its forces and moments about the CG "
        "at small perturbations of alpha, beta, p, q, r, each surface, the airspeed and the "
        "throttle (the airframe frozen), fit windgpc's coefficients and propulsion to them by "
        "least squares and write an airframe TOML (schema 2, docs/airframe-schema.md) whose "
        "header comment gives the command, each fit's residual and the file's own trim. "
        "Needs windgpc[jsbsim].",
        epilog=AIRFRAME_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--from-jsbsim", required=True, metavar="NAME|DIR",
                   help="a shipped JSBSim aircraft (Rascal110, Talon) or a JSBSim aircraft directory "
                        "DIR holding DIR/<DIR's name>.xml (engines in DIR/Engines)")  # fmt: skip
    p.add_argument("--out", required=True, metavar="FILE", help="airframe TOML to write")
    p.add_argument("--sigma-fraction", type=float, default=0.2, metavar="F",
                   help="each coefficient's sigma is max(F |mean|, F * floor, the fit's standard "
                        "error) (default 0.2)")  # fmt: skip
    p.add_argument("--sigma-floor", type=float, default=0.01, metavar="C",
                   help="the |mean| below which a coefficient's sigma is F * C, not F |mean| "
                        "(default 0.01)")  # fmt: skip
    p.add_argument("--propulsion", default="electric", choices=("electric", "table"),
                   help="electric: a constant-power motor and a propeller with quadratic C_T(J), "
                        "C_P(J) fitted (default); table: the evaluated thrust and torque as a "
                        "thrust_table (throttle x airspeed)")  # fmt: skip
    p.add_argument("--channels", metavar="A,E,R,T",
                   help="autopilot outputs (1..16) of the default map's channels in its order: aileron, "
                        "elevator (V-tail: left ruddervator), rudder (V-tail: right ruddervator), then "
                        "each motor (default 1,2,3,4: the MTD's AERT order, what sitl's JSBSim engine "
                        "writes)")  # fmt: skip
    p.set_defaults(handler=_cmd_airframe)


def _cmd_airframe(args: argparse.Namespace) -> int:
    from offline_synth.jsbsim.fit_toml import run_airframe_command

    print(run_airframe_command(args.from_jsbsim, args.out, sigma_fraction=args.sigma_fraction,
                               sigma_floor=args.sigma_floor, propulsion=args.propulsion,
                               channels=args.channels))  # fmt: skip
    return 0


def _add_reduce(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "reduce",
        help="a reduced-order filter: balanced truncation of a gain (issue #19 item 4)",
        description="Balanced truncation (discrete, square-root method, per independent block of "
        "Phi) of a gain's filter from (du, dy) to the wind mean, its gPC coefficients scaled by "
        "sqrt(<phi_j^2>) and the measured-state predictions; writes a schema-4 gain that "
        "`python -m onboard` runs unchanged. Prints the Hankel singular values and the a-priori "
        "bound 2 x the dropped ones on the H-inf norm of the output error per unit input "
        "(|mean and sigma difference| <= the output error's norm at every step).",
    )
    p.add_argument("gain", metavar="GAIN", help="the full gain file (.npz) to reduce")
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--order", type=int, metavar="R", help="keep R states")
    how.add_argument("--tolerance", type=float, metavar="M_S",
                     help="keep the fewest states whose bound is <= M_S (m/s of wind output error "
                          "per unit norm of [du; dy], SI units)")  # fmt: skip
    p.add_argument("--innovation-weight", type=float, default=1.0, metavar="W",
                   help="weight of the measured-state rows C x (the innovations' predictions, SI "
                        "units) beside the wind rows (default 1; 0: wind only)")  # fmt: skip
    p.add_argument("--reset-weight", type=float, default=0.03, metavar="W",
                   help="weight of the runtime's state resets (segment starts: the wind states "
                        "rotated, the measured states seeded) as virtual inputs (default 0.03: once "
                        "per 1000 steps; 0: the inputs only)")  # fmt: skip
    p.add_argument("--out", required=True, metavar="FILE", help="reduced gain file to write (.npz)")
    p.add_argument("--sign-key", metavar="FILE", help="sign the reduced gain (as synth --sign-key)")
    p.add_argument("--gain-max-mb", type=float, default=None, metavar="MB",
                   help="cap on the input gain's uncompressed size (default: the runtime's)")
    p.set_defaults(handler=_cmd_reduce)


def _cmd_reduce(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from offline_synth.errors import ConfigError
    from offline_synth.reduce import error_norm_sweep, reduce_gain
    from onboard.errors import OnboardError
    from onboard.gain_file import load_gain_key, read_gain_file, write_gain_file

    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir) or not os.access(out_dir, os.W_OK):
        raise ConfigError(f"cannot write {args.out}: {out_dir} is not a writable directory")
    if os.path.abspath(args.out) == os.path.abspath(args.gain):
        raise ConfigError("--out must not be the input gain")
    cap = None if args.gain_max_mb is None else int(args.gain_max_mb * 1e6)
    try:
        key = load_gain_key(args.sign_key) if args.sign_key is not None else None
        t0 = time.perf_counter()
        gain = read_gain_file(args.gain, max_bytes=cap)
        t_read = time.perf_counter() - t0
        red = reduce_gain(gain, args.order, args.tolerance, args.innovation_weight, args.reset_weight)
        swept, at = error_norm_sweep(gain, red.gain)
        more = {**red.gain.meta.reduced, "swept_error_hinf": swept, "swept_at_radps": at}
        write_gain_file(args.out, dataclasses.replace(red.gain, meta=dataclasses.replace(
            red.gain.meta, reduced=more)), sign_key=key)  # fmt: skip
    except OnboardError as exc:
        raise ConfigError(str(exc)) from None
    h, r = red.hsv, red.order
    shown = " ".join(f"{v:.3g}" for v in h[: min(r, 8)])
    print(
        f"reduced gain {args.out}: {r} of {gain.n_states} states ({red.n_components} blocks of Phi, "
        f"largest {red.largest_component}; {int(np.sum(h > 0))} Hankel singular values > 0)\n"
        f"  Hankel singular values: {shown} ... kept down to {h[r - 1]:.3g}, first dropped "
        f"{h[r] if r < h.size else 0.0:.3g}\n"
        f"  bound ||G - G_r||inf <= 2 sum(dropped) = {red.bound:.3g} (m/s per unit [du; dy]; "
        f"innovation weight {red.innovation_weight:g}, reset weight {red.reset_weight:g}); "
        f"measured ||G - G_r||inf >= {swept:.3g} (400-frequency sweep, peak at {at:.3g} rad/s)\n"
        f"  time {red.elapsed_s:.2f} s (reading the gain {t_read:.1f} s), file "
        f"{os.path.getsize(args.out)} bytes, peak memory {_peak_rss_mb():.0f} MB"
    )
    return 0


def _add_synth(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "synth",
        help="synthesize a nominal or gPC H-infinity gain and write the gain file",
        description="Build the uncertain augmented model (Eq. 19-28), project it by Galerkin "
        "(Eq. 36-41), synthesize the H-infinity filter gain (Eq. 42-50), discretize it at the "
        "runtime rate (exact ZOH) and write one gain file for `python -m onboard`.",
    )
    which = p.add_mutually_exclusive_group()
    which.add_argument("--nominal", action="store_true", help="no uncertainty (the nominal filter)")
    which.add_argument(
        "--uncertain",
        nargs="+",
        metavar="ROW,COL",
        help="uncertain A entries, 1-based (default: 7,7 9,7 11,7 as in the paper)",
    )
    which.add_argument(
        "--uncertain-params",
        metavar="NAMES",
        help="uncertain airframe coefficients, comma separated (e.g. CX0,CZ0,Cm0; any coefficient "
        "of docs/airframe-schema.md the airframe gives a sigma), or 'all' (every one with sigma > 0)",
    )
    p.add_argument("--order", type=int, default=2, help="gPC order p (default 2)")
    p.add_argument(
        "--family",
        default="hermite",
        choices=("hermite", "legendre"),
        help="basis family: hermite (Gaussian) or legendre (uniform)",
    )
    p.add_argument("--rate", type=float, default=50.0, help="runtime filter rate in Hz (default 50)")
    p.add_argument(
        "--method",
        default="riccati",
        choices=("riccati", "lmi"),
        help="riccati (gamma-iteration, fast) or lmi (Eq. 49, cvxpy + Clarabel)",
    )
    p.add_argument(
        "--solver",
        default="auto",
        choices=("auto", "dense", "structured", "structured_v1"),
        help="Riccati solver: dense (Hamiltonian Schur); structured (blockwise only: the problem split "
        "exactly into independent subproblems, e.g. longitudinal and lateral, each solved densely or "
        "iteratively, bounded-real certificate; thousands of states); structured_v1 (the one-piece "
        "quasi-Newton of issue #3, for comparison); auto (default): structured above 600 states, else dense",
    )
    p.add_argument(
        "--progress",
        default="auto",
        choices=("auto", "bar", "lines", "off"),
        help="progress on stderr: a bar (tqdm), one line per step, or off; auto (default): the bar when "
        "stderr is a terminal, else off",
    )
    p.add_argument(
        "--formulation",
        default="blockwise",
        choices=("exact", "eps", "blockwise"),
        help="how noise enters the Galerkin system (see README; default blockwise)",
    )
    p.add_argument("--eps", type=float, default=1e-2, help="noise weight of the eps formulation")
    p.add_argument(
        "--gamma-factor",
        type=float,
        default=1.2,
        help="operate at this multiple of the optimal gamma (default 1.2)",
    )
    p.add_argument(
        "--cutoff", type=float, default=None, help="mean-wind low-pass cutoff in Hz (default 0.05)"
    )
    p.add_argument(
        "--airspeed",
        action="store_true",
        help="beyond the paper: measure the airspeed too (VFR_HUD.airspeed, 10th measurement); "
        "removes the along-track bias an autopilot's airspeed drift causes",
    )
    p.add_argument(
        "--airspeed-noise", type=float, default=0.3, metavar="M_S",
        help="noise weight of the airspeed measurement in m/s (default 0.3)",
    )
    p.add_argument(
        "--rate-noise", type=float, default=None, metavar="RAD_S",
        help="noise weight of the body-rate measurements in rad/s (default 0.005, the MTD's; 0.05 "
        "for the JSBSim aircraft, whose rates carry rotational turbulence and surface hysteresis)",
    )  # fmt: skip
    p.add_argument("--airframe", metavar="FILE", help="airframe TOML (default: built-in MTD)")
    p.add_argument("--out", required=True, metavar="FILE", help="gain file to write (.npz)")
    p.add_argument("--sign-key", metavar="FILE",
                   help="sign the gain (HMAC-SHA-256 over its checksum) with this key file: 32 raw "
                        "bytes or 64 hex digits; the runtime's --gain-key then accepts only such gains")
    p.set_defaults(handler=_cmd_synth)


def _cmd_synth(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from offline_synth.airframe import load_airframe
    from offline_synth.augment import AugmentConfig
    from offline_synth.errors import ConfigError
    from offline_synth.linearize import linearize
    from offline_synth.synth import SynthConfig, synthesize_gain
    from offline_synth.uncertainty import all_uncertain_params, parse_entries, parse_params
    from onboard.errors import OnboardError
    from onboard.gain_file import load_gain_key, write_gain_file

    try:
        sign_key = load_gain_key(args.sign_key) if args.sign_key is not None else None
    except OnboardError as exc:
        raise ConfigError(str(exc)) from None
    af = load_airframe(args.airframe)
    lin = linearize(af)
    aug = AugmentConfig()
    if args.cutoff is not None:
        aug = dataclasses.replace(aug, lowpass_cutoff_hz=args.cutoff)
    if args.airspeed:
        aug = dataclasses.replace(aug, measure_airspeed=True, noise_airspeed_mps=args.airspeed_noise)
    if args.rate_noise is not None:
        aug = dataclasses.replace(aug, noise_rate_radps=args.rate_noise)
    base = dict(
        order=args.order,
        family=args.family,
        rate_hz=args.rate,
        method=args.method,
        solver=args.solver,
        formulation=args.formulation,
        eps=args.eps,
        gamma_factor=args.gamma_factor,
        augment=aug,
    )
    if args.nominal:
        cfg = SynthConfig(uncertain_kind="none", **base)  # type: ignore[arg-type]
    elif args.uncertain_params:
        names = (
            all_uncertain_params(lin)
            if args.uncertain_params.strip() == "all"
            else parse_params(args.uncertain_params)
        )
        if not names:
            raise ConfigError(f"--uncertain-params all: airframe {af.name} gives no coefficient a sigma > 0")
        cfg = SynthConfig(uncertain_kind="params", params=tuple(names), **base)  # type: ignore[arg-type]
    elif args.uncertain:
        cfg = SynthConfig(uncertain_kind="entries", entries=tuple(parse_entries(args.uncertain)), **base)  # type: ignore[arg-type]
    else:
        cfg = SynthConfig(uncertain_kind="entries", **base)  # type: ignore[arg-type]
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir) or not os.access(out_dir, os.W_OK):
        raise ConfigError(f"cannot write {args.out}: {out_dir} is not a writable directory")
    progress = _Progress(args.progress)
    try:
        outcome = synthesize_gain(af, cfg, lin, progress=progress, log=progress.log)
        progress("write the gain file", 0, 0)
        try:
            write_gain_file(args.out, outcome.gain, sign_key=sign_key)
        except OnboardError as exc:
            raise ConfigError(str(exc)) from None
    finally:
        progress.close()
    r = outcome.result
    labels = ", ".join(outcome.design.model.labels) or "none"
    print(
        f"gain {args.out}: {outcome.design.problem.n_states} states "
        f"(N_p = {outcome.design.basis.n_terms}, uncertain: {labels})\n"
        f"  method {r.method}, status {r.solver_status}, gamma* = {r.gamma_opt:.6g}, "
        f"operating gamma = {r.gamma:.6g} ({cfg.gamma_factor:g} gamma*)\n"
        f"  verified ||T||inf = {r.hinf_norm_verified:.6g}, "
        f"max Re eig(A-KC) = {r.spectral_abscissa:.4g} 1/s, "
        f"||K|| = {float(np.linalg.norm(r.K, 2)):.4g}\n"
        f"  rate {cfg.rate_hz:g} Hz, time {outcome.elapsed_s:.2f} s, file {os.path.getsize(args.out)} bytes, "
        f"peak memory {_peak_rss_mb():.0f} MB"
    )
    if outcome.subproblems:
        print(_subproblem_table(outcome))
    return 0


def _subproblem_table(outcome: object) -> str:
    """The structured route's distinct subproblems: which block states, size, gamma*, ||K||."""
    from offline_synth.augment import ZETA_NAMES
    from offline_synth.dynamics import STATE_NAMES

    names = (*STATE_NAMES, *ZETA_NAMES)
    subs = getattr(outcome, "subproblems", ())
    lines = [
        f"  gamma* is set by: {getattr(outcome, 'sets_gamma', '')}",
        "  subproblems (distinct ones: copies, block states, states each, solver, gamma*, ||K|| at the "
        "operating gamma):",
    ]
    for sp in subs:
        states = " ".join(names[i] if i < len(names) else str(i) for i in sp.states)
        lines.append(
            f"    {sp.label:34s} x{sp.copies:<4d} [{states}] {sp.n_terms * sp.n_block_states:6d} "
            f"{sp.method:9s} {sp.gamma_star:.6g}  {sp.gain_norm:.4g}"
        )
    return "\n".join(lines)


def _rss_mb() -> float:
    """Resident memory now [MB] (Linux /proc; else the peak)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return _peak_rss_mb()


def _peak_rss_mb() -> float:
    """Peak resident memory of this process [MB] (ru_maxrss: KB on Linux, bytes on macOS)."""
    import resource

    peak = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024


class _Progress:
    """Progress of `synth` on stderr: a tqdm bar, plain lines, or nothing; memory beside it.

    Called as progress(what, done, total) by synth.synthesize_gain and the structured route
    (done = total = 0: a new stage)."""

    def __init__(self, mode: str) -> None:
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "off"
        self.mode = mode
        self.t0 = time.perf_counter()
        self.bar: Any = None
        if mode == "bar":
            try:
                from tqdm import tqdm
            except ImportError:  # tqdm is in the synth extra; without it, plain lines
                self.mode = "lines"
            else:
                fmt = "{desc} |{bar}| {n_fmt}/{total_fmt} [{elapsed}]{postfix}"
                self.bar = tqdm(total=0, desc="synth", file=sys.stderr, unit="step", dynamic_ncols=True,
                                bar_format=fmt)  # fmt: skip

    def __call__(self, what: str, done: int, total: int) -> None:
        mem = f"{_rss_mb():.0f} MB"
        if self.mode == "bar" and self.bar is not None:
            bar = self.bar
            if total and getattr(bar, "total", 0) != total:
                bar.total = total
            bar.set_description_str(what[:60])
            bar.set_postfix_str(mem)
            if total:
                bar.n = done
            bar.refresh()
        elif self.mode == "lines":
            t = time.perf_counter() - self.t0
            step = f" [{done}/{total}]" if total else ""
            print(f"synth: {t:7.1f} s {mem:>9s}{step} {what}", file=sys.stderr, flush=True)

    def log(self, line: str) -> None:
        """A solver's log line: its own line, or the bar's description (a long iterative solve
        is one unit of the bar; its trials show here)."""
        if self.mode == "lines":
            print(f"synth:   {line}", file=sys.stderr, flush=True)
        elif self.mode == "bar" and self.bar is not None:
            self.bar.set_description_str(line[:60])
            self.bar.set_postfix_str(f"{_rss_mb():.0f} MB")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def main(argv: Sequence[str] | None = None) -> int:
    given = sys.argv[1:] if argv is None else list(argv)
    if given and given[0] in MOVED:
        new = MOVED[given[0]]
        print(f"offline_synth: error: '{given[0]}' moved out of offline_synth: run `{new}` with the "
              f"same options (see {new} --help)", file=sys.stderr)  # fmt: skip
        return 2
    parser = build_parser()
    args = parser.parse_args(given)
    handler: Handler = args.handler
    try:
        return handler(args)
    except WindGpcSynthError as exc:
        print(f"offline_synth: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("offline_synth: interrupted", file=sys.stderr)
        return 130
