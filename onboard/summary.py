"""What a run reports at its end: build_summary, the dict the CLI writes as JSON, and
format_summary, the lines it prints to stderr. (Its rates are by record kind:
:mod:`onboard.record_kinds`.)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from onboard.rates import RateMeter
from onboard.sinks.base import Sink
from onboard.sinks.queued import QueuedSink, sink_name


def build_summary(
    mode: str, description: str, reason: str, elapsed_s: float, *, estimator: Mapping[str, object],
    file_sinks: Sequence[Sink], queued: Sequence[QueuedSink], records_in: int, rows_written: int,
    rows_valid: int, rates: RateMeter, intake_dropped_batches: int, intake_dropped_records: int,
    intake_max_queued: int,
) -> dict[str, Any]:  # fmt: skip
    """The summary dict of a run (``mode`` "replay" or "live"; the caller adds "source" and
    "errors"): rows, invalid reasons, rates, the estimator's counters (``estimator``: its
    Estimator.summary()), drops, sinks."""
    sinks: dict[str, object] = {sink_name(s): {"written": getattr(s, "rows_written", None), "dropped": 0}
                                for s in file_sinks}  # fmt: skip
    for qs in queued:
        sinks[qs.name] = qs.stats()
    reasons = estimator.get("invalid_reasons")
    return {
        "mode": mode,
        "input": description,
        "stopped_by": reason,
        "elapsed_s": elapsed_s,
        "records_in": records_in,
        "rows_written": rows_written,
        "rows_valid": rows_valid,
        "rows_invalid": rows_written - rows_valid,
        "invalid_reasons": dict(reasons) if isinstance(reasons, Mapping) else {},
        "rates_hz": rates.rates(),
        "estimator": estimator,
        "drops": {
            "intake_batches": intake_dropped_batches,
            "intake_records": intake_dropped_records,
            "intake_max_queued": intake_max_queued,
            "sinks": {qs.name: qs.dropped for qs in queued},
        },
        "sinks": sinks,
    }


# ---------------------------------------------------------------------------- summary text
def _fmt_rate(v: float | int | None) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.1f}"


#: Link-trust counters (issue #17 items 1, 3, 4, 9, 11) shown when non-zero: the decoder's, the
#: udpout link's (source), the pipeline's (top level).
_LINK_COUNTERS = ("out_of_sequence", "other_sender", "unsigned_rejected", "bad_signature")


def _link_line(s: Mapping[str, Any], src: Mapping[str, Any], dec: object) -> str | None:
    """"  other systems on the link: 2:1 (N frames), ...; <counter> <n>, ..." (None: nothing to
    say: no other sender and every counter 0)."""
    senders = src.get("senders") if isinstance(src, Mapping) else None
    others = senders.get("others") if isinstance(senders, Mapping) else None
    shown = [f"{k} ({v.get('frames', 0)} frames)" for k, v in (others or {}).items()]
    counts = [(k, dec.get(k)) for k in _LINK_COUNTERS] if isinstance(dec, Mapping) else []
    counts += [("foreign_datagrams", src.get("foreign_datagrams")),
               ("link_outage_rows", s.get("link_outage_rows"))]
    nonzero = [f"{k} {v}" for k, v in counts if isinstance(v, int) and v]
    if not shown and not nonzero:
        return None
    return ("  other systems on the link: " + (", ".join(shown) or "none")
            + ("; " + ", ".join(nonzero) if nonzero else ""))


def format_summary(s: Mapping[str, Any]) -> str:
    """The end-of-run summary printed to stderr (a few lines)."""
    lines = [
        f"onboard {s['mode']}: {s['input']} — stopped by {s['stopped_by']} after {s['elapsed_s']:.1f} s",
        f"  rows written {s['rows_written']} (valid {s['rows_valid']}, invalid {s['rows_invalid']}); "
        f"records {s['records_in']}",
    ]
    reasons = s.get("invalid_reasons") or {}
    if reasons:
        top = sorted(reasons.items(), key=lambda kv: -kv[1])[:6]
        lines.append("  invalid: " + "; ".join(f"{k} ×{v}" for k, v in top))
    rates = s.get("rates_hz") or {}
    if rates:
        lines.append("  rates (Hz, mean / last window; ×N: too few or too close to rate): " + ", ".join(
            f"{k} {_fmt_rate(v.get('mean_hz'))}/{_fmt_rate(v.get('window_hz'))}"
            if v.get("mean_hz") is not None or not v.get("count") else f"{k} ×{v.get('count')}"
            for k, v in sorted(rates.items())))
    src = s.get("source") or {}
    dec = src.get("decoder") if isinstance(src.get("decoder"), Mapping) else src
    if isinstance(dec, Mapping):
        keys = ("frames_ok", "bad_crc", "lost", "duplicate", "reordered", "junk_bytes")
        shown = [f"{k} {dec[k]}" for k in keys if k in dec]
        if shown:
            lines.append("  decoder: " + ", ".join(shown))
    link = _link_line(s, src, dec)
    if link:
        lines.append(link)
    req = src.get("requests") if isinstance(src, Mapping) else None
    if req:
        lines.append("  requested: " + ", ".join(f"{k} {v['rate_hz']:g} Hz (sent {v['sent']})"
                                                 for k, v in req.items()))
    est = s.get("estimator") or {}
    est_keys = ("steps", "valid_steps", "segments", "duplicates", "reordered", "reboots",
                "skipped_steps", "bad_values")
    lines.append("  estimator: " + ", ".join(f"{k} {est[k]}" for k in est_keys if k in est))
    air = est.get("airspeed")  # (issue #17 item 10: a no-airspeed fallback gain ran beside the gain)
    if isinstance(air, Mapping):
        jump = air.get("max_switch_jump_mps")
        st = air.get("status_steps") or {}
        lines.append(
            f"  airspeed: on the airspeed gain {air['time_on_airspeed_gain_s']:.1f} s, on the fallback "
            f"{air['time_on_fallback_gain_s']:.1f} s, blending {air['time_blending_s']:.1f} s; switches "
            f"{air['switches']}" + ("" if jump is None else f" (largest jump {jump:.2f} m/s)")
            + "; steps by status: " + (", ".join(f"{k} {v}" for k, v in st.items()) or "none"))
    con = est.get("consistency")  # (issue #18: the gain against the aircraft's motion)
    if isinstance(con, Mapping):
        from onboard.consistency import summary_line

        lines.append("  " + summary_line(con))
    d = s.get("drops") or {}
    sink_drops = d.get("sinks") or {}
    lines.append(f"  drops: intake {d.get('intake_records', 0)} records"
                 + "".join(f", {k} {v} rows" for k, v in sink_drops.items()))
    for name, st in (s.get("sinks") or {}).items():
        if st.get("error"):
            lines.append(f"  warning: sink {name}: {st['error']}")
    for w in s.get("warnings") or []:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
