"""Command line of the onboard runtime: ``python -m onboard replay|run``.

Light at startup: only argparse and :mod:`onboard.config` are imported before a command
runs; numpy, pymavlink, the estimator and the sinks are imported by the command, and
pyulog / mavsdk / rerun only when the user asks for a ULog, ``--via mavsdk`` or ``--rerun``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TypeVar

from onboard.config import VIA_CHOICES, OnboardConfig, load_config, with_overrides
from onboard.errors import ConnectionError_, GainFileError, OnboardError

if TYPE_CHECKING:  # (imported by the commands that use them: the startup stays light)
    from onboard.estimator import Estimator
    from onboard.gain_file import GainFile
    from onboard.pipeline import LiveSource
    from onboard.sinks.base import Sink
    from onboard.sinks.rerun_sink import RerunSink
    from onboard.sources.tlog import TlogReader
    from onboard.sources.ulog import UlogReader

    _S = TypeVar("_S", bound=Sink)

PROG = "python -m onboard"
# The runtime's defaults measure the airspeed too (VFR_HUD; `synth --airspeed`, beyond the
# paper). mtd_gpc.npz / mtd_nominal.npz are the paper's measurement set y = [X, Theta, omega].
SHIPPED_GAIN = "mtd_gpc_va.npz"
SHIPPED_NOMINAL_GAIN = "mtd_nominal_va.npz"
# Step rates the runtime serves: MAVLink autopilots stream ATTITUDE at up to ~250 Hz on a
# companion link, and the position stream must still change between steps; below 1 Hz the
# model's turbulence time scales (seconds) are not resolved.
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 200.0

EXIT_STATUSES = """\
exit status:
  0  finished (end of log, --duration, SIGINT/SIGTERM); also a readable log without a
     usable fixed-wing flight (a warning is printed, every row is invalid with a reason)
  1  unexpected internal error
  2  bad command line or config file
  3  gain file unusable: missing, truncated, bad checksum, unknown schema version, made
     for another airframe than --airframe, or at a step rate the runtime cannot serve
     (outside 1..200 Hz); too large (--gain-max-mb), malformed metadata, non-finite
     values, an unstable Phi, or no valid signature with --gain-key
  4  input log unreadable (missing, empty, truncated, not a log)
  5  connection could not be opened, or the link closed (TCP peer gone, device unplugged)
  6  an output could not be written (disk full, /dev/full, stdout closed): the message
     names it; a file ends at its last whole line, and --summary-json is still written
     (with exit_status and the reason; also on exits 3-5)
  7  an optional dependency is not installed (pyulog for a .ulg, mavsdk for --via mavsdk,
     rerun-sdk for --rerun*): the message gives the pip command"""

OUTPUTS_HELP = """\
outputs (any combination; with none, CSV goes to stdout):
  CSV header: time_s,valid,wind_n,wind_e,wind_d,var_n,var_e,var_d,reason (s since the first
  sample, m/s NED, m²/s²); JSON lines: the same fields plus cov_ned and parametric.
  The end-of-run summary (rows, valid rows, message rates, counters, drops) goes to stderr.
  An output may not be an input (LOG, --gain, --config, --airframe, a key file) or another
  output (compared as resolved paths and as files: links too); '-' (stdout) once: exit 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) and negative numbers accepted as values."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gain", metavar="FILE",
                   help=f"gain file (.npz); default: the shipped MTD gPC gain onboard/data/{SHIPPED_GAIN} "
                        f"(the nominal filter: onboard/data/{SHIPPED_NOMINAL_GAIN})")
    p.add_argument("--fallback-gain", metavar="FILE",
                   help="the no-airspeed gain run beside an airspeed gain (V_a measured) and used when "
                        "the airspeed is missing, stale, stuck or implausible; default: the gain's "
                        "companion without '_va' in its name (X_va.npz -> X.npz) if it exists; "
                        "'none': no fallback (steps without a good airspeed are invalid)")
    p.add_argument("--out", metavar="FILE", help="CSV output file, '-' for stdout")
    p.add_argument("--jsonl", metavar="FILE", help="JSON-lines output file, '-' for stdout")
    p.add_argument("--wind-cov", metavar="URL",
                   help="send MAVLink WIND_COV to udpout:HOST:PORT (e.g. udpout:127.0.0.1:14550)")
    p.add_argument("--target-system", metavar="N[:COMP]",
                   help="read only this vehicle's MAVLink sysid (and compid); default: the first "
                        "HEARTBEAT of a fixed-wing or VTOL autopilot. Other senders are counted "
                        "in the summary (source.senders) and ignored")
    p.add_argument("--require-signing", metavar="KEY",
                   help="read only MAVLink2 frames signed with KEY (a key file of 32 raw bytes or "
                        "64 hex digits, or 64 hex digits); unsigned and wrongly signed or replayed "
                        "frames are refused and counted (unsigned_rejected, bad_signature)")
    p.add_argument("--wind-cov-sysid", type=int, metavar="N", help="WIND_COV source sysid (default 1)")
    p.add_argument("--wind-cov-compid", type=int, metavar="N",
                   help="WIND_COV source compid (default 191, MAV_COMP_ID_ONBOARD_COMPUTER)")
    p.add_argument("--wind-cov-signing-key", metavar="KEY",
                   help="sign WIND_COV (MAVLink2): a key file (32 raw bytes or 64 hex digits) or "
                        "64 hex digits (visible in the process list: prefer a file)")
    p.add_argument("--wind-cov-link-id", type=int, metavar="N",
                   help="MAVLink2 signing link id of the WIND_COV link (0..255, default 0)")
    p.add_argument("--max-sigma-h", type=float, metavar="M/S", dest="max_sigma_h",
                   help="a row is valid only when its total horizontal 1-sigma is below this "
                        "(default 1.0; rows above it are 'converging: ...')")
    p.add_argument("--no-convergence-gate", action="store_false", dest="convergence_gate", default=None,
                   help="rows are valid as soon as the filter runs (their total covariance still written)")
    p.add_argument("--no-consistency-check", action="store_false", dest="consistency_check", default=None,
                   help="no model-consistency check from the filter's innovations (no NIS, no verdict; "
                        "default: on, and the rows of a gain that does not fit are invalid "
                        "'model mismatch: ...')")
    p.add_argument("--consistency-report-only", action="store_false", dest="consistency_invalidate",
                   default=None,
                   help="report a model mismatch (JSON lines, summary) but keep its rows valid")
    p.add_argument("--fsync", action="store_true", default=None,
                   help="fsync file outputs after every row (slower; survives power loss)")
    p.add_argument("--config", metavar="FILE",
                   help="TOML config file with the same settings (flags override it); "
                        "see deploy/onboard.example.toml")
    p.add_argument("--summary-json", metavar="FILE",
                   help="also write the summary as JSON to FILE (whole; with exit_status, also "
                        "when the run ends with exit 3-6)")
    p.add_argument("--gain-key", metavar="FILE",
                   help="refuse a gain file without a valid HMAC-SHA-256 signature made with this key "
                        "(offline_synth synth --sign-key): 32 raw bytes or 64 hex digits; exit 3 if not")
    p.add_argument("--gain-max-mb", type=float, metavar="MB",
                   help="refuse a gain file larger than MB uncompressed (default 512); exit 3")
    p.add_argument("--airframe", metavar="TOML",
                   help="the airframe file this vehicle flies with: the gain must have been made "
                        "for it (SHA-256 of the file, recorded in the gain file); exit 3 if not")


