"""Schema-2 airframe files for the tests: the MTD's mass, geometry and Table 5 means, with new
terms, propulsion models and actuator maps added (docs/airframe-schema.md)."""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

MTD = resources.files("offline_synth").joinpath("data/mtd.toml").read_text()

#: Every schema-2 coefficient, nonzero, of plausible sign and size for a small fixed wing.
WIDE_COEFFICIENTS = """
CXq  = { mean = 0.10, std = 0.02 }
CZde = -0.10
CL0  = 0.05
CLa  = 0.20
CLq  = 1.0
CLde = { mean = 0.20, std = 0.05, family = "uniform" }
CD0  = 0.010
CDa  = 0.020
CDa2 = 0.30
CDq  = 0.10
CDde = 0.010
CDb2 = 0.20
CY0  = 0.002
Cl0  = 0.001
Clr  = 0.08
Cldr = 0.010
Cn0  = -0.001
Cnp  = -0.030
Cmad = { mean = -3.0, std = 0.5 }
"""

PROPELLER = """[propulsion]
model = "propeller"
n_props = 2
diameter_m = 0.254
max_rev_per_s = 200.0
ct = [0.11, -0.1684]
cp = [0.05, -0.02, -0.05]
spin = 1
thrust_angle_rad = 0.05
thrust_offset_m = [0.10, 0.02, 0.05]
"""

#: The MTD's linear_ct_j propeller as the generic model: C_T(J) = ct0 (1 - J/j0).
MTD_AS_PROPELLER = f"""[propulsion]
model = "propeller"
n_props = 2
diameter_m = 0.254
max_rev_per_s = 200.0
ct = [0.11, {-0.11 / 0.6532!r}]
"""

ELECTRIC = """[propulsion]
model = "electric"
n_props = 1
diameter_m = 0.30
max_power_W = 600.0
ct = [0.11, -0.15]
cp = [0.05, -0.02, -0.05]
spin = -1
"""

TABLE = """[propulsion]
model = "thrust_table"
n_props = 2
throttle = [0.0, 0.5, 1.0]
airspeed_mps = [0.0, 10.0, 20.0, 30.0]
thrust_N = [[0.0, -0.5, -1.5, -3.0], [4.0, 2.5, 0.8, -0.8], [16.0, 13.0, 9.5, 6.0]]
torque_Nm = [[0.0, 0.0, 0.0, 0.0], [0.05, 0.04, 0.03, 0.02], [0.2, 0.17, 0.14, 0.1]]
spin = 1
"""

VTAIL = """[actuators]
throttle = [4, 5]
[[actuators.surface]]
name = "aileron"
outputs = [1]
max_rad = 0.524
mix = { aileron = 1.0 }
[[actuators.surface]]
name = "ruddervator_left"
outputs = [2]
max_rad = 0.35
mix = { elevator = 1.0, rudder = 1.0 }
[[actuators.surface]]
name = "ruddervator_right"
outputs = [3]
max_rad = 0.35
mix = { elevator = 1.0, rudder = -1.0 }
"""


def _section(text: str, name: str, new: str) -> str:
    """Replace the [name] table (up to the next table or comment block) with `new`."""
    pattern = re.compile(rf"^\[{name}\]\n(?:(?!^#|^\[).*\n)*", re.M)
    assert pattern.search(text), name
    return pattern.sub(new, text, count=1)


def schema2(*, coefficients: str = "", propulsion: str | None = None,
            actuators: str | None = None) -> str:  # fmt: skip
    text = MTD.replace("schema = 1\n", "schema = 2\n")
    if coefficients:
        text = text.replace('Cndr = { mean = -0.068, std = 0.006, family = "gaussian" }\n',
                            'Cndr = { mean = -0.068, std = 0.006, family = "gaussian" }\n'
                            + coefficients)  # fmt: skip
    if propulsion is not None:
        text = _section(text, "propulsion", propulsion)
    if actuators is not None:
        text = _section(text, "actuators", actuators)
    return text


def write(tmp: Path, name: str, text: str) -> Path:
    p = tmp / f"{name}.toml"
    p.write_text(text)
    return p
