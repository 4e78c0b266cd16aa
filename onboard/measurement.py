"""The measurement builder: what one valid step feeds the filter, du (4) and dy (n_y).

- u = [dT, da, de, dr] from the actuator outputs, with the gain file's mapping (PWM or
  normalized outputs; onboard.actuators: per-surface limits, several outputs of one surface
  averaged, mixed surfaces such as a V-tail's ruddervators un-mixed);
- du = u - u_ref and the pitch reference theta_ref about the trim (the model's trim, or the
  running mean in valid flight: see :meth:`MeasurementBuilder.build`);
- dy: the rigid-body perturbations in the segment's track frame (onboard.frames.
  measurement_perturbation); with an airspeed gain, Delta V_a = VFR_HUD.airspeed - V_trim
  appended (0.0 when a fallback gain steps instead: the airspeed is not good); with
  ``heading_residual``, the second-order track-frame motion of a heading off psi_s
  (frames.heading_residual_rates) integrated over the segment and removed from Delta X_T.
"""

from __future__ import annotations

from collections.abc import Sequence

from onboard.actuators import InputMap
from onboard.estimator_types import EstimatorConfig
from onboard.frames import Segment, heading_residual_rates, measurement_perturbation
from onboard.gain_file import GainFile
from onboard.records import ActuatorOutputs, Attitude, BodyRates

Inputs = tuple[float, float, float, float]


