"""The study's flight: a given log (with its truth, if any) or a sitl flight flown for it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.records import Received
from study.config import StudyConfig
from study.segments import read_records
from study.timer import Timer


@dataclass(frozen=True)
class StudyFlight:
    """The decoded records, the truth (sitl truth CSV columns; None without one) and what
    report.json says of the flight."""

    records: list[Received]
    truth: dict[str, np.ndarray] | None
    meta: dict[str, Any]


def fly(cfg: StudyConfig, out: Path) -> tuple[str, str, dict[str, Any]]:
    """Fly cfg.sitl into DIR/flight.tlog and DIR/flight_truth.csv: (tlog, truth, meta)."""
    from sitl.scenario import FlightConfig
    from sitl.scenario import fly as sitl_fly

    tlog, truth = out / "flight.tlog", out / "flight_truth.csv"
    s = sitl_fly(
        FlightConfig(
            scenario=cfg.sitl or "passes",
            seed=cfg.seed,
            duration_s=cfg.duration_s,
            pass_length_m=cfg.pass_length_m,
            params=cfg.params,
            turbulence=cfg.turbulence,
            wind_ned_mps=cfg.wind_ned_mps,
            tlog_path=str(tlog),
            truth_path=str(truth),
        )
    )
    meta = {
        "scenario": s.scenario,
        "seed": s.seed,
        "duration_s": s.duration_s,
        "params": cfg.params,
        "draws": s.draws,
        "turbulence": cfg.turbulence,
        "wind_ned_mps": list(cfg.wind_ned_mps),
        "wall_s": s.wall_s,
    }
    return str(tlog), str(truth), meta


def load_flight(cfg: StudyConfig, out: Path, tm: Timer) -> StudyFlight:
    """Step 2 of the study, up to the replay: fly (--sitl) or take (--flight) the log, decode it,
    and read the truth where there is one."""
    truth_path = cfg.truth
    if cfg.sitl is not None:
        log, truth_path, meta = tm.run("sitl_flight", lambda: fly(cfg, out))
    else:
        log = cfg.flight or ""
        meta = {"log": log}
    records = tm.run("decode", lambda: read_records(log))
    truth = None
    if truth_path:
        from sitl.score import read_truth

        truth = read_truth(truth_path)
    return StudyFlight(records, truth, meta)
