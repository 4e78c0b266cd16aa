"""The actuator map (onboard/actuators.py) and the gain file's schema 3 (issue #15 item 1).

Sources: the map's definition (PWM = centre + sign s / max_rad (max - min)/2, s = M (da, de,
dr), read back by W = pinv(M)), closed forms for the V-tail and split ailerons, and the
shipped schema-2 gains themselves (they must load and read PWM as before: the bitwise
baseline is tests/offline_synth/test_mtd_baseline.py).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from onboard.actuators import InputMap, MappingError, Surface
from onboard.errors import GainFileError
from onboard.estimator_types import EstimatorConfig
from onboard.gain_file import (
    ARRAY_NAMES,
    CHECKSUM_KEY,
    META_KEY,
    SCHEMA_VERSION,
    arrays_sha256,
    meta_checksum,
    read_gain_file,
    synthetic_gain,
    write_gain_file,
)
from onboard.measurement import MeasurementBuilder

REPO = Path(__file__).resolve().parents[2]
SHIPPED = sorted((REPO / "onboard" / "data").glob("mtd_*.npz"))  # the MTD's gains are schema 2

VTAIL = {
    "throttle": [4], "pwm_min_us": 1000.0, "pwm_max_us": 2000.0, "pwm_center_us": 1500.0,
    "surfaces": [
        {"name": "aileron", "outputs": [1], "max_rad": 0.524, "sign": 1.0, "mix": {"aileron": 1.0}},
        {"name": "ruddervator_left", "outputs": [2], "max_rad": 0.262, "sign": 1.0,
         "mix": {"elevator": 1.0, "rudder": 1.0}},
        {"name": "ruddervator_right", "outputs": [3], "max_rad": 0.262, "sign": -1.0,
         "mix": {"elevator": 1.0, "rudder": -1.0}},
    ],
}  # fmt: skip
SPLIT = {
    "throttle": [4, 5], "pwm_min_us": 1000.0, "pwm_max_us": 2000.0, "pwm_center_us": 1500.0,
    "surfaces": [
        {"name": "aileron_right", "outputs": [1], "max_rad": 0.4, "sign": 1.0, "mix": {"aileron": 1.0}},
        {"name": "aileron_left", "outputs": [6], "max_rad": 0.4, "sign": 1.0, "mix": {"aileron": -1.0}},
        {"name": "elevator", "outputs": [2], "max_rad": 0.3, "sign": 1.0, "mix": {"elevator": 1.0}},
        {"name": "rudder", "outputs": [3], "max_rad": 0.35, "sign": 1.0, "mix": {"rudder": 1.0}},
    ],
}  # fmt: skip


def test_v_tail_mix_and_unmix_round_trip() -> None:
    """u -> PWM -> u is the identity (1e-12) within the limits; the PWM are the closed forms:
    left ruddervator 1500 + (de + dr)/0.262 * 500, right 1500 - (de - dr)/0.262 * 500 (sign
    -1); and normalized outputs (sign s / max) read back the same inputs."""
    m = InputMap.from_mapping(VTAIL)
    rng = np.random.default_rng(11)
    for _ in range(50):
        u = np.array([rng.uniform(0, 1), rng.uniform(-0.5, 0.5), *rng.uniform(-0.12, 0.12, 2)])
        pwm = m.pwm_of(u)
        assert pwm[1] == pytest.approx(1500 + (u[2] + u[3]) / 0.262 * 500, abs=1e-9)
        assert pwm[2] == pytest.approx(1500 - (u[2] - u[3]) / 0.262 * 500, abs=1e-9)
        assert pwm[3] == pytest.approx(1000 + 1000 * u[0], abs=1e-9)
        np.testing.assert_allclose(m.inputs_of(list(pwm), False), u, atol=1e-12)
        norm = [u[0] if i == 3 else (pwm[i] - 1500) / 500 for i in range(4)]
        np.testing.assert_allclose(m.inputs_of(norm, True), u, atol=1e-12)
    np.testing.assert_allclose(m.unmix_matrix @ m.mix_matrix, np.eye(3), atol=1e-15)


def test_split_ailerons_and_several_motors() -> None:
    """Split ailerons: +da puts the right aileron down and the left one up; reading back, da =
    (s_R - s_L)/2 (least squares). Two motors: dT is their mean (0.3 and 0.5 -> 0.4)."""
    m = InputMap.from_mapping(SPLIT)
    pwm = m.pwm_of([0.4, 0.2, -0.1, 0.05])
    assert pwm[0] == pytest.approx(1500 + 0.2 / 0.4 * 500) and pwm[5] == pytest.approx(1500 - 0.2 / 0.4 * 500)
    np.testing.assert_allclose(m.inputs_of(list(pwm), False), [0.4, 0.2, -0.1, 0.05], atol=1e-12)
    out = list(pwm)
    out[3], out[4] = 1300.0, 1500.0
    out[0] = 1500 + 0.25 / 0.4 * 500  # s_R = 0.25, s_L = -0.2 (left up 0.2)
    assert m.inputs_of(out, False)[:2] == pytest.approx((0.4, (0.25 + 0.2) / 2), abs=1e-12)
    assert m.inputs_of(out[:5], False) is None  # output 6 missing


def test_per_surface_limits() -> None:
    """The Talon's limits: full command (2000 us) is 0.524 rad of aileron, 0.262 rad of
    elevator (one surface per input, its own limit); inputs beyond a limit saturate the PWM at
    the range; limit_surfaces clips each surface (and an extra cap)."""
    m = InputMap(throttle=(4,), pwm_min_us=1000.0, pwm_max_us=2000.0, pwm_center_us=1500.0,
                 surfaces=(Surface("aileron", (1,), 0.524, 1.0, (1.0, 0.0, 0.0)),
                           Surface("elevator", (2,), 0.262, 1.0, (0.0, 1.0, 0.0)),
                           Surface("rudder", (3,), 0.35, 1.0, (0.0, 0.0, 1.0))))  # fmt: skip
    assert m.inputs_of([2000.0, 2000.0, 1000.0, 1500.0], False) == pytest.approx((0.5, 0.524, 0.262, -0.35))
    np.testing.assert_array_equal(m.pwm_of([1.2, 0.6, -0.3, 0.0]), [2000.0, 1000.0, 1500.0, 2000.0])
    assert m.limit_surfaces([0.0, 0.6, -0.3, 0.1]) == (0.524, -0.262, 0.1)
    assert m.limit_surfaces([0.0, 0.6, -0.3, 0.4], 0.3) == (0.3, -0.262, 0.3)
    assert m.input_limits_rad() == (0.524, 0.262, 0.35)
    assert "surfaces" in m.to_mapping()  # two limits: the v2 form cannot say it
    assert InputMap.from_mapping(m.to_mapping()) == m


BAD = [
    ({**VTAIL, "surfaces": []}, "'surfaces' must be a list of 1..16"),
    ({**VTAIL, "surfaces": [dict(VTAIL["surfaces"][0], sign=0.5)]}, "sign must be 1.0 or -1.0"),
    ({**VTAIL, "surfaces": [dict(VTAIL["surfaces"][0], outputs=[4])]}, "output 4 drives both throttle"),
    ({**VTAIL, "surfaces": [dict(s, mix={"elevator": 1.0, "rudder": 1.0}) for s in VTAIL["surfaces"][1:]]},
     "cannot un-mix rudder"),
    ({**VTAIL, "surfaces": [dict(VTAIL["surfaces"][0], mix={"flaps": 1.0})]}, "'mix' must map some of"),
    ({**VTAIL, "surfaces": [dict(VTAIL["surfaces"][0], mix={})]}, "mixes no input"),
    ({**VTAIL, "surfaces": [dict(VTAIL["surfaces"][0], max_rad=0.0)]}, "max_rad must be positive"),
    ({**VTAIL, "pwm_center_us": 900.0}, "pwm_min_us < pwm_center_us < pwm_max_us"),
]  # fmt: skip


@pytest.mark.parametrize(("mapping", "fragment"), BAD)
def test_bad_maps_are_one_line_errors(mapping: dict, fragment: str) -> None:
    with pytest.raises(MappingError) as info:
        InputMap.from_mapping(mapping)
    assert str(info.value).startswith("actuator_mapping ") and fragment in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_v2_gains_still_load(path: Path) -> None:
    """The shipped gains are schema 2 (not regenerated) and load; their v2 map reads PWM with
    the v2 arithmetic (the mean of the throttle outputs; 1500 us is 0 rad)."""
    g = read_gain_file(path)
    assert g.meta.schema_version == 2 and "surfaces" not in g.meta.actuator_mapping
    mb = MeasurementBuilder(g, EstimatorConfig(), 1.0 / g.meta.rate_hz)
    u = mb.inputs_of([1600.0, 1500.0, 1400.0, 1200.0, 1400.0], False)
    assert u == pytest.approx((0.3, 0.1 / 0.5 * 0.35, 0.0, -0.1 / 0.5 * 0.35), abs=1e-15)


def test_v3_gain_round_trips_with_a_v_tail_map(tmp_path: Path) -> None:
    """Schema 3: a gain whose map is the surfaces form is written, read back equal, and its
    runtime un-mixes the V-tail's PWM into the inputs they were made from (1e-12)."""
    g = synthetic_gain(np.random.default_rng(2), n_xi=1, order=1, block_size=6)
    g = dataclasses.replace(g, meta=dataclasses.replace(g.meta, actuator_mapping=VTAIL))
    path = tmp_path / "v3.npz"
    wrote = write_gain_file(path, g)
    back = read_gain_file(path)
    assert SCHEMA_VERSION == 3 and back.meta.schema_version == 3 and back.meta == wrote.meta
    assert back.meta.actuator_mapping == VTAIL
    mb = MeasurementBuilder(back, EstimatorConfig(), 0.02)
    u = [0.55, -0.2, 0.07, -0.03]
    pwm = InputMap.from_mapping(VTAIL).pwm_of(u)
    np.testing.assert_allclose(mb.inputs_of(list(pwm), False), u, atol=1e-12)


