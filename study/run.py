"""The whole study on one flight, step by step (the module docstring of `study` lists them).

`run_study` validates the configuration (nothing is written on a bad option), connects to Dask
if asked, and runs: the syntheses (study.synthesis), the flight through onboard's front end
(study.flight, study.segments), the Monte Carlo and gPC analyses of the nominal filter on the
results segment (study.montecarlo), one run of each gPC filter, the error against the truth
(study.metrics), the figures (study.figures), the truth check if asked (study.truth), and
writes report.json and report.md (study.report).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from study.config import FORMULATION_LABELS, StudyConfig
from study.errors import StudyConfigError
from study.executors import DaskRunner, connect_scheduler
from study.flight import StudyFlight, load_flight
from study.metrics import (
    PAPER_TABLE4,
    SETTLE_S,
    Metrics,
    pct_reduction,
    rel_diff_pct,
    trace_error,
    truth_at,
    var_metrics,
)
from study.montecarlo import CrossCheck, cross_check
from study.report import Report, write_report
from study.segments import FilterTrace, SegmentData, longest_segment, replay, run_on_segment
from study.synthesis import Syntheses, synthesize_filters
from study.timer import Timer

if TYPE_CHECKING:
    from offline_synth.linearize import Linearization
    from study.figures import StudyFigureData

Run = tuple[np.ndarray, np.ndarray]  # one filter from rest on the segment: mean wind NED, variance


@dataclass(frozen=True)
class _Segment:
    """The flight replayed through onboard with both filters, and its results segment."""

    tr_nom: FilterTrace
    tr_gpc: FilterTrace
    segs: list[SegmentData]
    seg: SegmentData

    @property
    def components(self) -> list[str]:
        if self.seg.north_south():
            return ["w_N", "w_E", "w_D"]
        return ["w_x (along track)", "w_y (cross track)", "w_z (down)"]

    @property
    def t_rel_s(self) -> np.ndarray:
        return self.seg.boot_s - self.seg.boot_s[0]


def run_study(cfg: StudyConfig) -> Report:
    """Run the whole study and write DIR/report.md, DIR/report.json and the figures."""
    cfg.validate()
    runner = connect_scheduler(cfg.scheduler, cfg.workers) if cfg.scheduler is not None else None
    try:
        return _run(cfg, runner)
    finally:
        if runner is not None:
            runner.close()


def _out_dir(cfg: StudyConfig) -> Path:
    out = Path(cfg.out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StudyConfigError(f"cannot create {out}: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK):
        raise StudyConfigError(f"{out} is not writable")
    return out


def _resolve_params(cfg: StudyConfig, lin: Linearization) -> StudyConfig:
    """--uncertain-params all: every uncertain coefficient of the linearization, by name."""
    if cfg.uncertain_params == ("all",):
        from offline_synth.uncertainty import all_uncertain_params

        return dataclasses.replace(cfg, uncertain_params=tuple(all_uncertain_params(lin)))
    return cfg


def _run(cfg: StudyConfig, runner: DaskRunner | None) -> Report:
    out = _out_dir(cfg)
    from offline_synth.airframe import load_airframe
    from offline_synth.linearize import linearize
    from study.figures import write_study_figures

    tm = Timer()
    t_all = time.perf_counter()
    af = load_airframe(None)
    lin = linearize(af)
    cfg = _resolve_params(cfg, lin)
    syn = synthesize_filters(cfg, af, lin, tm)  # 1. the syntheses
    rate = float(syn.nominal.gain.meta.rate_hz)
    flight = load_flight(cfg, out, tm)  # 2. the flight, through onboard's front end
    tr_nom, segs = tm.run("replay_nominal", lambda: replay(flight.records, syn.nominal.gain, record=True))
    tr_gpc, _ = tm.run("replay_gpc", lambda: replay(flight.records, syn.main.gain))
    sg = _Segment(tr_nom, tr_gpc, segs, longest_segment(segs))
    # 3. Monte Carlo of the nominal filter (Eq. 55) and its gPC analysis
    cc = cross_check(cfg, syn.main.design, syn.nominal.result.K, sg.seg, rate, tm, runner)
    nom_run = run_on_segment(syn.nominal.gain, sg.seg)
    # 4. one run of each gPC filter
    runs = {f: tm.run(f"gpc_run_{f}", functools.partial(run_on_segment, o.gain, sg.seg))
            for f, o in syn.gpc.items()}  # fmt: skip
    seg_truth = _segment_truth(flight, sg.seg)
    report = _report(cfg, runner, syn, flight, sg, cc, runs, nom_run, seg_truth)
    fig_data = _figure_data(cfg, sg, cc, runs, seg_truth)
    report["figures"] = tm.run("figures", lambda: write_study_figures(fig_data, out))
    if cfg.truth_flights:
        report["truth_check"] = tm.run("truth_check", lambda: _truth_check(cfg, syn, runner))
    report["timing_s"] = {
        **{k: round(v, 3) for k, v in tm.t.items()},
        "total": round(time.perf_counter() - t_all, 3),
    }
    write_report(report, out)
    return report


def _segment_truth(flight: StudyFlight, seg: SegmentData) -> dict[str, np.ndarray] | None:
    """The truth's low-passed and total wind (NED) on the segment's steps; None without truth."""
    if flight.truth is None:
        return None
    return {
        "lowpass": truth_at(flight.truth, seg.boot_s),
        "total": truth_at(flight.truth, seg.boot_s, "total"),
    }


def _table4(cfg: StudyConfig, syn: Syntheses, m_mc: Metrics, runs: dict[str, Run]) -> dict[str, Any]:
    """Table 4 under each formulation: the MC of the nominal filter vs what the gPC filter reports."""
    table4: dict[str, Any] = {}
    for f, (_, var_f) in runs.items():
        m_f = var_metrics(var_f)
        table4[f] = {
            "label": FORMULATION_LABELS[f],
            "gamma": float(syn.gpc[f].result.gamma),
            "gain_norm": float(np.linalg.norm(syn.gpc[f].result.K, 2)),
            "nominal": m_mc,
            "gpc": m_f,
            "pct_reduction": pct_reduction(m_mc, m_f),
        }
    return table4


def _errors(
    cfg: StudyConfig,
    flight: StudyFlight,
    sg: _Segment,
    cc: CrossCheck,
    runs: dict[str, Run],
    nom_run: Run,
    seg_truth: dict[str, np.ndarray] | None,
) -> dict[str, Any]:
    """5. Mean-wind error against the truth: the whole-flight replays and, on the results
    segment (rows >= SETTLE_S into it), every filter from rest; {} without truth."""
    if flight.truth is None or seg_truth is None:
        return {}
    sel = sg.t_rel_s >= SETTLE_S
    ref = seg_truth["lowpass"][sel]

    def seg_rms(m: np.ndarray) -> list[float]:
        if not sel.any():
            return [math.nan] * 3
        return [float(x) for x in np.sqrt(((m[sel] - ref) ** 2).mean(axis=0))]

    return {
        "whole_flight": {
            "nominal": trace_error(sg.tr_nom, flight.truth),
            cfg.formulation: trace_error(sg.tr_gpc, flight.truth),
        },
        "segment": {
            "nominal_run": seg_rms(nom_run[0]),
            "nominal_mc_mean": seg_rms(cc.mc.mean_mps @ sg.seg.R_ned_from_track.T),
            **{f: seg_rms(r[0]) for f, r in runs.items()},
        },
    }


def _crosscheck(cfg: StudyConfig, syn: Syntheses, cc: CrossCheck, m_mc: Metrics) -> dict[str, Any]:
    """report.json's crosscheck: the Monte Carlo against the gPC analyses of the nominal filter."""
    m_ga = var_metrics(cc.ga.var_m2ps2)
    m_hi = var_metrics(cc.ga_hi.var_m2ps2) if cc.ga_hi is not None else None
    stderr_fn = getattr(cc.mc, "metrics_stderr", None)
    n_xi = syn.main.design.model.n_xi
    return {
        "monte_carlo": m_mc,
        "gpc_analysis": m_ga,
        "rel_diff_pct": rel_diff_pct(m_mc, m_ga),
        "monte_carlo_stderr": stderr_fn() if callable(stderr_fn) else None,
        "order": cfg.order,
        "gpc_analysis_states": math.comb(n_xi + cfg.order, cfg.order) * cc.n_a,
        "high_order": cc.p_hi or None,
        "high_order_states": math.comb(n_xi + cc.p_hi, cc.p_hi) * cc.n_a if cc.p_hi else None,
        "gpc_analysis_high_order": m_hi,
        "rel_diff_high_order_pct": rel_diff_pct(m_mc, m_hi) if m_hi is not None else None,
        "samples": cc.mc.n_samples,
        "unstable": cc.mc.n_unstable,
        "unstable_fraction": cc.mc.unstable_fraction,
        "mean_max_abs_diff_mps": float(np.max(np.abs(cc.mc.mean_mps - cc.ga.mean_mps))),
    }


