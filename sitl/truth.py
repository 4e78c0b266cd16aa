"""Truth record: CSV of time, true wind (total, bulk mean, low-passed; NED), true states, inputs,
and a JSON sidecar (true theta, seed, scenario, number of parameter draws, configuration).

Columns (units in the names):
  t_s, time_boot_us,
  wind_total_{n,e,d}_mps, wind_mean_{n,e,d}_mps, wind_lowpass_{n,e,d}_mps,
  the 12 states of Eq. (15) named as offline_synth.dynamics.STATE_NAMES with units,
  actual actuator positions delta_{T,a,e,r} and commanded ones cmd_delta_{T,a,e,r},
  airspeed_mps, segment (path segment index), segment_kind (straight|turn), cross_track_m.
The sidecar sits beside the CSV with the suffix .json (out.csv -> out.json).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from sitl.errors import OutputError

_STATE_COLUMNS = (
    "X_N_m", "X_E_m", "X_D_m", "phi_rad", "theta_rad", "psi_rad",
    "u_r_mps", "v_r_mps", "w_r_mps", "p_radps", "q_radps", "r_radps",
)  # fmt: skip
_INPUTS = ("delta_T", "delta_a_rad", "delta_e_rad", "delta_r_rad")
COLUMNS: tuple[str, ...] = (
    "t_s", "time_boot_us",
    "wind_total_n_mps", "wind_total_e_mps", "wind_total_d_mps",
    "wind_mean_n_mps", "wind_mean_e_mps", "wind_mean_d_mps",
    "wind_lowpass_n_mps", "wind_lowpass_e_mps", "wind_lowpass_d_mps",
    *_STATE_COLUMNS,
    *_INPUTS,
    *(f"cmd_{c}" for c in _INPUTS),
    "airspeed_mps", "segment", "segment_kind", "cross_track_m",
)  # fmt: skip


def sidecar_path(csv_path: str | Path) -> Path:
    return Path(csv_path).with_suffix(".json")


class TruthWriter:
    """Writes the truth CSV row by row; `write_sidecar` writes the JSON beside it."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._f = open(self.path, "w", newline="")
        except OSError as exc:
            raise OutputError(f"cannot write truth {self.path}: {exc.strerror or exc}") from None
        self._w = csv.writer(self._f)
        self._w.writerow(COLUMNS)
        self.rows = 0

    def row(
        self,
        t_s: float,
        time_boot_us: int,
        wind_total: Sequence[float],
        wind_mean: Sequence[float],
        wind_lowpass: Sequence[float],
        x: Sequence[float],
        u_act: Sequence[float],
        u_cmd: Sequence[float],
        airspeed_mps: float,
        segment: int,
        segment_kind: str,
        cross_track_m: float,
    ) -> None:
        vals: list[object] = [f"{t_s:.4f}", time_boot_us]
        vals += [f"{v:.6f}" for v in (*wind_total, *wind_mean, *wind_lowpass)]
        vals += [repr(float(v)) for v in x]
        vals += [f"{v:.8f}" for v in (*u_act, *u_cmd)]
        vals += [f"{airspeed_mps:.5f}", segment, segment_kind, f"{cross_track_m:.4f}"]
        self._w.writerow(vals)
        self.rows += 1

    def write_sidecar(self, meta: Mapping[str, Any]) -> Path:
        p = sidecar_path(self.path)
        try:
            p.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        except OSError as exc:
            raise OutputError(f"cannot write {p}: {exc.strerror or exc}") from None
        return p

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