def _resummed(src: Path, dst: Path, meta: dict) -> None:
    with np.load(src, allow_pickle=False) as npz:
        members = {k: npz[k] for k in npz.files}
    doc = json.loads(members[META_KEY].tobytes().decode())
    doc.update(meta)
    doc["arrays_sha256"] = arrays_sha256({k: v for k, v in members.items() if k in ARRAY_NAMES})
    members[META_KEY] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    members[CHECKSUM_KEY] = np.frombuffer(meta_checksum(members[META_KEY].tobytes()).encode(), dtype=np.uint8)
    with dst.open("wb") as fh:
        np.savez_compressed(fh, **members)


@pytest.mark.parametrize(("meta", "fragment"), [
    ({"schema_version": 2, "actuator_mapping": VTAIL}, "'surfaces' needs schema_version 3"),
    ({"actuator_mapping": {**VTAIL, "surfaces": [dict(VTAIL["surfaces"][0], sign=2.0)]}},
     "sign must be 1.0 or -1.0"),
])  # fmt: skip
def test_bad_v3_maps_refused(tmp_path: Path, meta: dict, fragment: str) -> None:
    """A surfaces map in a file that claims schema 2, or a malformed one (checksums valid, so
    only the map check can see it): one-line GainFileError."""
    good = tmp_path / "good.npz"
    write_gain_file(good, synthetic_gain(np.random.default_rng(3), n_xi=0, block_size=6))
    bad = tmp_path / "bad.npz"
    _resummed(good, bad, meta)
    with pytest.raises(GainFileError) as info:
        read_gain_file(bad)
    assert fragment in str(info.value) and "\n" not in str(info.value)
