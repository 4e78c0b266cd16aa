"""A V-tail end to end (issue #15 item 1): sitl flies an airframe whose elevator and rudder are
mixed onto two ruddervators, writes the mixed PWM, and the runtime un-mixes them with the gain
file's (schema 3) map.

The airframe is the MTD with its tail rewired: the same coefficients and limits (0.35 rad),
ruddervators on outputs 2 and 3 carrying de + dr and de - dr. So the flight is the MTD's
(same seed: same wind, noise and, within round-off, states); only the outputs differ. Sources:
the PWM quantization (SERVO_OUTPUT_RAW carries whole microseconds: each output is within
0.5 us of its value, 0.35/500 rad per us), and the same flight with the plain MTD wiring.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from offline_synth.airframe import load_airframe
from offline_synth.synth import SynthConfig, synthesize_gain
from onboard.estimator import Estimator
from onboard.estimator_types import EstimatorConfig
from onboard.gain_file import GainFile, read_gain_file, write_gain_file
from onboard.measurement import MeasurementBuilder
from onboard.pipeline import Pipeline, PipelineConfig
from onboard.rows import EstimateRow
from onboard.sources.tlog import read_tlog
from sitl.scenario import FlightConfig, fly
from tests.offline_synth import airframes as AF
from tests.onboard.test_replay_batches import _ListSink

QUANTUM_RAD = 0.35 / 500.0  # one microsecond of PWM on a 0.35 rad surface


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, GainFile]]:
    d = tmp_path_factory.mktemp("vtail")
    vtail = d / "vtail.toml"
    vtail.write_text(AF.schema2(actuators=AF.VTAIL.replace("max_rad = 0.524", "max_rad = 0.35")))
    out = {}
    for name, airframe in (("mtd", None), ("vtail", str(vtail))):
        tlog = d / f"{name}.tlog"
        cfg = FlightConfig(
            scenario="passes",
            seed=2,
            duration_s=30.0,
            turbulence="light",
            wind_ned_mps=(3.0, -2.0, 0.0),
            tlog_path=str(tlog),
            airframe_path=airframe,
        )
        fly(cfg)
        gain = d / f"{name}.npz"
        write_gain_file(
            gain, synthesize_gain(load_airframe(airframe), SynthConfig(uncertain_kind="none")).gain
        )
        out[name] = (tlog, read_gain_file(gain))
    return out


def _servo(tlog: Path) -> np.ndarray:
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    rows = []
    while (msg := m.recv_match(type="SERVO_OUTPUT_RAW")) is not None:
        rows.append([float(getattr(msg, f"servo{i}_raw")) for i in range(1, 9)])
    return np.array(rows)


def _replay(tlog: Path, gain: GainFile) -> list[EstimateRow]:
    sink = _ListSink()
    asyncio.run(Pipeline(Estimator(gain), [sink], cfg=PipelineConfig()).run_replay(read_tlog(tlog)))
    return sink.rows


def test_v_tail_outputs_unmix_to_the_mtd_inputs(flights) -> None:  # type: ignore[no-untyped-def]
    """The V-tail gain's map is the surfaces form (schema 3); the ruddervator PWM read back
    through it give the MTD flight's de and dr within the quantization (each of de, dr is the
    mean of two outputs each 0.5 us off, and the MTD's own output 0.5 us off: 1 quantum), and
    the aileron and throttle outputs, the same wires, are equal."""
    (t_mtd, g_mtd), (t_vt, g_vt) = flights["mtd"], flights["vtail"]
    assert g_vt.meta.schema_version == 3 and "surfaces" in g_vt.meta.actuator_mapping
    pm, pv = _servo(t_mtd), _servo(t_vt)
    assert pm.shape == pv.shape and pm.shape[0] > 100
    np.testing.assert_array_equal(pm[:, [0, 3, 4]], pv[:, [0, 3, 4]])
    assert np.abs(pm[:, 1:3] - pv[:, 1:3]).max() > 5  # really rewired: the PWM differ
    um = np.array([MeasurementBuilder(g_mtd, EstimatorConfig(), 0.02).inputs_of(list(p), False) for p in pm])
    uv = np.array([MeasurementBuilder(g_vt, EstimatorConfig(), 0.02).inputs_of(list(p), False) for p in pv])
    assert np.abs(um[:, [0, 1]] - uv[:, [0, 1]]).max() <= 1e-12
    assert np.abs(um[:, 2:] - uv[:, 2:]).max() <= QUANTUM_RAD + 1e-12


def test_v_tail_rows_are_the_mtd_rows(flights) -> None:  # type: ignore[no-untyped-def]
    """The replays: valid at the same steps; the winds within 0.05 m/s of each other (the
    quantization of the previous test is all that differs; measured 0.0077 m/s), while
    the MTD gain reading the V-tail's outputs (its elevator and rudder wires now carry the
    mix) is off by more than 0.3 m/s (measured 0.72 m/s): the map is what makes them equal; and
    the model-consistency check calls that wiring a mismatch (and the right ones not)."""
    (t_mtd, g_mtd), (t_vt, g_vt) = flights["mtd"], flights["vtail"]
    a, b, wrong = _replay(t_mtd, g_mtd), _replay(t_vt, g_vt), _replay(t_vt, g_mtd)
    assert [r.valid for r in a] == [r.valid for r in b] and sum(r.valid for r in a) > 500

    def wind(rows: list[EstimateRow], like: list[EstimateRow]) -> np.ndarray:
        # the filter's wind at the steps valid in ``like`` (a "model mismatch" row keeps it)
        return np.array([r.wind_ned_mps[:2] for r, v in zip(rows, like, strict=True) if v.valid])

    assert np.abs(wind(a, a) - wind(b, a)).max() < 0.05
    assert np.abs(wind(a, a) - wind(wrong, a)).max() > 0.3
    # and the wrong wiring does not go unnoticed (issue #18): its rows become "model mismatch"
    assert not any(r.reason.startswith("model mismatch") for r in a + b)
    assert any(r.reason.startswith("model mismatch") for r in wrong)