def build_parser() -> argparse.ArgumentParser:
    top = _Parser(
        prog=PROG,
        description="windgpc onboard runtime: wind mean and variance (NED) from a fixed-wing "
                    "UAS's attitude, rate, position and actuator streams, live or from a log.",
        epilog=EXIT_STATUSES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = top.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    rp = sub.add_parser(
        "replay", help="replay a .tlog (MAVLink, PX4 or ArduPilot) or .ulg (PX4 ULog) log",
        description="Replay a telemetry log through the filter, as fast as it can be read. "
                    "The log type is found from its first bytes (ULog magic) or extension.",
        epilog=OUTPUTS_HELP + "\n\n" + EXIT_STATUSES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rp.add_argument("log", metavar="LOG", help="the .tlog or .ulg file")
    _add_common(rp)
    rp.add_argument("--rerun", metavar="TARGET",
                    help="rerun output: FILE.rrd, spawn (start a viewer on 127.0.0.1), connect, "
                         "connect=URL, or serve (gRPC server on 127.0.0.1)")

    run = sub.add_parser(
        "run", help="run live on a MAVLink link (UDP, TCP, serial, or through MAVSDK)",
        description="Connect to the autopilot, request the attitude, position and actuator "
                    "streams (SET_MESSAGE_INTERVAL), send a companion HEARTBEAT at 1 Hz, and "
                    "write an estimate at every filter step until stopped.",
        epilog="connection URLs:\n"
               "  udpin:HOST:PORT    listen (HOST defaults to 127.0.0.1; PORT 0 picks a free one)\n"
               "  udpout:HOST:PORT   send to HOST:PORT first (HEARTBEAT), then receive\n"
               "  tcp:HOST:PORT      TCP client\n"
               "  /dev/ttyACM0, /dev/ttyAMA0:921600   serial device[:baud] (default 921600)\n\n"
               + OUTPUTS_HELP + "\n\n" + EXIT_STATUSES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run.add_argument("--connect", metavar="URL", help="the MAVLink link (required here or in --config)")
    _add_common(run)
    run.add_argument("--rerun", metavar="TARGET", nargs="?", const="spawn",
                     help="rerun output: FILE.rrd, spawn (default when given alone), connect, "
                          "connect=URL, or serve")
    run.add_argument("--via", choices=VIA_CHOICES, help="MAVLink library for the link (default pymavlink)")
    run.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (wall clock)")
    run.add_argument("--no-request-streams", dest="request_streams", action="store_false", default=None,
                     help="do not send SET_MESSAGE_INTERVAL requests")
    run.add_argument("--status-interval", type=float, metavar="S",
                     help="print rows and message rates to stderr every S seconds")
    return top


# ----------------------------------------------------------------------------- helpers
def _say(msg: str) -> None:
    print(f"onboard: {msg}", file=sys.stderr, flush=True)


def _config_from_args(args: argparse.Namespace) -> OnboardConfig:
    cfg = load_config(args.config)
    over: dict[str, Any] = {
        "gain": args.gain,
        "gain_key": args.gain_key,
        "fallback_gain": args.fallback_gain,
        "gain_max_mb": args.gain_max_mb,
        "summary_json": args.summary_json,
        "output.csv": args.out,
        "output.jsonl": args.jsonl,
        "output.wind_cov": args.wind_cov,
        "output.wind_cov_sysid": args.wind_cov_sysid,
        "output.wind_cov_compid": args.wind_cov_compid,
        "output.wind_cov_signing_key": args.wind_cov_signing_key,
        "output.wind_cov_link_id": args.wind_cov_link_id,
        "input.require_signing_key": args.require_signing,
        **_target_system(args.target_system),
        "output.rerun": args.rerun,
        "output.fsync": args.fsync,
        "estimator.converged_sigma_h_mps": args.max_sigma_h,
        "estimator.convergence_gate": args.convergence_gate,
        "estimator.consistency_check": args.consistency_check,
        "estimator.consistency_invalidate": args.consistency_invalidate,
    }
    if args.command == "run":
        over.update({
            "link.connect": args.connect,
            "link.via": args.via,
            "duration_s": args.duration,
            "streams.request": args.request_streams,
            "status_interval_s": args.status_interval,
        })
    if args.command == "run" and args.duration is not None and (
            not math.isfinite(args.duration) or args.duration <= 0):
        raise _usage("--duration must be a positive number of seconds")
    return with_overrides(cfg, over)


class _UsageError(OnboardError):
    exit_status = 2


def _usage(msg: str) -> _UsageError:
    return _UsageError(msg)


def shipped_gain_path(name: str = SHIPPED_GAIN) -> Path:
    """Path of a gain file shipped in the package (``onboard/data``)."""
    from importlib.resources import files

    return Path(str(files("onboard").joinpath("data", name)))


def load_gain(path: str | None, airframe: str | None = None, key: str | None = None,
              max_mb: float | None = None) -> GainFile:
    """Read the gain file (``None``: the shipped gPC gain). GainFileError (exit 3) otherwise:
    also when ``airframe`` (a TOML file) is not the one the gain was made for, when ``key``
    (a key file or 64 hex digits) is given and the gain has no valid signature with it, when
    it is larger than ``max_mb`` MB uncompressed, or when the gain's step rate is outside
    MIN_RATE_HZ..MAX_RATE_HZ."""
    from onboard.gain_file import load_gain_key, read_gain_file

    key_bytes = load_gain_key(key) if key is not None else None  # ConfigError: exit 2
    max_bytes = None if max_mb is None else int(max_mb * 1e6)

    expect_sha = None
    if airframe is not None:
        import hashlib

        try:
            expect_sha = hashlib.sha256(Path(airframe).read_bytes()).hexdigest()
        except OSError as exc:
            raise _usage(f"--airframe {airframe}: cannot read: {exc.strerror or exc}") from None
    p = Path(path) if path is not None else shipped_gain_path()
    if path is None and not p.is_file():
        raise GainFileError(f"the shipped gain file {p} is missing (reinstall windgpc, or pass --gain FILE)")
    try:
        gain = read_gain_file(p, expect_airframe_sha256=expect_sha, key=key_bytes, max_bytes=max_bytes)
    except GainFileError:
        raise
    except OSError as exc:
        raise GainFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    rate = float(gain.meta.rate_hz)
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise GainFileError(f"{p}: the gain steps at {rate:g} Hz; this runtime serves "
                            f"{MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz")
    return gain


def load_fallback(cfg: OnboardConfig, gain: GainFile, airframe: str | None = None) -> GainFile | None:
    """The no-airspeed fallback of an airspeed gain (issue #17 item 10): ``fallback_gain``
    ("none": no fallback), else the gain's companion by name (``X_va.npz`` -> ``X.npz`` beside
    it), if it exists; read as the gain is (load_gain). None for a gain without V_a. A given
    fallback that is not the gain's companion (estimator.fallback_problem) is exit 3; a found
    one is skipped with a warning."""
    from onboard.estimator import fallback_problem

    if "V_a" not in gain.meta.measurement_names or cfg.fallback_gain == "none":
        return None
    given = cfg.fallback_gain not in (None, "")
    if given:
        p = Path(str(cfg.fallback_gain))
    else:
        g = Path(cfg.gain) if cfg.gain is not None else shipped_gain_path()
        if not g.stem.endswith("_va"):
            return None
        p = g.with_name(g.stem[:-3] + g.suffix)
        if not p.is_file():
            return None
    fb = load_gain(str(p), airframe, cfg.gain_key, cfg.gain_max_mb)
    why = fallback_problem(gain, fb)
    if why is not None:
        if given:
            raise GainFileError(f"{p}: {why}")
        _say(f"warning: {p} not used as the fallback gain: {why}")
        return None
    return fb


def _target_system(text: str | None) -> dict[str, int | None]:
    """``--target-system N[:COMP]`` as config overrides (usage error, exit 2, when malformed)."""
    if text is None:
        return {}
    sysid, _, comp = text.partition(":")
    try:
        n, c = int(sysid), int(comp) if comp else 0
    except ValueError:
        raise _usage(f"--target-system: expected N or N:COMP (integers), got {text!r}") from None
    if not 1 <= n <= 255 or not 0 <= c <= 255:
        raise _usage(f"--target-system: sysid must be in 1..255 and compid in 0..255, got {text!r}")
    return {"input.target_sysid": n, "input.target_compid": c}


def input_trust(cfg: OnboardConfig) -> tuple[tuple[int | None, int | None], bytes | None]:
    """The vehicle to read ((sysid, compid), None: found) and the input signing key, if any."""
    i = cfg.input
    key = None
    if i.require_signing_key:
        from onboard.keys import load_key

        key = load_key(i.require_signing_key, "input signing key")
    return (i.target_sysid or None, i.target_compid or None), key


def open_log(path: str, cfg: OnboardConfig | None = None) -> tuple[TlogReader | UlogReader, str]:
    """(iterable of Received, kind) for a .tlog or .ulg; LogError (exit 4) when unreadable
    (onboard.sources.logfile), read with the config's input trust (vehicle, signing key)."""
    from onboard.sources.logfile import open_log_file

    target, key = input_trust(cfg) if cfg is not None else ((None, None), None)
    return open_log_file(path, target=target, signing_key=key)


def _make_sinks(cfg: OnboardConfig, *, default_stdout: bool) -> tuple[list[Sink], list[Sink]]:
    """(file sinks, network/rerun sinks). Opens files and sockets: call after the gain
    and the input have been checked, so a bad input leaves no empty output behind."""
    from onboard.sinks import CsvSink, JsonlSink

    o = cfg.output
    files: list[Sink] = []
    net: list[Sink] = []
    signing_key = None
    if o.wind_cov is not None and o.wind_cov_signing_key is not None:
        from onboard.sinks.mavlink_sink import load_signing_key

        signing_key = load_signing_key(o.wind_cov_signing_key)  # before any output is opened
    try:
        if o.csv is not None or (default_stdout and not (o.jsonl or o.wind_cov or o.rerun)):
            files.append(_named(CsvSink(o.csv if o.csv is not None else "-", fsync=o.fsync),
                                f"csv {o.csv or '-'}"))
        if o.jsonl is not None:
            files.append(_named(JsonlSink(o.jsonl, fsync=o.fsync), f"jsonl {o.jsonl}"))
        if o.wind_cov is not None:
            from onboard.sinks.mavlink_sink import MavlinkWindCovSink

            net.append(_named(MavlinkWindCovSink(o.wind_cov, sysid=o.wind_cov_sysid,
                                                 compid=o.wind_cov_compid,
                                                 signing_key=signing_key,
                                                 link_id=o.wind_cov_link_id),
                              f"wind_cov {o.wind_cov}" + (" (signed)" if o.wind_cov_signing_key else "")))
        if o.rerun is not None:
            net.append(_rerun_sink(o.rerun))
    except BaseException:
        for s in files + net:
            try:
                s.close()
            except Exception:
                pass
        raise
    return files, net


def _named(sink: _S, name: str) -> _S:
    """``sink``, with ``description`` (its name in the summary) set to ``name`` unless it has one."""
    if not getattr(sink, "description", ""):
        try:
            setattr(sink, "description", name)  # noqa: B010 (a Sink need not declare it)
        except AttributeError:
            pass
    return sink


def _rerun_sink(target: str) -> RerunSink:
    from onboard.sinks.rerun_sink import RerunSink

    if target.endswith(".rrd"):
        return RerunSink.to_file(target)
    if target == "spawn":
        return RerunSink.spawn()
    if target == "serve":
        sink = RerunSink.serve()
        _say(f"rerun server: {sink.uri}")
        return sink
    if target == "connect":
        return RerunSink.connect()
    return RerunSink.connect(target.partition("=")[2])


def _estimator(
    gain: GainFile, cfg: OnboardConfig, expected_rate_hz: dict[str, float] | None = None,
    fallback: GainFile | None = None,
) -> Estimator:
    """The estimator; ``expected_rate_hz``: per stream, the rate requested on a live link."""
    from dataclasses import replace

    from onboard.config import estimator_config
    from onboard.estimator import Estimator

    ecfg = estimator_config(cfg.estimator)
    if expected_rate_hz:
        ecfg = replace(ecfg, expected_rate_hz={k: v for k, v in expected_rate_hz.items() if v > 0})
    est = Estimator(gain, ecfg, fallback=fallback)
    est.gain_label = Path(cfg.gain).name if cfg.gain else shipped_gain_path().name
    return est


def _write_summary_json(path: str | None, summary: dict[str, Any], exit_status: int = 0) -> None:
    """Write the summary JSON (with ``exit_status``) whole: a regular file through a temporary
    file renamed over it. OutputWriteError (exit 6, the path) when it cannot be written."""
    if not path:
        return
    from onboard.sinks.base import OutputWriteError

    summary.setdefault("exit_status", exit_status)
    text = json.dumps(summary, indent=2, default=str, allow_nan=True) + "\n"
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        if p.exists() and not p.is_file():  # /dev/stdout, a pipe: written in place
            p.write_text(text, encoding="utf-8")
        else:
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, p)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputWriteError(f"cannot write summary {path}: {exc.strerror or exc}") from None


def _check_paths(args: argparse.Namespace, cfg: OnboardConfig, log: str | None) -> None:
    """Refuse an output that is an input or another output (exit 2, one line naming both);
    then remember --summary-json, so that an exit 3-6 still writes a summary there."""
    from onboard.sinks.base import check_output_paths

    def key_file(k: object) -> str | None:  # a key given as 64 hex digits is not a file
        return k if isinstance(k, str) and k and not (len(k) == 64 and all(
            c in "0123456789abcdefABCDEF" for c in k)) else None

    o = cfg.output
    fb = getattr(cfg, "fallback_gain", None)
    inputs = [("LOG", log), ("--gain", cfg.gain if cfg.gain is not None else str(shipped_gain_path())),
              ("--fallback-gain", fb if fb not in (None, "", "none") else None),
              ("--config", args.config), ("--airframe", args.airframe),
              ("--gain-key", key_file(getattr(cfg, "gain_key", None))),
              ("--require-signing", key_file(getattr(getattr(cfg, "input", None),
                                                     "require_signing_key", None))),
              ("--wind-cov-signing-key", key_file(o.wind_cov_signing_key))]
    outputs = [("--out", o.csv), ("--jsonl", o.jsonl), ("--summary-json", cfg.summary_json),
               ("--rerun", o.rerun if o.rerun is not None and o.rerun.endswith(".rrd") else None)]
    check_output_paths(outputs, inputs)
    args.summary_json_path = cfg.summary_json


def _error_summary(args: argparse.Namespace, exc: OnboardError) -> None:
    """On an exit 3-6, the --summary-json file says so (unless the run wrote its own)."""
    path = getattr(args, "summary_json_path", None)
    if not path or exc.exit_status < 3 or getattr(args, "summary_written", False):
        return
    args.summary_written = True
    try:
        _write_summary_json(path, {"mode": args.command, "stopped_by": f"error: {exc}",
                                   "error": str(exc)}, exc.exit_status)
    except OnboardError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr, flush=True)


def _run_failed(args: argparse.Namespace, pipe: Any, mode: str, what: str, exc: OnboardError) -> None:
    """A run stopped by an error (an output that cannot be written: exit 6): the summary of
    what was done, to stderr and --summary-json, with the exit status and the reason."""
    from onboard.summary import format_summary

    summary = pipe._summary(mode, what, f"error: {exc}", 0.0)
    summary["error"] = str(exc)
    print(format_summary(summary), file=sys.stderr, flush=True)
    path = getattr(args, "summary_json_path", None)
    if path:
        args.summary_written = True
        try:
            _write_summary_json(path, summary, exc.exit_status)
        except OnboardError as err:
            print(f"{PROG}: error: {err}", file=sys.stderr, flush=True)


def _no_valid_warning(summary: dict[str, Any], what: str) -> str | None:
    if summary["rows_valid"] > 0:
        return None
    reasons = summary.get("invalid_reasons") or {}
    top = ", ".join(f"{k} ×{v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])[:3])
    if summary["rows_written"] == 0:
        return f"no estimate rows from {what}: it has no attitude, position and actuator data to step on"
    return f"no valid estimate in {what}: no usable fixed-wing flight ({top or 'see reasons'})"


def _truncation_warning(counters: dict[str, Any], what: str) -> str | None:
    """A log cut short (its last record incomplete) is replayed up to the cut, with a warning."""
    if counters.get("tlog_truncated_tail") or counters.get("truncated"):
        return f"{what} is truncated (its last record is incomplete): replayed up to the cut"
    return None


# ----------------------------------------------------------------------------- commands
def cmd_replay(args: argparse.Namespace) -> int:
    cfg = _config_from_args(args)
    _check_paths(args, cfg, args.log)
    gain = load_gain(cfg.gain, args.airframe, cfg.gain_key, cfg.gain_max_mb)
    records, kind = open_log(args.log, cfg)
    from onboard.pipeline import Pipeline, PipelineConfig
    from onboard.summary import format_summary

    est = _estimator(gain, cfg, fallback=load_fallback(cfg, gain, args.airframe))
    files, net = _make_sinks(cfg, default_stdout=True)
    # A replay can wait for its sinks: every sink is written synchronously (no drops).
    # WIND_COV's wind_alt is the GLOBAL_POSITION_INT altitude: built only when it is sent
    builds = frozenset({"GLOBAL_POSITION_INT"}) if cfg.output.wind_cov is not None else frozenset()
    pipe = Pipeline(est, file_sinks=files + net, queued_sinks=(),
                    cfg=PipelineConfig(intake_batches=cfg.queues.intake_batches,
                                       sink_rows=cfg.queues.sink_rows, replay_builds=builds))
    try:
        summary = asyncio.run(pipe.run_replay(records, description=f"{kind} {args.log}",
                                              handle_signals=True))
    except OnboardError as exc:  # an output failed (exit 6): the summary of what was done
        if exc.exit_status == 6:
            _run_failed(args, pipe, "replay", f"{kind} {args.log}", exc)
        raise
    summary["stream_rates_hz"] = est.stream_rates()
    summary["source"] = {"decoder": dict(getattr(records, "counters", {}) or {}),
                         "msg_counts": dict(getattr(records, "msg_counts", {}) or {}),
                         "senders": dict(getattr(records, "senders", {}) or {})}
    warn = _no_valid_warning(summary, args.log)
    cut = _truncation_warning(summary["source"]["decoder"], args.log)
    summary["warnings"] = [w for w in [cut, warn, *summary.get("errors", [])] if w]
    print(format_summary(summary), file=sys.stderr, flush=True)
    args.summary_written = True
    _write_summary_json(cfg.summary_json, summary)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    cfg = _config_from_args(args)
    _check_paths(args, cfg, None)
    if not cfg.link.connect:
        raise _usage("run needs --connect URL (or link.connect in the config file)")
    from onboard.sources.live import parse_link_url, stream_plan

    url = parse_link_url(cfg.link.connect)  # ConfigError before anything is opened
    gain = load_gain(cfg.gain, args.airframe, cfg.gain_key, cfg.gain_max_mb)
    from onboard.pipeline import Pipeline, PipelineConfig
    from onboard.summary import format_summary

    st = cfg.streams
    att_hz = max(st.attitude_hz, float(gain.meta.rate_hz)) if st.attitude_hz > 0 else 0.0
    link_kw: dict[str, Any] = {
        "streams": stream_plan(
            att_hz, st.local_position_hz, st.servo_output_hz, st.heartbeat_hz,
            st.vfr_hud_hz if "V_a" in gain.meta.measurement_names else 0.0,
        ),
        "request_streams": st.request,
        "sysid": cfg.link.sysid,
        "compid": cfg.link.compid,
        "log": _say,
        **dict(zip(("target", "signing_key"), input_trust(cfg), strict=True)),
    }
    if cfg.link.via == "mavsdk":
        from onboard.sources.mavsdk_source import open_mavsdk_link

        source: LiveSource = open_mavsdk_link(url, **link_kw)
    else:
        from onboard.sources.live import open_link

        source = open_link(url, **link_kw)
    # What was requested is what the filter needs: a stream delivered at less than
    # min_rate_fraction of it makes the steps invalid ("rate: ..."), see onboard/stream_health.py.
    requested = ({"attitude": att_hz, "position": st.local_position_hz, "actuators": st.servo_output_hz}
                 if st.request else None)  # fmt: skip
    est = _estimator(gain, cfg, requested, load_fallback(cfg, gain, args.airframe))
    files, net = _make_sinks(cfg, default_stdout=True)
    pipe = Pipeline(est, file_sinks=files, queued_sinks=net,
                    cfg=PipelineConfig(intake_batches=cfg.queues.intake_batches,
                                       sink_rows=cfg.queues.sink_rows,
                                       status_interval_s=cfg.status_interval_s,
                                       outage_after_s=cfg.link.outage_after_s))

    def opened(src: LiveSource) -> None:
        verb = "listening on" if url.kind == "udpin" else "connected to"
        _say(f"{verb} {src.description}")

    try:
        summary = asyncio.run(pipe.run_live(source, duration_s=cfg.duration_s,
                                            handle_signals=True, on_open=opened))
    except OnboardError as exc:  # an output failed (exit 6): the summary of what was done
        if exc.exit_status == 6:
            pipe.close_sinks()
            _run_failed(args, pipe, "live", source.description, exc)
        raise
    finally:
        pipe.close_sinks()
    summary["stream_rates_hz"] = est.stream_rates()
    warn = None if summary["rows_written"] else "no estimate rows: nothing usable arrived on the link"
    summary["warnings"] = [w for w in [warn, *summary.get("errors", [])] if w]
    print(format_summary(summary), file=sys.stderr, flush=True)
    args.summary_written = True
    _write_summary_json(cfg.summary_json, summary,
                        5 if str(summary["stopped_by"]).startswith("link closed") else 0)
    if str(summary["stopped_by"]).startswith("link closed"):
        raise ConnectionError_(f"{summary['stopped_by']} ({source.description})")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        if args.command == "replay":
            return cmd_replay(args)
        return cmd_run(args)
    except OnboardError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        _error_summary(args, exc)
        return exc.exit_status
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        _quiet_stdout()
        print(f"{PROG}: error: output closed (broken pipe)", file=sys.stderr, flush=True)
        return 6
    except OSError as exc:
        name = f" {exc.filename}:" if getattr(exc, "filename", None) else ""
        print(f"{PROG}: error:{name} {exc.strerror or exc}", file=sys.stderr, flush=True)
        return 2
    except Exception as exc:  # a bug: one line, the traceback only when asked for
        if os.environ.get("ONBOARD_DEBUG"):
            raise
        text = str(exc).strip().splitlines()
        print(f"{PROG}: internal error: {type(exc).__name__}: {text[0] if text else ''} "
              "(set ONBOARD_DEBUG=1 for the traceback)", file=sys.stderr, flush=True)
        return 1


def _quiet_stdout() -> None:
    """After a broken pipe, point stdout at /dev/null so the interpreter's final flush is silent."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except OSError:
        pass
