"""The mean-wind low-pass model and the augmented estimation system, Eq. (17)-(21).

Low-pass per axis (Eq. 18-19): H(s) = w_c / (s + w_c), realised as
    zeta_dot = A_w zeta + B_w w,  w_bar = C_w zeta,   A_w = -w_c I, B_w = w_c I, C_w = I.
Augmented with the linear aircraft model (Eq. 20-21), with w = w_bar + delta_w:
    x_A = [dx; zeta],  A_A = [[A, Pi C_w], [0, A_w + B_w C_w]],  B_A = [B; 0],
    G = [[Pi, 0], [B_w, 0]] (exogenous eta = [delta_w; v]),  F = [0, Lambda],
    y = C_A x_A + F eta with C_A = [C, 0],  z = L x_A with L = [[L_x, 0], [0, C_w]].
Note A_w + B_w C_w = 0 for this first-order low-pass: the mean wind is an integrator driven by
w_c delta_w, so the cutoff sets how fast the estimated mean may move.

The H-infinity weights are explicit: `gust_weight_mps` scales delta_w, `noise` the measurement
noise Lambda (position m, attitude rad, body rate rad/s), `wind_output_weight` the wind rows
of L and `state_output_weights` optional rows of L_x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offline_synth.errors import ConfigError

#: Measurements y = [X, Theta, omega] (9 of the 12 states), as in the paper.
MEASURED_STATES: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 9, 10, 11)
MEASUREMENT_NAMES: tuple[str, ...] = (
    "X_N", "X_E", "X_D", "phi", "theta", "psi", "p", "q", "r",
)  # fmt: skip
MEASUREMENT_UNITS: tuple[str, ...] = ("m", "m", "m", "rad", "rad", "rad", "rad/s", "rad/s", "rad/s")
#: Beyond the paper: the airspeed as a 10th measurement (state u_r, see `measurement_matrix`).
AIRSPEED_NAME, AIRSPEED_UNIT, AIRSPEED_STATE = "V_a", "m/s", 6
ZETA_NAMES: tuple[str, ...] = ("zeta_N", "zeta_E", "zeta_D")


@dataclass(frozen=True)
class AugmentConfig:
    """Weights and the low-pass cutoff of the estimation problem (all user-settable)."""

    lowpass_cutoff_hz: float = 0.05
    gust_weight_mps: float = 1.0
    noise_position_m: float = 0.05
    noise_attitude_rad: float = 2e-3
    noise_rate_radps: float = 5e-3
    wind_output_weight: float = 1.0
    # Beyond the paper: process noise on the air-relative velocity (m/s^2 per unit eta). Real
    # gusts change v_r (the -R_BI w_dot term Assumption 1 drops); without this the filter can
    # only explain an airspeed change it did not predict as wind.
    airspeed_disturbance_mps2: float = 0.3
    state_output_weights: dict[int, float] = field(default_factory=dict)  # 0-based state -> weight
    # Beyond the paper: measure the airspeed (pitot, MAVLink VFR_HUD.airspeed) as y_10 = Delta V_a.
    # Without it the along-track wind is told from an airspeed change only through the model's
    # drag and lift, so an autopilot's slow airspeed drift reads as along-track wind.
    measure_airspeed: bool = False
    noise_airspeed_mps: float = 0.3

    def measurement_names(self) -> tuple[str, ...]:
        return (*MEASUREMENT_NAMES, AIRSPEED_NAME) if self.measure_airspeed else MEASUREMENT_NAMES

    def measurement_units(self) -> tuple[str, ...]:
        return (*MEASUREMENT_UNITS, AIRSPEED_UNIT) if self.measure_airspeed else MEASUREMENT_UNITS

    def validate(self) -> None:
        for name in ("lowpass_cutoff_hz", "gust_weight_mps", "noise_position_m",
                     "noise_attitude_rad", "noise_rate_radps", "wind_output_weight"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number, got {v!r}")
        if self.measure_airspeed and not (
            math.isfinite(self.noise_airspeed_mps) and self.noise_airspeed_mps > 0
        ):
            raise ConfigError(f"noise_airspeed_mps must be positive, got {self.noise_airspeed_mps!r}")
        if not (math.isfinite(self.airspeed_disturbance_mps2) and self.airspeed_disturbance_mps2 >= 0):
            raise ConfigError("airspeed_disturbance_mps2 must be >= 0")
        for k, w in self.state_output_weights.items():
            if not 0 <= k < 12 or not w > 0:
                raise ConfigError(f"state_output_weights: bad entry {k}: {w}")

    def to_dict(self) -> dict[str, object]:
        return {
            "lowpass_cutoff_hz": self.lowpass_cutoff_hz,
            "gust_weight_mps": self.gust_weight_mps,
            "noise_position_m": self.noise_position_m,
            "noise_attitude_rad": self.noise_attitude_rad,
            "noise_rate_radps": self.noise_rate_radps,
            "wind_output_weight": self.wind_output_weight,
            "airspeed_disturbance_mps2": self.airspeed_disturbance_mps2,
            "state_output_weights": {str(k): v for k, v in self.state_output_weights.items()},
            "measure_airspeed": self.measure_airspeed,
            "noise_airspeed_mps": self.noise_airspeed_mps,
        }


@dataclass(frozen=True)
class AugmentedSystem:
    """Eq. (20)-(21) for one (A, B, Pi); n_a = 15 states, 4 inputs, 9 measurements."""

    A: np.ndarray  # A_A
    B: np.ndarray  # B_A
    G: np.ndarray  # n_a x n_eta, eta = [delta_w (3); v (9)]
    C: np.ndarray  # C_A
    F: np.ndarray  # n_y x n_eta
    L: np.ndarray  # n_z x n_a (wind rows last)
    wind_state_indices: tuple[int, ...]  # the zeta states within x_A
    wind_output_rows: tuple[int, ...]  # rows of z that are the mean wind


def lowpass(cfg: AugmentConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (19): first-order low-pass per axis, (A_w, B_w, C_w)."""
    wc = 2.0 * math.pi * cfg.lowpass_cutoff_hz
    return -wc * np.eye(3), wc * np.eye(3), np.eye(3)


