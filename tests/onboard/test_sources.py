"""Tests of the replay readers (onboard.sources.tlog, onboard.sources.ulog).

Expected values: tlogs written here from pymavlink-encoded frames with known timestamps;
for the real logs in ../shared/data/real, the message counts and wind statistics in their
.provenance.txt files (an independent pymavlink / pyulog inspection). Tests on the real
logs skip when ../shared is absent.
"""

from __future__ import annotations

import ast
import itertools
import re
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.errors import LogError
from onboard.records import (
    ActuatorOutputs,
    Attitude,
    AttitudeQuaternion,
    AutopilotWind,
    BodyRates,
    PositionNed,
    euler_from_quaternion_wxyz,
)
from onboard.sources.tlog import read_tlog
from onboard.sources.ulog import read_ulog

REPO = Path(__file__).resolve().parents[2]
REAL = REPO / ".." / "shared" / "data" / "real"
ALFA = REAL / "alfa_carbonZ_2018-07-18-15-53-31_engine_failure.tlog"
QUADPLANE = REAL / "ardupilot_quadplane_SITL_vtol.tlog"
ULG_QUAD = REAL / "px4_quad_flight_esc_status_log.ulg"
ULG_VTOL = REAL / "px4_vtol_ground_sample_log_small.ulg"
ULG_CORRUPT = REAL / "px4_fw_bench_modern_topics_corrupt_format_not_utf8.ulg"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path.name} not available (../shared absent)")
    return path


def _provenance_msgs(log: Path) -> dict[str, int]:
    """The ``msgs {...}`` dict of the automatic inspection in the provenance file."""
    text = Path(str(log) + ".provenance.txt").read_text()
    m = re.search(r"^\s*msgs (\{.*\})\s*$", text, re.M)
    assert m, "provenance file has no msgs line"
    return ast.literal_eval(m.group(1))


# -- tlog ----------------------------------------------------------------------------------


def _frames(n: int) -> list[bytes]:
    tx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        if k % 2 == 0:
            msg = tx.attitude_encode(1000 + 20 * k, 0.01 * k, 0.0, 0.5, 0.0, 0.0, 0.0)
        else:
            msg = tx.local_position_ned_encode(1000 + 20 * k, k, 0.0, -50.0, 18.0, 0.0, 0.0)
        out.append(bytes(msg.pack(tx)))
        tx.seq = (tx.seq + 1) % 256
    return out


def _write_tlog(path: Path, frames: list[bytes], t0_us: int = 1_700_000_000_000_000) -> list[int]:
    stamps = [t0_us + 20_000 * k for k in range(len(frames))]
    path.write_bytes(b"".join(struct.pack(">Q", t) + f for t, f in zip(stamps, frames)))
    return stamps


def test_tlog_reader_gives_every_frame_with_its_timestamp(tmp_path: Path) -> None:
    frames = _frames(50)
    stamps = _write_tlog(tmp_path / "a.tlog", frames)
    reader = read_tlog(tmp_path / "a.tlog")
    recs = list(reader)
    assert len(recs) == 50
    assert [r.recv_time_s for r in recs] == pytest.approx([t * 1e-6 for t in stamps], abs=1e-6)
    assert [r.seq for r in recs] == list(range(50))
    assert isinstance(recs[0].record, Attitude) and isinstance(recs[1].record, PositionNed)
    c = reader.counters
    assert c["tlog_records"] == 50 and c["frames_ok"] == 50
    assert c["tlog_resync"] == 0 and c["junk_bytes"] == 0 and c["tlog_truncated_tail"] == 0
    assert reader.msg_counts == {"ATTITUDE": 25, "LOCAL_POSITION_NED": 25}


def test_tlog_small_chunks_give_the_same_records(tmp_path: Path) -> None:
    from onboard.sources.tlog import TlogReader

    _write_tlog(tmp_path / "a.tlog", _frames(40))
    big = list(TlogReader(tmp_path / "a.tlog"))
    small = list(TlogReader(tmp_path / "a.tlog", chunk_size=64))
    assert big == small


def test_tlog_corrupt_record_and_truncated_tail_are_counted(tmp_path: Path) -> None:
    frames = _frames(30)
    _write_tlog(tmp_path / "a.tlog", frames)
    data = bytearray((tmp_path / "a.tlog").read_bytes())
    rec_len = [8 + len(f) for f in frames]
    start10 = sum(rec_len[:10])
    data[start10 + 9] = 250  # record 10: length byte corrupted -> structure lost there
    data = data[:-7]  # last record cut
    (tmp_path / "b.tlog").write_bytes(bytes(data))
    reader = read_tlog(tmp_path / "b.tlog")
    recs = list(reader)
    c = reader.counters
    # Records 0-9 and 11-28 survive; 10 is corrupt, 29 truncated.
    assert len(recs) == 28
    assert c["tlog_resync"] >= 1 and c["tlog_truncated_tail"] == 1
    assert [r.seq for r in recs] == [*range(10), *range(11, 29)]
    assert c["lost"] == 1