def _synthesis(syn: Syntheses) -> dict[str, Any]:
    """report.json's synthesis: gamma and ||K|| of every filter, states of the gPC ones."""
    nom = syn.nominal.result
    return {
        "nominal": {"gamma": float(nom.gamma), "gain_norm": float(np.linalg.norm(nom.K, 2))},
        **{
            f: {
                "gamma": float(o.result.gamma),
                "gain_norm": float(np.linalg.norm(o.result.K, 2)),
                "states": int(o.design.problem.n_states),
            }
            for f, o in syn.gpc.items()
        },
    }


def _executor(cfg: StudyConfig, runner: DaskRunner | None) -> str:
    if runner is None:
        return "serial" if cfg.workers == 1 else "process pool"
    return f"dask {cfg.scheduler} ({runner.n_workers} workers)"


def _segment(sg: _Segment) -> dict[str, Any]:
    seg = sg.seg
    return {
        "index": seg.index,
        "start_boot_s": float(seg.boot_s[0]),
        "duration_s": seg.duration_s,
        "steps": int(seg.boot_s.size),
        "heading_deg": seg.heading_deg,
        "north_south": seg.north_south(),
        "segments_in_flight": len(sg.segs),
    }


def _report(
    cfg: StudyConfig,
    runner: DaskRunner | None,
    syn: Syntheses,
    flight: StudyFlight,
    sg: _Segment,
    cc: CrossCheck,
    runs: dict[str, Run],
    nom_run: Run,
    seg_truth: dict[str, np.ndarray] | None,
) -> Report:
    """report.json before the figures, the truth check and the timing are filled in."""
    m_mc = var_metrics(cc.mc.var_m2ps2)
    model = syn.main.design.model
    return {
        "format": "windgpc-study/1",
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, "
        f"python {platform.python_version()}",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
        "flight": flight.meta,
        "uncertain": list(model.labels),
        "uncertain_kind": model.kind,
        "executor": _executor(cfg, runner),
        "segment": _segment(sg),
        "components": sg.components,
        "synthesis": _synthesis(syn),
        "crosscheck": _crosscheck(cfg, syn, cc, m_mc),
        "table4": _table4(cfg, syn, m_mc, runs),
        "paper_table4": PAPER_TABLE4,
        "mean_wind_error": _errors(cfg, flight, sg, cc, runs, nom_run, seg_truth),
        "timing_s": {},
        "figures": [],
        "truth_check": None,
    }


