"""The linearization report of `python -m offline_synth linearize` (Table 3 layout)."""

from __future__ import annotations

from typing import Any

from offline_synth.airframe import Airframe
from offline_synth.dynamics import STATE_NAMES
from offline_synth.linearize import Linearization, uncertain_entries

#: Table 3 of the paper: (row, col) 1-based -> (mean, sigma). The published check of Eq. (25)-(26).
TABLE3: dict[tuple[int, int], tuple[float, float]] = {
    (7, 7): (-0.197, 0.090),
    (9, 7): (-0.932, 0.276),
    (11, 7): (0.015, 0.066),
    (11, 9): (-2.416, 0.147),
    (11, 11): (-9.684, 0.233),
    (8, 8): (-0.708, 0.200),
    (8, 10): (0.474, 0.207),
    (8, 12): (-19.64, 0.847),
    (10, 8): (-0.997, 0.133),
    (10, 10): (-11.27, 1.194),
    (10, 12): (-0.177, 0.043),
    (12, 8): (1.767, 0.440),
    (12, 10): (-0.574, 0.061),
    (12, 12): (-2.352, 0.573),
}
_LONGITUDINAL = {1, 3, 5, 7, 9, 11}  # X_N, X_D, theta, u_r, w_r, q (1-based)


def axis_of(row: int) -> str:
    return "longitudinal" if row in _LONGITUDINAL else "lateral-directional"


def report_dict(af: Airframe, lin: Linearization) -> dict[str, Any]:
    entries = []
    for e in uncertain_entries(lin):
        item: dict[str, Any] = {
            "row": e.row,
            "col": e.col,
            "derivative": f"d{STATE_NAMES[e.row - 1]}/dt",
            "state": STATE_NAMES[e.col - 1],
            "axis": axis_of(e.row),
            "mean": e.mean,
            "std": e.std,
            "cv": e.cv,
            "in_table3": (e.row, e.col) in TABLE3,
        }
        if (e.row, e.col) in TABLE3:
            ref_mean, ref_std = TABLE3[(e.row, e.col)]
            item["paper_mean"], item["paper_std"] = ref_mean, ref_std
        entries.append(item)
    return {
        "airframe": {"name": af.name, "source": af.source, "sha256": af.sha256},
        "trim": lin.trim.to_dict(),
        "entries": entries,
    }


def report_text(af: Airframe, lin: Linearization) -> str:
    d = report_dict(af, lin)
    t = d["trim"]
    lines = [
        f"airframe {af.name} ({af.source})",
        f"trim: V = {t['airspeed_mps']:.3f} m/s, rho = {t['rho_kg_m3']:.4f} kg/m^3, "
        f"gamma = {t['flight_path_rad']:.3f} rad",
        f"      alpha = theta = {t['alpha_rad']:.6f} rad, delta_e = {t['delta_e_rad']:.6f} rad, "
        f"delta_T = {t['delta_T']:.4f}",
        f"      thrust = {t['thrust_N']:.4f} N, dT/du_r = {t['dthrust_du_r_N_per_mps']:.4f} N/(m/s), "
        f"residual = {t['residual_norm']:.2e} ({t['iterations']} Newton steps)",
        "",
        "Uncertain entries of A (Eq. 25-26; row/col 1-based in the state order of Eq. 15)",
        f"{'axis':<20} {'deriv.(row)':<14} {'state(col)':<12} {'mean':>10} {'std':>8} "
        f"{'CV':>6}   {'Table 3 (mean, std)':<22}",
    ]
    for e in d["entries"]:
        paper = f"{e['paper_mean']:+.3f}, {e['paper_std']:.3f}" if e["in_table3"] else "-"
        lines.append(
            f"{e['axis']:<20} {e['derivative'] + '(' + str(e['row']) + ')':<14} "
            f"{e['state'] + '(' + str(e['col']) + ')':<12} {e['mean']:>+10.4f} {e['std']:>8.4f} "
            f"{e['cv']:>6.2f}   {paper:<22}"
        )
    return "\n".join(lines)
