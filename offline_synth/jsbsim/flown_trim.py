"""Trim a JSBSim aircraft by flying it: straight and level, still air, simple loops.

JSBSim's own trim (FGTrim, `do_simple_trim`) fails on the shipped electric-motor models: it
resets the propeller to 0 rpm, where the electric engine's torque (power / shaft speed) is
unbounded (JSBSim issues #191, #1269, #333; offline_synth/data/jsbsim/PROVENANCE.md). So, as the models'
own README figures were found:

1. the control effectiveness and damping at the cruise airspeed from the frozen-airframe
   evaluator (model.JsbsimAircraft.evaluate, finite differences of 0.05 rad, 0.05 throttle,
   0.1 rad/s): E_q = d q_dot / d delta_e, E_p = d p_dot / d delta_a, E_r = d r_dot / d delta_r
   (1/s^2), D_q = -d q_dot / d q, D_p = -d p_dot / d p (1/s), A_T = d(thrust)/d delta_T / m
   (m/s^2); and the elevator that zeroes q_dot there;
2. fly from level flight at the trim airspeed with the throttle ramped up from zero
   (at most 0.25 / s) under
     throttle  delta_T = delta_T0 + k_v (e_V + i_V / tau_i),  k_v = 1 / (tau_v A_T)
     climb     gamma_c = clip((h_c - h) / tau_h, +-0.1), theta_c = theta_i + (gamma_c - gamma),
               theta_i' = (gamma_c - gamma) / tau_g
     pitch     delta_e = delta_e0 + (K_th e_th + K_th i_th / tau_a - K_q q) / E_q,
               e_th = theta_c - theta, i_th' = e_th
     roll      phi_c = clip(K_psi (psi_c - psi), +-0.2),
               delta_a = (K_ph e_ph + K_ph i_ph / tau_a - K_p p) / E_p, e_ph = phi_c - phi,
               i_ph' = e_ph
     yaw       delta_r = -K_r r / E_r
   Each attitude loop is then theta'' + (K + D) theta' + K_th theta = K_th theta_c (roll alike):
   K_th = clip((D / (2 zeta))^2, 16, 100) s^-2 and K = max(2 zeta sqrt(K_th) - D, 5) with
   zeta = 0.7, so a lightly damped airframe gets 4 rad/s with zeta 0.7 and a heavily damped
   one (the Talon's roll: D_p near 46 /s) a stiffer loop instead of a 3-s crawl, never past
   10 rad/s (the actuators' 50-57 rad/s lag and 20 ms delay); K >= 5 /s damps the limit
   cycle of the actuator hysteresis. tau_v = 2 s, tau_i = 4 s,
   tau_h = 5 s, tau_g = 2 s, tau_a = 2 s, K_r = 2 s^-1, K_psi = 0.3; each outer loop some 5x
   slower than the one inside; the integrators take the propeller's torque and the trim
   errors of step 1 out;
3. after `settle_s`, average over `average_s`: the trim is those means (the actuator
   hysteresis keeps a small limit cycle going, so a single instant is not the trim).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from offline_synth.errors import TrimError
from offline_synth.jsbsim.model import FlightState, JsbsimAircraft

_TAU_V, _TAU_I, _TAU_H, _TAU_G, _TAU_A = 2.0, 4.0, 5.0, 2.0, 2.0
_K_R, _K_PSI, _ZETA, _K_RATE_MIN = 2.0, 0.3, 0.7, 5.0
_THROTTLE_RAMP_PER_S = 0.25
_STEP = 0.05  # finite-difference step of the effectiveness (rad, or throttle)
_RATE_STEP = 0.1  # rad/s, of the damping


def attitude_gains(damping_per_s: float) -> tuple[float, float]:
    """(K, K_rate) of an attitude loop on an airframe with this rate damping (docstring, 2.)."""
    d = max(damping_per_s, 0.0)
    k = min(max((d / (2 * _ZETA)) ** 2, 16.0), 100.0)
    return k, max(2 * _ZETA * math.sqrt(k) - d, _K_RATE_MIN)


@dataclass(frozen=True)
class Effectiveness:
    """Control effectiveness at one flight condition (per rad of windgpc input; signed)."""

    pitch_radps2: float  # d q_dot / d delta_e
    roll_radps2: float  # d p_dot / d delta_a
    yaw_radps2: float  # d r_dot / d delta_r
    roll_damping_per_s: float  # -d p_dot / d p
    pitch_damping_per_s: float  # -d q_dot / d q
    thrust_accel_mps2: float  # d thrust / d delta_T / mass
    elevator_balance_rad: float  # delta_e with q_dot = 0 at the evaluated state


@dataclass(frozen=True)
class FlownTrim:
    """Straight and level flight, averaged after settling (SI; deflections in windgpc's signs)."""

    aircraft: str
    airspeed_mps: float  # true airspeed
    altitude_m: float  # above sea level (JSBSim's terrain is at sea level)
    rho_kg_m3: float
    alpha_rad: float
    pitch_rad: float
    beta_rad: float
    throttle: float  # commanded
    aileron_rad: float  # commanded delta_a
    elevator_rad: float  # commanded delta_e
    rudder_rad: float  # commanded delta_r
    elevator_actual_rad: float  # from the surface positions
    rpm: float
    thrust_N: float
    airspeed_std_mps: float  # over the averaging window
    altitude_std_m: float
    climb_rate_mps: float  # mean over the averaging window
    settle_s: float
    average_s: float
    effectiveness: Effectiveness

    @property
    def inputs(self) -> tuple[float, float, float, float]:
        """(delta_T, delta_a, delta_e, delta_r) commanded at trim."""
        return (self.throttle, self.aileron_rad, self.elevator_rad, self.rudder_rad)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def effectiveness(
    ac: JsbsimAircraft, state: FlightState, u0: tuple[float, float, float, float]
) -> Effectiveness:
    """Finite differences of the frozen-airframe evaluation at `state` (module docstring, 1.)."""
    base = ac.evaluate(state, u0)

    def d_input(index: int, axis: int) -> float:
        u = list(u0)
        u[index] += _STEP
        r = ac.evaluate(state, u)
        if axis < 0:
            return (r.thrust_N - base.thrust_N) / _STEP / ac.info.mass_kg
        return (r.angular_accel_body_radps2[axis] - base.angular_accel_body_radps2[axis]) / _STEP

    def d_rate(axis: int) -> float:
        w = [0.0, 0.0, 0.0]
        w[axis] = _RATE_STEP
        s = FlightState(state.position_ned_m, state.euler_rad, state.velocity_air_body_mps,
                        (w[0], w[1], w[2]), state.wind_ned_mps)  # fmt: skip
        r = ac.evaluate(s, u0)
        return (r.angular_accel_body_radps2[axis] - base.angular_accel_body_radps2[axis]) / _RATE_STEP

    e_q = d_input(2, 1)
    return Effectiveness(
        pitch_radps2=e_q,
        roll_radps2=d_input(1, 0),
        yaw_radps2=d_input(3, 2),
        roll_damping_per_s=-d_rate(0),
        pitch_damping_per_s=-d_rate(1),
        thrust_accel_mps2=d_input(0, -1),
        elevator_balance_rad=u0[2] - base.angular_accel_body_radps2[1] / e_q,
    )


def trim_by_flying(
    ac: JsbsimAircraft,
    *,
    airspeed_mps: float | None = None,
    altitude_m: float = 76.0,
    heading_rad: float = 0.0,
    alpha_guess_rad: float = math.radians(3.0),
    throttle_guess: float = 0.15,
    settle_s: float = 40.0,
    average_s: float = 10.0,
) -> FlownTrim:
    """Fly `ac` straight and level in still air and return the averaged trim (module docstring).
    Leaves the aircraft flying at that trim."""
    V_c = ac.info.cruise_airspeed_mps if airspeed_mps is None else float(airspeed_mps)
    if not (V_c > 0 and math.isfinite(V_c)):
        raise TrimError(f"trim airspeed must be > 0 m/s, got {V_c}")
    start = FlightState.level(V_c, alpha_guess_rad, altitude_m=altitude_m, heading_rad=heading_rad)
    eff = effectiveness(ac, start, (throttle_guess, 0.0, 0.0, 0.0))
    if min(abs(eff.pitch_radps2), abs(eff.roll_radps2), abs(eff.thrust_accel_mps2)) < 1e-6:
        raise TrimError(f"{ac.info.name}: no pitch, roll or throttle effectiveness at {V_c:g} m/s")
    de0 = eff.elevator_balance_rad
    k_th, k_q = attitude_gains(eff.pitch_damping_per_s)
    k_ph, k_p = attitude_gains(eff.roll_damping_per_s)
    k_v = 1.0 / (_TAU_V * eff.thrust_accel_mps2)
    dt = ac.dt_s
    r = ac.reset(start, (0.0, 0.0, de0, 0.0))
    i_v = 0.0
    theta_i = alpha_guess_rad
    i_th = i_ph = 0.0
    n_settle, n_avg = round(settle_s / dt), max(round(average_s / dt), 1)
    rows: list[tuple[float, ...]] = []
    for k in range(n_settle + n_avg):
        V = r.airspeed_mps
        h = -r.position_ned_m[2]
        phi, theta, psi = r.euler_rad
        p, q, rr = r.rates_body_radps
        gamma = -r.velocity_ned_mps[2] / max(V, 1.0)
        e_v = V_c - V
        thr_unsat = throttle_guess + k_v * (e_v + i_v / _TAU_I)
        thr = min(max(thr_unsat, 0.0), 1.0, _THROTTLE_RAMP_PER_S * k * dt)
        if thr == thr_unsat:
            i_v += e_v * dt
        gamma_c = min(max((altitude_m - h) / _TAU_H, -0.1), 0.1)
        theta_c = theta_i + (gamma_c - gamma)
        theta_i += (gamma_c - gamma) / _TAU_G * dt
        de = de0 + (k_th * (theta_c - theta + i_th / _TAU_A) - k_q * q) / eff.pitch_radps2
        i_th += (theta_c - theta) * dt
        dpsi = math.atan2(math.sin(heading_rad - psi), math.cos(heading_rad - psi))
        phi_c = min(max(_K_PSI * dpsi, -0.2), 0.2)
        da = (k_ph * (phi_c - phi + i_ph / _TAU_A) - k_p * p) / eff.roll_radps2
        i_ph += (phi_c - phi) * dt
        dr = -_K_R * rr / eff.yaw_radps2 if abs(eff.yaw_radps2) > 1e-6 else 0.0
        u = (thr, da, de, dr)
        if k >= n_settle:
            rows.append((V, h, r.alpha_rad, theta, r.beta_rad, *u, r.inputs_actual[2], r.rpm, r.thrust_N,
                         -r.velocity_ned_mps[2], r.rho_kg_m3))  # fmt: skip
        ac.set_inputs(u)
        ac.step()
        r = ac.read()
        if not all(math.isfinite(v) for v in r.state12()) or r.airspeed_mps < 1.0:
            raise TrimError(f"{ac.info.name}: trim flight departed at t = {k * dt:.2f} s")
    a = np.array(rows)
    m = a.mean(axis=0)
    return FlownTrim(
        aircraft=ac.info.name,
        airspeed_mps=float(m[0]),
        altitude_m=float(m[1]),
        rho_kg_m3=float(m[13]),
        alpha_rad=float(m[2]),
        pitch_rad=float(m[3]),
        beta_rad=float(m[4]),
        throttle=float(m[5]),
        aileron_rad=float(m[6]),
        elevator_rad=float(m[7]),
        rudder_rad=float(m[8]),
        elevator_actual_rad=float(m[9]),
        rpm=float(m[10]),
        thrust_N=float(m[11]),
        airspeed_std_mps=float(np.std(a[:, 0])),
        altitude_std_m=float(np.std(a[:, 1])),
        climb_rate_mps=float(m[12]),
        settle_s=settle_s,
        average_s=average_s,
        effectiveness=eff,
    )