class MeasurementBuilder:
    """du and dy of each valid step, and the state they need between steps (trim mean,
    heading-residual integral, the newest actuator sample's inputs)."""

    def __init__(self, gain: GainFile, cfg: EstimatorConfig, period_s: float) -> None:
        self.cfg = cfg
        self.period_s = period_s
        self.v_trim = gain.meta.trim_airspeed_mps
        self.theta_trim = float(gain.x_trim[4])
        self.u_trim_f: tuple[float, ...] = tuple(float(v) for v in gain.u_trim)
        self.amap = dict(gain.meta.actuator_mapping)
        # Beyond the paper: a gain synthesized with the airspeed as 10th measurement
        # (`synth --airspeed`) takes Delta V_a = VFR_HUD.airspeed - V_trim.
        self.use_airspeed = gain.n_y == 10 and gain.meta.measurement_names[9] == "V_a"
        self._u_ref: list[float] | None = None  # running [u, theta] trim (see build)
        self._u_ref_t0 = 0.0
        self._heading_res = [0.0, 0.0, 0.0, 0.0]  # integral along, cross (m); last rates (m/s)
        self._inputs_plan: tuple[object, InputMap] | None = None
        self._last_act: ActuatorOutputs | None = None  # inputs of the newest actuator sample, kept
        self._last_u: Inputs | None = None

    def shift_clock(self, shift_s: float) -> None:
        """The run clock moved by ``shift_s`` (a reboot): the trim mean's start moves with it."""
        self._u_ref_t0 += shift_s

    def new_segment(self) -> None:
        """A new segment: its heading-residual integral starts at 0 (dpsi = 0 at its start)."""
        self._heading_res = [0.0, 0.0, 0.0, 0.0]

    # ------------------------------------------------------------------ inputs
    @staticmethod
    def rates(att: Attitude, rates: object) -> tuple[float, float, float] | None:
        """Body rates of a step: the attitude's own, else the body-rate stream's newest sample."""
        if isinstance(rates, BodyRates) and att.rollspeed_radps is None:
            return (rates.p_radps, rates.q_radps, rates.r_radps)
        if att.rollspeed_radps is None or att.pitchspeed_radps is None or att.yawspeed_radps is None:
            return None
        return (att.rollspeed_radps, att.pitchspeed_radps, att.yawspeed_radps)

    def inputs(self, act: ActuatorOutputs) -> Inputs | None:
        """Actuator outputs -> u = [dT, da, de, dr] with the gain file's mapping (kept for the
        newest sample: records are immutable, actuators come at 10 Hz and steps at 50 Hz)."""
        if act is self._last_act:
            return self._last_u
        u = self._last_u = self.inputs_of(act.outputs, act.normalized)
        self._last_act = act
        return u

    def inputs_of(self, out: Sequence[float], normalized: bool) -> Inputs | None:
        """:meth:`inputs` of an ActuatorOutputs' ``outputs`` and ``normalized``: through the
        gain's actuator map (onboard.actuators.InputMap, compiled once per mapping), which
        un-mixes mixed surfaces (a V-tail's ruddervators into de and dr)."""
        m = self.amap
        plan = self._inputs_plan
        if plan is None or plan[0] is not m:  # the mapping's constants, once per mapping
            self._inputs_plan = plan = (m, InputMap.from_mapping(m))
        return plan[1].inputs_of(out, normalized)

    # ------------------------------------------------------------------ perturbations
    def build(
        self, seg: Segment, t: float, u: Inputs, x_m: float, y_m: float, z_m: float, roll: float,
        pitch: float, yaw: float, pqr: tuple[float, float, float], airspeed: float | None,
    ) -> tuple[list[float], list[float]]:  # fmt: skip
        """(du, dy) of a valid step at boot time ``t`` in segment ``seg`` (Eq. (42)'s inputs):
        the trim reference updated, then the perturbations (see the module docstring).

        The trim reference, the input and pitch trim the perturbations are taken about: with
        `input_trim_tau_s` None, the model's trim (u_trim, theta_trim). Otherwise the running
        mean, in valid flight, of the actuator commands and (with `adapt_pitch_trim`) of the
        pitch angle: a cumulative mean for the first tau seconds, then an exponential one.
        Why: the real aircraft's trim throttle, elevator and angle of attack differ from the
        model's whenever its coefficients do (Table 5). The model reads a throttle offset of 0.1
        as a 4 m/s airspeed change (A(7,7) is only -0.2 1/s) and a pitch offset of 5 mrad as a
        0.25 m/s one (through g), i.e. as wind. Referencing to their own means removes those
        biases, at the price of assuming the aircraft holds its trim airspeed and altitude on
        average (an airspeed- and altitude-holding autopilot does): the *mean* vertical wind is
        then not observable, only its variations.
        """
        tau = self.cfg.input_trim_tau_s
        u_ref: Sequence[float]
        if tau is None:
            u_ref, theta_ref = self.u_trim_f, self.theta_trim
        else:
            ref = self._u_ref
            if ref is None:
                self._u_ref = ref = [*u, pitch]
                self._u_ref_t0 = t
            else:
                # ref += min(a, 1) (r - ref) per entry, r = [u, theta]
                a = min(self.period_s / min(tau, max(self.period_s, t - self._u_ref_t0)), 1.0)
                ref[0] += a * (u[0] - ref[0])
                ref[1] += a * (u[1] - ref[1])
                ref[2] += a * (u[2] - ref[2])
                ref[3] += a * (u[3] - ref[3])
                ref[4] += a * (pitch - ref[4])
            u_ref = ref
            theta_ref = ref[4] if self.cfg.adapt_pitch_trim else self.theta_trim
        v_trim = self.v_trim
        dy = measurement_perturbation(seg, t, x_m, y_m, z_m, roll, pitch, yaw, pqr, theta_ref, v_trim)
        if self.use_airspeed:
            # Delta V_a ~ Delta u_r (offline_synth.augment); None (with a fallback gain: the
            # airspeed is not good, only the no-airspeed filter steps, on dy[:9]): 0.0 held
            # in its place, unused
            dy.append(airspeed - v_trim if airspeed is not None else 0.0)
        if self.cfg.heading_residual:
            # The segment's steps are consecutive valid ones (an invalid step ends the segment):
            # trapezoid from its start, where dpsi = 0.
            h = self._heading_res
            ra, rc = heading_residual_rates(dy[5], v_trim)
            if seg.t0_s < t:
                h[0] += 0.5 * self.period_s * (ra + h[2])
                h[1] += 0.5 * self.period_s * (rc + h[3])
            h[2], h[3] = ra, rc
            dy[0] -= h[0]
            dy[1] -= h[1]
        return [u[0] - u_ref[0], u[1] - u_ref[1], u[2] - u_ref[2], u[3] - u_ref[3]], dy