def _figure_data(
    cfg: StudyConfig,
    sg: _Segment,
    cc: CrossCheck,
    runs: dict[str, Run],
    seg_truth: dict[str, np.ndarray] | None,
) -> StudyFigureData:
    from study.figures import StudyFigureData

    R = sg.seg.R_ned_from_track
    return StudyFigureData(
        t_s=sg.t_rel_s,
        components=sg.components,
        trajectories=cc.trajectories,
        mc_mean=cc.mc.mean_mps @ R.T,
        mc_var=cc.mc.var_m2ps2,
        ga_mean=cc.ga.mean_mps @ R.T,
        ga_var=cc.ga.var_m2ps2,
        gpc_mean=runs[cfg.formulation][0],
        gpc_var=runs[cfg.formulation][1],
        gpc_label=f"gPC H∞ ({cfg.formulation})",
        other_var={f: r[1] for f, r in runs.items() if f != cfg.formulation},
        truth_lowpass=None if seg_truth is None else seg_truth["lowpass"],
        truth_total=None if seg_truth is None else seg_truth["total"],
    )


def _truth_check(cfg: StudyConfig, syn: Syntheses, runner: DaskRunner | None) -> dict[str, Any]:
    from study.truth import TruthCheckConfig, run_truth_check

    return run_truth_check(
        cfg.truth_flights,
        syn.nominal.gain,
        syn.nominal.result.K,
        {cfg.formulation: syn.main.gain},
        syn.main.design,
        TruthCheckConfig(duration_s=cfg.truth_duration_s, seed0=1000 + cfg.seed),
        workers=cfg.workers,
        progress=cfg.progress,
        runner=runner,
    )
