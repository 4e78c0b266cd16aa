"""What one study runs on: the flight, the uncertain set, the Monte Carlo and the outputs.

`StudyConfig.validate` is every check that can fail before any work (nothing is written on a
bad option); `synth_config` turns it into offline_synth's SynthConfig for each filter.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

from study.errors import FlightError, GainFileError, StudyConfigError

FORMULATION_LABELS: dict[str, str] = {
    "blockwise": "the exogenous noise enters every coefficient block independently "
    "(G_b = I (x) G, F_b = I (x) F): each coefficient's measurements Y_j are as noisy as the real ones. "
    "The reading of the paper that reproduced its ~25 % in an independent prototype",
    "exact": "the Galerkin G, F as projected (Eq. 40c, 40f): noise only in the zeroth block, the "
    "higher-coefficient outputs Y_j = 0 are noise-free, fictitious measurements (R singular there; "
    "the Riccati route regularizes it with eps_reg)",
    "eps": "the Galerkin G, F plus noise of weight eps on every higher-coefficient measurement "
    "channel (regular; eps -> 0 recovers exact)",
}
if TYPE_CHECKING:
    from offline_synth.synth import SynthConfig

HIGH_ORDER_MAX_STATES = 2000  # the extra, higher-order gPC cross-check is skipped above this size


@dataclass(frozen=True)
class StudyConfig:
    out_dir: str
    flight: str | None = None  # a .tlog / .ulg
    truth: str | None = None  # truth CSV of that flight (sitl), optional
    sitl: str | None = None  # a sitl scenario to fly instead
    seed: int = 1
    duration_s: float = 300.0
    pass_length_m: float = 1600.0  # sitl passes: 80 s straights (a long results segment)
    params: str = "sampled"  # sitl: the truth's theta (Table 5 draw) or nominal
    turbulence: str = "moderate"
    wind_ned_mps: tuple[float, float, float] = (3.0, -2.0, 0.0)
    samples: int = 1000
    uncertain: tuple[tuple[int, int], ...] | None = None  # None: the paper's 7,7 9,7 11,7
    uncertain_params: tuple[str, ...] | None = None  # Table 5 coefficients instead; ("all",): every one
    solver: str = "dense"  # the gPC synthesis' Riccati solver: dense | structured (blockwise only)
    order: int = 2
    formulation: str = "blockwise"  # the gPC filter of Figs. 5-8 and the truth check
    formulations: tuple[str, ...] = ("blockwise", "exact", "eps")  # Table 4 under each
    gain_nominal: str | None = None
    gain_gpc: str | None = None
    workers: int | None = None
    progress: bool = True
    truth_flights: int = 0
    truth_duration_s: float = 45.0
    n_trajectories: int = 40
    high_order: int | None = None  # the second gPC analysis' order (default min(order + 2, 4); 0: none)
    high_order_max_states: int = HIGH_ORDER_MAX_STATES  # ... lowered (or skipped) to stay within this
    scheduler: str | None = None  # Dask distributed address, or "local" (a LocalCluster); None: processes

    def validate(self) -> None:
        """Every check that needs no work; the first failure is raised (a StudyError)."""
        self._validate_options()
        self._validate_uncertain()
        self._validate_files()

    def _validate_options(self) -> None:
        if (self.flight is None) == (self.sitl is None):
            raise StudyConfigError("give exactly one of --flight LOG or --sitl SCENARIO")
        if self.samples < 2:
            raise StudyConfigError(f"--samples must be >= 2, got {self.samples}")
        if self.formulation not in FORMULATION_LABELS:
            raise StudyConfigError(
                f"unknown formulation {self.formulation!r} ({', '.join(FORMULATION_LABELS)})"
            )
        if not (isinstance(self.order, int) and 1 <= self.order <= 6):
            raise StudyConfigError(f"--order must be an integer 1..6, got {self.order!r}")

    def _validate_uncertain(self) -> None:
        if self.uncertain is not None and self.uncertain_params is not None:
            raise StudyConfigError("give at most one of --uncertain and --uncertain-params")
        if self.uncertain_params is not None and not self.uncertain_params:
            raise StudyConfigError("no uncertain coefficients given")
        if self.uncertain_params is not None and self.uncertain_params != ("all",):
            from offline_synth.airframe import COEFFICIENT_NAMES

            bad = [n for n in self.uncertain_params if n not in COEFFICIENT_NAMES]
            if bad:
                raise StudyConfigError(
                    f"unknown coefficient(s) {', '.join(bad)} (known: {', '.join(COEFFICIENT_NAMES)})"
                )
        from offline_synth.synth import SOLVERS

        if self.solver not in SOLVERS:
            raise StudyConfigError(f"unknown solver {self.solver!r} ({', '.join(SOLVERS)})")
        if self.solver == "structured" and self.formulation != "blockwise":
            raise StudyConfigError("--solver structured needs --formulation blockwise")
        if self.scheduler is not None and not self.scheduler.strip():
            raise StudyConfigError("--scheduler needs an address (tcp://HOST:PORT) or 'local'")

    def _validate_files(self) -> None:
        if self.sitl is not None:
            from sitl.scenario import SCENARIOS

            if self.sitl not in SCENARIOS:
                raise StudyConfigError(f"unknown sitl scenario {self.sitl!r} ({', '.join(SCENARIOS)})")
            if not self.duration_s > 0:
                raise StudyConfigError(f"--duration must be > 0 s, got {self.duration_s:g}")
        if self.flight is not None and not os.path.isfile(self.flight):
            raise FlightError(f"{self.flight}: no such flight log")
        if self.truth is not None and not os.path.isfile(self.truth):
            raise FlightError(f"{self.truth}: no such truth file")
        for g in (self.gain_nominal, self.gain_gpc):
            if g is not None and not os.path.isfile(g):
                raise GainFileError(f"{g}: no such gain file")
        if self.truth_flights < 0:
            raise StudyConfigError(f"--truth-flights must be >= 0, got {self.truth_flights}")


def synth_config(cfg: StudyConfig, formulation: str, nominal: bool = False) -> SynthConfig:
    """The synthesis of one of the study's filters: the nominal one (no uncertainty, dense
    solver) or the gPC one under `formulation` on the configured uncertain set."""
    from offline_synth.synth import SynthConfig
    from offline_synth.uncertainty import PAPER_ENTRIES

    entries = cfg.uncertain if cfg.uncertain is not None else PAPER_ENTRIES
    if nominal:
        kind = "none"
    else:
        kind = "params" if cfg.uncertain_params is not None else "entries"
    return SynthConfig(
        uncertain_kind=kind,
        entries=tuple(entries),
        params=tuple(cfg.uncertain_params or ()) if kind == "params" else (),
        order=cfg.order,
        formulation=formulation,
        solver="dense" if nominal else cfg.solver,
    )
