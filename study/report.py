"""The study's outputs as files: report.json (JSON-safe) and report.md (Markdown).

`report_markdown` renders a report dict (the one run.run_study writes to report.json) section
by section; it reads nothing but that dict, so a saved report.json can be rendered again.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from study.metrics import METRICS, ZERO_VAR_M2PS2

Report = dict[str, Any]  # the report.json object (format windgpc-study/1)


def json_safe(x: Any) -> Any:
    """JSON-safe: non-finite floats become None, numpy scalars Python ones, tuples lists."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_report(r: Report, out: Path) -> None:
    """DIR/report.json and DIR/report.md."""
    (out / "report.json").write_text(json.dumps(json_safe(r), indent=2, allow_nan=False) + "\n")
    (out / "report.md").write_text(report_markdown(r))


def _f(x: float | None, nd: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    if abs(x) < ZERO_VAR_M2PS2:
        return "0"
    return f"{x:.{nd}g}" if abs(x) < 1e-3 and x != 0 else f"{x:.{nd}f}"


def table4_markdown(t: dict[str, Any], comp: Sequence[str]) -> str:
    """One formulation's Table 4: Max, RMS, Avg variance and % Delta per filter and component."""
    lines = [
        "| Filter | Component | Max | % Δ | RMS | % Δ | Avg | % Δ |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for who, name in (("nominal", "H∞ nom (MC)"), ("gpc", "H∞ gPC (reported)")):
        for i, c in enumerate(comp):
            cells = []
            for m in METRICS:
                cells.append(_f(t[who][m][i]))
                p = t["pct_reduction"][m][i]
                cells.append(
                    "—" if who == "nominal" else ("n/a" if p is None or not math.isfinite(p) else f"{p:.1f}")
                )
            lines.append(f"| {name if i == 0 else ''} | {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _na(x: float | None, nd: int = 3) -> str:
    """A figure that may be absent (the total σ before the runtime reports it): 'n/a'."""
    return "n/a" if x is None or not math.isfinite(x) else _f(x, nd)


def truth_check_markdown(tc: dict[str, Any]) -> str:
    """The truth check's table per condition and filter: the parametric σ the filter reports and
    the runtime's total σ (issue #14; n/a where the rows carry none) beside the actual error:
    its spread across flights, its RMS and its mean; the total σ's ±2σ coverage."""
    lines = [
        "| Condition | Filter | Flights | Parametric σ (N, E, D) m/s | Total σ (N, E, D) m/s "
        "| Actual error spread σ (N, E, D) m/s | RMS error (N, E, D) m/s | Mean error (bias) (N, E, D) m/s "
        "| Horizontal RMS error m/s | Rows within ±2 total σ |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cond, per in tc["conditions"].items():
        for name, r in per["filters"].items():

            def trio(v: Sequence[float | None] | None, na: bool = False) -> str:
                if v is None or (na and all(x is None or not math.isfinite(x) for x in v)):
                    return "n/a"
                return ", ".join((_na if na else _f)(x, 3) for x in v)

            lines.append(
                f"| {cond} | {name} | {per['flights']} | {trio(r['reported_sigma_mps'])} | "
                f"{trio(r.get('total_sigma_mps'), na=True)} | {trio(r['spread_sigma_mps'])} | "
                f"{trio(r.get('rms_error_mps'), na=True)} | {trio(r['bias_mps'])} | {_f(r['hrms_mps'], 3)} | "
                f"{_na(r.get('total_coverage_2sigma'))} |"
            )
    return "\n".join(lines)


def _header_md(r: Report) -> list[str]:
    s = r["segment"]
    return [
        "# Wind-estimate variance study: nominal vs gPC H∞ (paper Table 4, Figs. 3, 5-8)",
        "",
        f"Created {r['created_utc']} on {r['machine']}.",
        f"Flight: {json.dumps(r['flight'])}. "
        + (
            "Uncertain Table 5 coefficients (correlated A and B entries)"
            if r.get("uncertain_kind") == "params"
            else "Uncertain A entries"
        )
        + f" ({len(r['uncertain'])}): {', '.join(r['uncertain'])}; "
        f"order p = {r['config']['order']}; gPC synthesis solver `{r['config'].get('solver', 'dense')}`; "
        f"gPC filter of the figures: `{r['config']['formulation']}`; "
        f"Monte Carlo on: {r.get('executor', '?')}.",
        f"Results segment (the longest valid straight, as the paper's Fig. 4 segment): #{s['index']} of "
        f"{s['segments_in_flight']}, {s['duration_s']:.1f} s ({s['steps']} steps), heading "
        f"{s['heading_deg']:.1f}°"
        + (
            " (north-south: track-frame variances are those of w_N, w_E, w_D)."
            if s["north_south"]
            else " (not north-south: track-frame components)."
        ),
        "Inputs: the perturbations (Δu, Δy) onboard's front end (onboard.estimator) fed its filter step on "
        "that segment; every filter below starts from rest at the segment start.",
        "",
    ]


def _crosscheck_table_md(r: Report) -> list[str]:
    comp, cc = r["components"], r["crosscheck"]
    out = [
        "## gPC analysis vs Monte Carlo of the nominal filter (cross-check)",
        "",
        f"Monte Carlo: {cc['samples']} draws of ξ, {cc['unstable']} unstable (A(ξ) − K C not Hurwitz, "
        f"{100 * cc['unstable_fraction']:.2f} %) left out of the statistics; gPC analysis: one run of the "
        f"order-{r['config']['order']} Galerkin system. Largest difference of the means: "
        f"{_f(cc['mean_max_abs_diff_mps'])} m/s.",
        "",
        f"| Component | Metric | Monte Carlo | MC std. error | gPC analysis p = {r['config']['order']} | Δ % "
        f"| gPC analysis p = {cc['high_order'] or '— (too large)'} | Δ % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    se = cc.get("monte_carlo_stderr") or {}
    for i, c in enumerate(comp):
        for m in METRICS:
            out.append(
                f"| {c} | {m} | {_f(cc['monte_carlo'][m][i])} | {_f(se[m][i]) if se else '—'} "
                f"| {_f(cc['gpc_analysis'][m][i])} | {_f(cc['rel_diff_pct'][m][i], 2)} "
                f"| {_f(cc['gpc_analysis_high_order'][m][i]) if cc['gpc_analysis_high_order'] else '—'} "
                f"| {_f(cc['rel_diff_high_order_pct'][m][i], 2) if cc['rel_diff_high_order_pct'] else '—'} |"
            )
    return out


def _worst_abs(d: dict[str, list[float | None]] | None) -> float:
    """The largest finite |x| of a metrics dict (NaN if none)."""
    return max(
        (abs(x) for m in METRICS for x in (d or {}).get(m, []) if x is not None and math.isfinite(x)),
        default=math.nan,
    )


def _crosscheck_md(r: Report) -> list[str]:
    cc = r["crosscheck"]
    worst = _worst_abs(cc["rel_diff_pct"])
    worst_hi = _worst_abs(cc["rel_diff_high_order_pct"])
    verdict = "within" if worst <= 5 else "NOT within"
    return [
        *_crosscheck_table_md(r),
        "",
        f"Worst disagreement at p = {r['config']['order']}: {worst:.2f} % ({verdict} the 5 % target), at "
        + (f"p = {cc['high_order']}: {worst_hi:.2f} %" if cc["high_order"] else
         f"no higher order (its Galerkin system would exceed {r['config']['high_order_max_states']} states)")
        + " (components with no parametric variance, shown 0, "
        "excluded). With Gaussian ξ the metrics are dominated by draws near the stability boundary of "
        "A(ξ) − K C: the Monte Carlo's own standard error is several % and the Hermite expansion "
        "converges slowly (see offline_synth/analysis.py).",
        "",
    ]  # fmt: skip


def _table4_md(r: Report) -> list[str]:
    out = [
        "## Table 4: variance of the wind estimates (m²/s²), % reduction from the nominal filter",
        "",
        "The nominal row is the Monte Carlo variance of the nominal filter over ξ (Eq. 55); the gPC row is "
        "the variance the gPC filter reports for itself in one run (Eq. 31). Paper (its flight): w_N avg "
        "0.374 → 0.282, −24.5 %; max −11.9 %, RMS −23.2 %. A component shown 0 with % Δ n/a has no "
        "parametric variance at all: the uncertain entries do not reach it (the longitudinal entries "
        "7,7 9,7 11,7 do not move the cross-track wind of a linear model whose lateral and longitudinal "
        "parts decouple; the paper's w_E variance is the along-track one seen through a heading off "
        "north).",
        "",
    ]
    if r["config"].get("solver") == "structured":
        out += [
            "Only `blockwise` here: the structured Riccati solver (the route that reaches thousands of "
            "states) is blockwise only; `exact` and `eps` need the dense route.",
            "",
        ]
    nom = r["synthesis"]["nominal"]
    for f, t in r["table4"].items():
        out += [
            f"### `{f}`: {t['label']}",
            "",
            f"γ = {t['gamma']:.4g}, ‖K‖ = {t['gain_norm']:.4g} (nominal: γ = "
            f"{nom['gamma']:.4g}, ‖K‖ = {nom['gain_norm']:.4g}).",
            "",
            table4_markdown(t, r["components"]),
            "",
        ]
    return out


def _error_md(r: Report) -> list[str]:
    e = r["mean_wind_error"]
    if not e:
        no_truth = "No truth for this flight (give --truth FILE with a sitl truth CSV)."
        return ["## Mean-wind error", "", no_truth, ""]

    def trio(v: Any, nd: int = 3) -> str:
        if v is None or all(x is None or not math.isfinite(x) for x in v):
            return "n/a"
        return ", ".join(_f(a, nd) for a in v)

    out = [
        "## Mean-wind RMS error against the truth (low-passed wind), beside the error bars the rows carry",
        "",
        "Whole flight: every valid row (the runtime gates the rows that have not converged), and the rows "
        "≥ 20 s into their segment beside it. Parametric σ: sqrt of the mean variance the rows report "
        "(n/a: the filter computes none); total σ: sqrt of the mean total error variance (noise-driven + "
        "parametric, issue #14; n/a: the rows carry none), and the fraction of row components within "
        "±2 total σ. Results segment: each filter from rest, rows ≥ 20 s into it.",
        "",
        "| Where | Filter | Rows | RMS error N, E, D (m/s) | Horizontal RMS (m/s) | Bias N, E, D (m/s) "
        "| Parametric σ N, E, D (m/s) | Total σ N, E, D (m/s) | Within ±2 total σ "
        "| Horizontal RMS, rows ≥ 20 s (m/s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, x in e["whole_flight"].items():
        st = x.get("settled") or {}
        cov = x.get("total_coverage_2sigma")
        within = "n/a" if cov is None or not math.isfinite(cov) else _f(cov, 3)
        out.append(
            f"| whole flight (onboard replay) | {name} | {x['rows']} | {trio(x['rms_ned_mps'])} "
            f"| {_f(x['hrms_mps'], 3)} | {trio(x['bias_ned_mps'])} | {trio(x.get('parametric_sigma_mps'))} "
            f"| {trio(x.get('total_sigma_mps'))} | {within} "
            f"| {_f(st.get('hrms_mps'), 3)} |"
        )
    for name, v in e["segment"].items():
        out.append(f"| results segment (from rest) | {name} | — | {trio(v)} | — | — | — | — | — | — |")
    out.append("")
    return out


def _truth_check_md(r: Report) -> list[str]:
    tc = r.get("truth_check")
    if not tc:
        return []
    return [
        "## Truth check: reported parametric and total σ vs the actual error (spread across θ draws, RMS)",
        "",
        tc.get("description", ""),
        "",
        truth_check_markdown(tc),
        "",
        tc.get("verdict", ""),
        "",
    ]


def _figures_timing_md(r: Report) -> list[str]:
    out = ["## Figures", ""]
    for fig in r["figures"]:
        out.append(f"- `{fig['file']}`: {fig['caption']}")
    out += ["", "## Timing (s, wall clock on a shared machine)", "", "| Step | s |", "|---|---|"] + [
        f"| {k} | {v:.2f} |" for k, v in r["timing_s"].items()
    ]
    ratio = r["timing_s"].get("monte_carlo", math.nan) / max(
        r["timing_s"].get("gpc_analysis", math.nan), 1e-9
    )
    out += ["", f"Monte Carlo / gPC analysis time: {ratio:.1f}x.", ""]
    return out


def report_markdown(r: Report) -> str:
    """report.md: header, cross-check, Table 4 per formulation, errors, truth check, figures, timing."""
    sections = (_header_md, _crosscheck_md, _table4_md, _error_md, _truth_check_md, _figures_timing_md)
    return "\n".join(line for section in sections for line in section(r))