def test_tlog_missing_empty_and_not_a_log_raise_one_line_errors(tmp_path: Path) -> None:
    (tmp_path / "empty.tlog").write_bytes(b"")
    rng = np.random.default_rng(3)
    junk = bytes(b for b in rng.integers(0, 256, 5000, dtype=np.uint8).tobytes() if b not in (0xFD, 0xFE))
    (tmp_path / "junk.tlog").write_bytes(junk)
    (tmp_path / "text.tlog").write_text("this is not a telemetry log\n" * 100)
    for name in ("missing.tlog", "empty.tlog", "junk.tlog", "text.tlog"):
        with pytest.raises(LogError) as err:
            read_tlog(tmp_path / name)
        assert "\n" not in str(err.value) and name in str(err.value)
        assert err.value.exit_status == 4


def test_tlog_bit_flipped_copies_never_raise(tmp_path: Path) -> None:
    # Mutation fuzzing (bounded sample): flipped bits anywhere in a tlog.
    frames = _frames(60)
    _write_tlog(tmp_path / "a.tlog", frames)
    clean = (tmp_path / "a.tlog").read_bytes()
    rng = np.random.default_rng(11)
    for k in range(30):
        data = bytearray(clean)
        for pos in rng.integers(0, len(data), size=int(rng.integers(1, 20))):
            data[pos] ^= 1 << int(rng.integers(0, 8))
        p = tmp_path / f"m{k}.tlog"
        p.write_bytes(bytes(data))
        try:
            reader = read_tlog(p)
        except LogError:
            continue
        recs = list(reader)
        assert len(recs) <= len(frames)


@pytest.mark.parametrize("log", [ALFA, QUADPLANE], ids=["alfa", "quadplane"])
def test_real_tlog_counts_match_the_provenance(log: Path) -> None:
    # The provenance file's counts (pymavlink's inspection) are the reference.
    _need(log)
    expected = _provenance_msgs(log)
    reader = read_tlog(log)
    recs = list(reader)
    counts = Counter(type(r.record).__name__ for r in recs)
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "WIND", "VFR_HUD", "HEARTBEAT"):
        assert reader.msg_counts.get(name) == expected[name], name
    assert counts["Attitude"] == expected["ATTITUDE"]
    assert counts["PositionNed"] == expected["LOCAL_POSITION_NED"]
    assert counts["ActuatorOutputs"] == expected["SERVO_OUTPUT_RAW"]
    assert counts["AutopilotWind"] == expected["WIND"]
    c = reader.counters
    assert c["tlog_resync"] == 0 and c["bad_crc"] == 0 and c["nan_field"] == 0
    times = [r.recv_time_s for r in recs]
    assert all(t is not None for t in times)


def test_alfa_ardupilot_wind_converges_to_a_southward_wind() -> None:
    # Provenance: WIND converges to ~2 m/s "blowing roughly towards the south" (v_N < 0).
    _need(ALFA)
    winds = [r.record for r in read_tlog(ALFA) if isinstance(r.record, AutopilotWind)]
    last = winds[-50:]
    vn = float(np.mean([w.wind_n_mps for w in last]))
    speed = float(np.mean([np.hypot(w.wind_n_mps, w.wind_e_mps) for w in last]))
    assert vn < 0 and 1.0 < speed < 3.5


# -- ULog ----------------------------------------------------------------------------------


def _assert_time_ordered(recs: list) -> None:
    t = [r.record.time_boot_us for r in recs]
    assert all(a <= b for a, b in itertools.pairwise(t))


@pytest.mark.parametrize("log", [ULG_QUAD, ULG_VTOL, ULG_CORRUPT], ids=["v1.9", "v1.11", "v1.16-corrupt"])
def test_real_ulogs_give_time_ordered_core_records(log: Path) -> None:
    _need(log)
    reader = read_ulog(log)
    recs = list(reader)
    _assert_time_ordered(recs)
    kinds = Counter(type(r.record) for r in recs)
    for kind in (Attitude, AttitudeQuaternion, BodyRates, PositionNed, ActuatorOutputs):
        assert kinds[kind] > 0, kind.__name__
    for r in recs[:500]:
        rec = r.record
        if isinstance(rec, AttitudeQuaternion):
            assert abs(np.linalg.norm(rec.q_wxyz) - 1.0) < 0.1
    att = [r.record for r in recs if isinstance(r.record, Attitude)]
    quat = [r.record for r in recs if isinstance(r.record, AttitudeQuaternion)]
    assert len(att) == len(quat)
    assert euler_from_quaternion_wxyz(*quat[10].q_wxyz) == (
        att[10].roll_rad,
        att[10].pitch_rad,
        att[10].yaw_rad,
    )


