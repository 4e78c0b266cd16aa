"""JSBSim aircraft for windgpc: load a model, set its state, step it, evaluate its forces.

JSBSim (PyPI `jsbsim`, the optional extra `windgpc[jsbsim]`) is an independent flight
dynamics engine; the aircraft the project ships (Rascal110, Talon: University of Minnesota UAS
Lab's OpenFlightSim, MIT) are package data in `offline_synth/data/jsbsim/` with their licence
and offline_synth/data/jsbsim/PROVENANCE.md. Nothing here reads outside the repository at run time.

  model      `load_aircraft(NAME | DIR)` -> `JsbsimAircraft`: set a state (`FlightState`),
             inputs, wind and turbulence; `step`; `read` -> `Readout` (state, alpha/beta,
             airspeed, forces and moments about the CG, surfaces commanded and actual,
             rpm, thrust); `evaluate` the forces at a state with the airframe frozen.
  mixing     the windgpc inputs (delta_T, delta_a, delta_e, delta_r) <-> the model's
             surfaces, and the default PWM map (the MTD's AERT channel order).
  flown_trim `trim_by_flying`: JSBSim's own trim fails on these electric-motor models, so
             ramp the throttle up from zero and settle with simple loops.
  fit        `python -m offline_synth airframe --from-jsbsim`: windgpc's coefficients by least
             squares on JSBSim's own forces and moments about the CG around the flown trim
             (no aero XML read), the propulsion fit, the σ rule; fit_toml writes the file.

No jsbsim object leaves `model`: everything crossing its boundary is a frozen dataclass in SI
units with the frame in the name (NED, body FRD). sitl's `--engine jsbsim` flies through this
package; `airframe --from-jsbsim` (issue #15, item 3) fits through it (`fit`, `fit_toml`).
"""

from offline_synth.jsbsim.flown_trim import FlownTrim, trim_by_flying
from offline_synth.jsbsim.mixing import PwmChannel, PwmMap, default_pwm_map
from offline_synth.jsbsim.model import (
    SHIPPED_AIRCRAFT,
    AircraftInfo,
    FlightState,
    JsbsimAircraft,
    Readout,
    SurfaceSpec,
    jsbsim_available,
    load_aircraft,
)

__all__ = [
    "SHIPPED_AIRCRAFT",
    "AircraftInfo",
    "FlightState",
    "FlownTrim",
    "JsbsimAircraft",
    "PwmChannel",
    "PwmMap",
    "Readout",
    "SurfaceSpec",
    "default_pwm_map",
    "jsbsim_available",
    "load_aircraft",
    "trim_by_flying",
]