def measurement_matrix(measure_airspeed: bool = False) -> np.ndarray:
    """C of Eq. (17b): y = [X, Theta, omega] picks 9 of the 12 states; D = 0.

    With `measure_airspeed` a 10th row Delta V_a = Delta u_r: at trim V_a = |v_r| linearizes to
    (u_0 Delta u_r + w_0 Delta w_r) / V with w_0 / V = sin(alpha_0) = 0.006 for the MTD, dropped
    (the error is 0.6 % of a Delta w_r, below the pitot's noise).
    """
    states = (*MEASURED_STATES, AIRSPEED_STATE) if measure_airspeed else MEASURED_STATES
    C = np.zeros((len(states), 12))
    C[np.arange(len(states)), states] = 1.0
    return C


def noise_matrix(cfg: AugmentConfig) -> np.ndarray:
    """Lambda of Eq. (17b): diagonal noise weights for [X, Theta, omega] (and V_a)."""
    w = [cfg.noise_position_m] * 3 + [cfg.noise_attitude_rad] * 3 + [cfg.noise_rate_radps] * 3
    if cfg.measure_airspeed:
        w.append(cfg.noise_airspeed_mps)
    return np.diag(w)


def augment(A: np.ndarray, B: np.ndarray, Pi: np.ndarray, cfg: AugmentConfig) -> AugmentedSystem:
    """Eq. (20)-(21): the aircraft model augmented with the low-pass mean-wind states."""
    cfg.validate()
    n, nu = A.shape[0], B.shape[1]
    Aw, Bw, Cw = lowpass(cfg)
    A_A = np.block([[A, Pi @ Cw], [np.zeros((3, n)), Aw + Bw @ Cw]])  # Eq. (20a)
    B_A = np.vstack([B, np.zeros((3, nu))])
    C = measurement_matrix(cfg.measure_airspeed)
    ny = C.shape[0]
    C_A = np.hstack([C, np.zeros((ny, 3))])  # Eq. (20b)
    gw = cfg.gust_weight_mps
    G = np.block([[gw * Pi, np.zeros((n, ny))], [gw * Bw, np.zeros((3, ny))]])  # Eq. (21a)
    F = np.hstack([np.zeros((ny, 3)), noise_matrix(cfg)])  # Eq. (21b)
    if cfg.airspeed_disturbance_mps2 > 0:  # extra exogenous inputs on u_r, v_r, w_r
        Gv = np.zeros((n + 3, 3))
        Gv[6:9, :] = cfg.airspeed_disturbance_mps2 * np.eye(3)
        G = np.hstack([G, Gv])
        F = np.hstack([F, np.zeros((ny, 3))])
    rows = []
    for k, w in sorted(cfg.state_output_weights.items()):
        r = np.zeros(n + 3)
        r[k] = w
        rows.append(r)
    Lx = np.array(rows).reshape(len(rows), n + 3)
    Lw = np.hstack([np.zeros((3, n)), cfg.wind_output_weight * Cw])  # Eq. (21c)
    L = np.vstack([Lx, Lw])
    return AugmentedSystem(
        A=A_A,
        B=B_A,
        G=G,
        C=C_A,
        F=F,
        L=L,
        wind_state_indices=(n, n + 1, n + 2),
        wind_output_rows=tuple(range(len(rows), len(rows) + 3)),
    )