def test_ulog_topic_names_across_versions() -> None:
    # PX4 renamed the topics (wind_estimate -> wind, body rates vehicle_attitude ->
    # vehicle_angular_velocity, actuator_controls_0 -> actuator_servos/motors): the expected names
    # are the topics each log has, from the "HAS" lines of its .provenance.txt (pyulog inspection).
    _need(ULG_QUAD)
    old = read_ulog(ULG_QUAD)
    assert old.topics_used["wind"] == ["wind_estimate"]
    assert old.topics_used["body_rates"] == ["vehicle_attitude"]  # v1.9 had rollspeed...
    assert "actuator_controls_0" in old.topics_used["actuators"]
    _need(ULG_CORRUPT)
    new = read_ulog(ULG_CORRUPT)
    assert new.topics_used["wind"] == ["wind"]
    assert new.topics_used["body_rates"] == ["vehicle_angular_velocity"]
    assert {"actuator_servos", "actuator_motors"} <= set(new.topics_used["actuators"])


def test_ulog_actuator_outputs_instances_and_pwm() -> None:
    # Provenance: actuator_outputs has instances 0, 1, 2 with 361, 364, 366 samples.
    _need(ULG_QUAD)
    acts = [r.record for r in read_ulog(ULG_QUAD) if isinstance(r.record, ActuatorOutputs)]
    per_port = Counter(a.port for a in acts if a.source == "actuator_outputs")
    assert per_port == {0: 361, 1: 364, 2: 366}
    # Instance 2 is the FMU's PWM group (values checked by eye: 1000-1500 µs); instance 0
    # is all zero in this log.
    pwm = [v for a in acts if a.source == "actuator_outputs" and a.port == 2 for v in a.outputs]
    assert pwm and 900 <= float(np.median(pwm)) <= 2100
    ctl = [a for a in acts if a.source == "actuator_controls_0"]
    assert len(ctl) == 345 and all(a.normalized for a in ctl)


def test_ulog_wind_estimate_matches_the_provenance_statistics() -> None:
    # Provenance: wind_estimate windspeed_north mean -0.51, east mean -1.72 (n=123).
    _need(ULG_QUAD)
    winds = [r.record for r in read_ulog(ULG_QUAD) if isinstance(r.record, AutopilotWind)]
    assert len(winds) == 123
    assert np.mean([w.wind_n_mps for w in winds]) == pytest.approx(-0.51, abs=0.01)
    assert np.mean([w.wind_e_mps for w in winds]) == pytest.approx(-1.72, abs=0.01)
    assert all(w.var_n_m2ps2 is not None and w.var_n_m2ps2 >= 0 for w in winds)


def test_corrupt_ulog_is_reported_and_sorted() -> None:
    # Provenance: corrupt format message (pyulog file_corruption=True), out-of-order chunks.
    _need(ULG_CORRUPT)
    reader = read_ulog(ULG_CORRUPT)
    assert reader.counters["file_corrupt"] == 1
    assert reader.counters["out_of_order"] > 0
    _assert_time_ordered(list(reader))


def test_truncated_ulog_is_counted_not_fatal(tmp_path: Path) -> None:
    _need(ULG_QUAD)
    data = ULG_QUAD.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2 + 1])
    reader = read_ulog(cut)
    recs = list(reader)
    assert reader.counters["truncated"] == 1
    assert 0 < len(recs) < reader.counters["records"] + 1
    _assert_time_ordered(recs)
    assert read_ulog(ULG_QUAD).counters["truncated"] == 0


def test_ulog_bad_files_raise_one_line_errors(tmp_path: Path) -> None:
    (tmp_path / "empty.ulg").write_bytes(b"")
    (tmp_path / "rand.ulg").write_bytes(
        np.random.default_rng(5).integers(0, 256, 4000, dtype=np.uint8).tobytes()
    )
    files = ["missing.ulg", "empty.ulg", "rand.ulg"]
    if ULG_QUAD.exists():
        (tmp_path / "header_only.ulg").write_bytes(ULG_QUAD.read_bytes()[:2000])
        files.append("header_only.ulg")
    for name in files:
        with pytest.raises(LogError) as err:
            read_ulog(tmp_path / name)
        assert "\n" not in str(err.value) and err.value.exit_status == 4


def test_ulog_bit_flipped_copies_never_raise_anything_but_log_error(tmp_path: Path) -> None:
    _need(ULG_VTOL)
    clean = ULG_VTOL.read_bytes()
    rng = np.random.default_rng(2)
    for k in range(6):
        data = bytearray(clean)
        for pos in rng.integers(0, len(data), size=50):
            data[pos] ^= 1 << int(rng.integers(0, 8))
        p = tmp_path / f"m{k}.ulg"
        p.write_bytes(bytes(data))
        try:
            recs = list(read_ulog(p))
        except LogError:
            continue
        _assert_time_ordered(recs)


def test_onboard_imports_neither_pyulog_nor_scipy_at_import() -> None:
    code = (
        "import sys, onboard.records, onboard.mavlink.decode, onboard.mavlink.encode, "
        "onboard.sources.tlog, onboard.sources.ulog\n"
        "bad = [m for m in ('pyulog', 'scipy', 'cvxpy', 'offline_synth', 'sitl') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
