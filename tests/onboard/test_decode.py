"""Tests of the sans-I/O MAVLink decoder and encoder (onboard.mavlink.decode/encode).

Expected values come from the frames the tests build themselves with pymavlink (the
encoded field values, rounded to float32 as MAVLink carries them), from closed forms
(ArduPilot's wind direction convention, uint32 wrap, quaternion <-> Euler), and from
MAVLink's sequence-number rules (a sender increments seq by one per frame, mod 256).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.mavlink.decode import COUNTER_KEYS, Decoder
from onboard.mavlink.encode import (
    Encoder,
    Signing,
    encode_command_long,
    encode_heartbeat,
    encode_set_message_interval,
    encode_wind_cov,
)
from onboard.records import (
    ActuatorOutputs,
    Attitude,
    AttitudeQuaternion,
    AutopilotWind,
    BodyRates,
    CommandAck,
    GlobalPosition,
    Heartbeat,
    PositionNed,
    SystemTime,
    VfrHud,
    euler_from_quaternion_wxyz,
)

F32 = np.float32


def _pack(msg: object, seq: int, sysid: int = 1, compid: int = 1, v1: bool = False) -> bytes:
    tx = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    tx.seq = seq % 256
    return bytes(msg.pack(tx, force_mavlink1=v1))  # type: ignore[attr-defined]


def _attitude_frame(seq: int, t_ms: int = 1000, roll: float = 0.1, sysid: int = 1) -> bytes:
    m = mav.MAVLink_attitude_message(t_ms, roll, -0.05, 1.2, 0.01, -0.02, 0.03)
    return _pack(m, seq, sysid=sysid)


def _mixed_stream() -> tuple[list[bytes], int]:
    """Frames of every supported type plus one unsupported (SYS_STATUS) and one MAVLink1
    frame; returns (frames, number of records they should give)."""
    msgs = [
        mav.MAVLink_heartbeat_message(1, 12, 81, 0x10000, 4, 3),
        mav.MAVLink_attitude_message(1000, 0.1, -0.05, 1.2, 0.01, -0.02, 0.03),
        mav.MAVLink_attitude_quaternion_message(1010, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, [0, 0, 0, 0]),
        mav.MAVLink_highres_imu_message(
            1_020_000, 0, 0, -9.8, 0.4, 0.5, 0.6, 0, 0, 0, 1013, 0, 10, 20, 0b111000, 0
        ),
        mav.MAVLink_local_position_ned_message(1030, 10.0, -20.0, -50.0, 18.0, 2.0, -0.5),
        mav.MAVLink_global_position_int_message(
            1040, 475_000_000, 85_000_000, 550_000, 50_000, 1800, 200, -50, 9000
        ),
        mav.MAVLink_servo_output_raw_message(1_050_000, 0, *range(1100, 1116)),
        mav.MAVLink_vfr_hud_message(19.5, 20.1, 90, 55, 550.0, 0.5),
        mav.MAVLink_wind_cov_message(1_060_000, 1.0, -2.0, 0.1, 0.5, 0.2, 550.0, 0.3, 0.1),
        mav.MAVLink_wind_message(90.0, 5.0, 0.0),
        mav.MAVLink_command_ack_message(511, 0, 0, 0, 0, 0),
        mav.MAVLink_system_time_message(1_700_000_000_000_000, 1070),
        mav.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, 90, 0, 0, 0, 0, 0, 0),
    ]
    frames = [_pack(m, seq) for seq, m in enumerate(msgs)]
    frames.append(
        _pack(mav.MAVLink_attitude_message(1100, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0), len(frames), v1=True)
    )
    return frames, len(frames) - 1  # SYS_STATUS gives no record


def _feed_all(dec: Decoder, chunks: list[bytes]) -> list:
    out = []
    for c in chunks:
        out.extend(dec.feed(c))
    out.extend(dec.close())
    return out


def test_every_supported_type_decodes_with_the_encoded_values() -> None:
    # Expected: the values put into the frames above, float32-rounded, converted to SI.
    frames, n = _mixed_stream()
    dec = Decoder()
    recs = [r.record for r in _feed_all(dec, [b"".join(frames)])]
    assert len(recs) == n
    by_type = {type(r): r for r in recs if not (isinstance(r, Attitude) and r.time_boot_us == 1_100_000)}
    assert by_type[Heartbeat] == Heartbeat(1, 1, 1, 12, 81, 0x10000, 4)
    att = by_type[Attitude]
    assert att.time_boot_us == 1_000_000 and att.roll_rad == float(F32(0.1))
    assert att.yawspeed_radps == float(F32(0.03))
    aq = by_type[AttitudeQuaternion]
    assert aq.q_wxyz == (1.0, 0.0, 0.0, 0.0) and aq.reset_counter is None
    assert by_type[BodyRates] == BodyRates(
        1_020_000, float(F32(0.4)), float(F32(0.5)), float(F32(0.6)), "HIGHRES_IMU"
    )
    pos = by_type[PositionNed]
    assert (pos.time_boot_us, pos.x_m, pos.z_m, pos.vx_mps) == (1_030_000, 10.0, -50.0, 18.0)
    gp = by_type[GlobalPosition]
    assert gp.lat_deg == pytest.approx(47.5) and gp.alt_rel_m == pytest.approx(50.0)
    assert gp.vn_mps == pytest.approx(18.0) and gp.vd_mps == pytest.approx(-0.5)
    assert gp.heading_deg == pytest.approx(90.0)
    act = by_type[ActuatorOutputs]
    assert act.outputs == tuple(float(v) for v in range(1100, 1116)) and not act.normalized
    assert act.time_boot_us == 1_050_000 and act.source == "SERVO_OUTPUT_RAW"
    assert by_type[VfrHud].throttle_pct == 55.0 and by_type[VfrHud].heading_deg == 90.0
    assert by_type[CommandAck] == CommandAck(511, 0)
    assert by_type[SystemTime] == SystemTime(1_700_000_000_000_000, 1_070_000)
    winds = [r for r in recs if isinstance(r, AutopilotWind)]
    cov = next(w for w in winds if w.source == "WIND_COV")
    assert (cov.wind_n_mps, cov.wind_e_mps) == (1.0, -2.0) and cov.time_boot_us == 1_060_000
    # ArduPilot WIND: from 90° (east) at 5 m/s -> air moves west: v_E = -5, v_N = 0.
    ap = next(w for w in winds if w.source == "WIND")
    assert ap.wind_e_mps == pytest.approx(-5.0) and ap.wind_n_mps == pytest.approx(0.0, abs=1e-9)
    assert ap.time_boot_us is None
    c = dec.counters
    assert c["frames_ok"] == len(frames) and c["unsupported_type"] == 1
    assert c["junk_bytes"] == 0 and c["lost"] == 0 and set(c) == set(COUNTER_KEYS)


def test_bytewise_and_chunked_feeding_give_the_same_records() -> None:
    # Same bytes, any split: the decoder is incremental, so the records must be identical.
    frames, _ = _mixed_stream()
    data = b"".join(frames)
    whole = [r.record for r in _feed_all(Decoder(), [data])]
    bytewise = [r.record for r in _feed_all(Decoder(), [data[i : i + 1] for i in range(len(data))])]
    rng = np.random.default_rng(7)
    cuts = np.sort(rng.choice(np.arange(1, len(data)), size=40, replace=False))
    pieces = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)])]
    chunked = [r.record for r in _feed_all(Decoder(), pieces)]
    assert whole == bytewise == chunked


def test_junk_interleaved_gives_the_same_records_and_is_counted() -> None:
    # Junk between frames, including start markers with large "lengths" that would make
    # a frame-length-trusting parser swallow the next frames. Every junk byte is counted.
    frames, _ = _mixed_stream()
    clean = [r.record for r in _feed_all(Decoder(), [b"".join(frames)])]
    rng = np.random.default_rng(1)
    parts: list[bytes] = []
    junk_total = 0
    for k, f in enumerate(frames):
        junk = bytes(rng.integers(0, 256, size=int(rng.integers(0, 40)), dtype=np.uint8))
        if k % 3 == 0:
            junk += bytes([0xFD, 250, 0])  # a v2 marker claiming a 262-byte frame
        if k % 4 == 1:
            junk += bytes([0xFE, 200])
        parts += [junk, f]
        junk_total += len(junk)
    dec = Decoder()
    got = [r.record for r in _feed_all(dec, [b"".join(parts)])]
    assert got == clean
    assert dec.counters["junk_bytes"] == junk_total
    assert dec.counters["frames_ok"] == len(frames)
    # The same, byte by byte: records come out without waiting for the junk "frames".
    data = b"".join(parts)
    dec2 = Decoder()
    assert [r.record for r in _feed_all(dec2, [data[i : i + 1] for i in range(len(data))])] == clean


def test_pymavlink_parse_buffer_loses_frames_behind_junk_marker_and_decoder_does_not() -> None:
    # Documents why the framing is our own: pymavlink drops the claimed length.
    frames = [_attitude_frame(s, 1000 + s) for s in range(3)]
    data = frames[0] + bytes([0xFD, 200, 0, 0, 0, 1, 1, 0, 0, 0]) + frames[1] + frames[2]
    rx = mav.MAVLink(None)
    rx.robust_parsing = True
    names = [m.get_type() for m in rx.parse_buffer(data) or []]
    assert names.count("ATTITUDE") == 1
    assert len(Decoder().feed(data)) == 3


def test_bad_crc_frame_is_counted_and_the_rest_decode() -> None:
    frames = [_attitude_frame(s, 1000 + 10 * s) for s in range(5)]
    bad = bytearray(frames[2])
    bad[12] ^= 0x01  # a payload bit: CRC no longer matches
    dec = Decoder()
    out = _feed_all(dec, [frames[0], frames[1], bytes(bad), frames[3], frames[4]])
    assert [r.record.time_boot_us for r in out] == [1_000_000, 1_010_000, 1_030_000, 1_040_000]
    assert dec.counters["bad_crc"] == 1
    assert dec.counters["lost"] == 1  # seq 2 never verified


def test_unknown_message_id_is_counted_and_not_trusted() -> None:
    # A well-formed v2 frame with a message id outside the dialect (0x0ABCDE).
    payload = bytes(range(20))
    hdr = bytes([0xFD, len(payload), 0, 0, 0, 1, 1, 0xDE, 0xBC, 0x0A])
    unknown = hdr + payload + b"\x00\x00"
    dec = Decoder()
    out = _feed_all(dec, [_attitude_frame(0), unknown, _attitude_frame(1, 2000)])
    assert len(out) == 2
    assert dec.counters["unknown_msgid"] >= 1
    assert dec.counters["junk_bytes"] == len(unknown)


@pytest.mark.parametrize(
    ("seqs", "expected"),
    [
        # (sequence numbers sent, counters): gaps are lost; a repeat is a duplicate; a
        # late arrival of a missing number is reordered and no longer lost.
        ([0, 1, 2, 3], {"lost": 0, "duplicate": 0, "reordered": 0}),
        ([0, 1, 5], {"lost": 3, "duplicate": 0, "reordered": 0}),
        ([0, 1, 2, 2, 3], {"lost": 0, "duplicate": 1, "reordered": 0}),
        ([0, 1, 3, 2, 4], {"lost": 0, "duplicate": 0, "reordered": 1}),
        ([0, 1, 3, 4, 1], {"lost": 1, "duplicate": 1, "reordered": 0}),
        ([254, 255, 0, 1], {"lost": 0, "duplicate": 0, "reordered": 0}),  # wraps at 256
        ([250, 255, 3], {"lost": 4 + 3, "duplicate": 0, "reordered": 0}),
    ],
)
def test_sequence_accounting(seqs: list[int], expected: dict[str, int]) -> None:
    dec = Decoder()
    out = _feed_all(dec, [_attitude_frame(s, 1000 + i) for i, s in enumerate(seqs)])
    assert len(out) == len(seqs)  # counted, not dropped: alignment drops by time
    c = dec.counters
    assert {k: c[k] for k in expected} == expected


def test_sequence_restart_after_reboot_is_one_reset_not_duplicates() -> None:
    seqs = list(range(60)) + list(range(10))
    dec = Decoder()
    _feed_all(dec, [_attitude_frame(s, 1000 + i) for i, s in enumerate(seqs)])
    c = dec.counters
    assert (c["seq_reset"], c["duplicate"], c["lost"], c["reordered"]) == (1, 0, 0, 0)


def test_sequences_are_tracked_per_sender() -> None:
    # Two senders interleaved, each gap-free: nothing lost.
    frames = []
    for s in range(10):
        frames += [_attitude_frame(s, 1000 + s, sysid=1), _attitude_frame(100 + s, 1000 + s, sysid=2)]
    dec = Decoder()
    _feed_all(dec, frames)
    assert dec.counters["lost"] == 0 and dec.counters["duplicate"] == 0


@pytest.mark.parametrize(
    "fields",
    [
        {"roll": math.nan},
        {"pitch": math.inf},
        {"yawspeed": -math.inf},
        {"pitch": 3.0},  # |pitch| > 90°: impossible for ZYX Euler
        {"rollspeed": 400.0},  # 400 rad/s: beyond any gyro
    ],
)
def test_nan_or_absurd_attitude_is_rejected_and_counted(fields: dict[str, float]) -> None:
    v = {"roll": 0.1, "pitch": 0.0, "yaw": 0.0, "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": 0.0}
    v.update(fields)
    m = mav.MAVLink_attitude_message(
        1000, v["roll"], v["pitch"], v["yaw"], v["rollspeed"], v["pitchspeed"], v["yawspeed"]
    )
    dec = Decoder()
    out = _feed_all(dec, [_attitude_frame(0), _pack(m, 1), _attitude_frame(2, 3000)])
    assert len(out) == 2
    assert dec.counters["nan_field"] == 1 and dec.counters["frames_ok"] == 3


def test_unix_time_stamp_is_rejected_as_epoch_time() -> None:
    m = mav.MAVLink_highres_imu_message(
        1_700_000_000_000_000, 0, 0, 0, 0.1, 0.2, 0.3, 0, 0, 0, 0, 0, 0, 0, 0b111000, 0
    )
    dec = Decoder()
    assert _feed_all(dec, [_pack(m, 0)]) == []
    assert dec.counters["epoch_time"] == 1


def test_servo_output_raw_uint32_time_is_unwrapped_with_the_senders_boot_time() -> None:
    # 5000 s after boot: SERVO_OUTPUT_RAW.time_usec (uint32) has wrapped once (2³² µs ≈ 4295 s).
    t_us = 5_000_100_000
    att = _pack(mav.MAVLink_attitude_message(5_000_000, 0, 0, 0, 0, 0, 0), 0)
    servo = _pack(mav.MAVLink_servo_output_raw_message(t_us % (1 << 32), 0, *([1500] * 16)), 1)
    out = _feed_all(Decoder(), [att, servo])
    assert out[1].record.time_boot_us == t_us


def test_recv_time_is_that_of_the_chunk_with_the_first_byte() -> None:
    f0, f1 = _attitude_frame(0), _attitude_frame(1, 2000)
    dec = Decoder()
    a = dec.feed(f0 + f1[:5], recv_time_s=10.0)
    b = dec.feed(f1[5:], recv_time_s=11.0)
    assert [r.recv_time_s for r in a + b] == [10.0, 10.0]
    c = dec.feed(_attitude_frame(2, 3000), recv_time_s=12.0)
    assert c[0].recv_time_s == 12.0


def test_truncated_frame_at_close_is_counted() -> None:
    f = _attitude_frame(0)
    dec = Decoder()
    assert dec.feed(f[:-3]) == []
    assert dec.close() == []
    assert dec.counters["truncated"] >= 1 and dec.pending_bytes == 0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(junk=st.binary(max_size=2000), split=st.integers(min_value=1, max_value=64))
def test_random_bytes_never_raise_and_the_decoder_recovers(junk: bytes, split: int) -> None:
    # Property: any bytes, any split: no exception, bounded buffer, and a good frame after
    # the junk (and after close of a candidate) still decodes.
    dec = Decoder()
    for i in range(0, len(junk), split):
        dec.feed(junk[i : i + split])
        assert dec.pending_bytes <= 280 + split
    tail = b"".join(_attitude_frame(s, 9000 + s) for s in range(3))
    out = dec.feed(tail) + dec.close()
    assert sum(isinstance(r.record, Attitude) and r.record.time_boot_us >= 9_000_000 for r in out) >= 2
    c = dec.counters
    assert all(v >= 0 for v in c.values())


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_bit_flips_in_a_valid_stream_never_raise(data: st.DataObject) -> None:
    frames, _ = _mixed_stream()
    buf = bytearray(b"".join(frames))
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(0, len(buf) - 1))
        buf[pos] ^= 1 << data.draw(st.integers(0, 7))
    dec = Decoder()
    out = dec.feed(bytes(buf)) + dec.close()
    assert len(out) <= len(frames)
    assert dec.counters["bytes_in"] == len(buf)


# -- signing -----------------------------------------------------------------------------

KEY = bytes(range(32))


def test_signed_frames_without_a_key_are_counted_not_fatal() -> None:
    enc = Encoder(sysid=1, compid=1, signing_key=KEY, signing_time_s=1.7e9)
    frames = [enc.heartbeat(), enc.wind_cov(time_boot_us=5, wind_ned_mps=(1, 2, 0), var_ned_m2ps2=(1, 1, 1))]
    dec = Decoder()
    out = _feed_all(dec, frames)
    assert len(out) == 2
    assert dec.counters["signed"] == 2 and dec.counters["signed_no_key"] == 2


def test_signature_is_checked_with_a_key() -> None:
    enc = Encoder(sysid=1, compid=191, signing_key=KEY, signing_time_s=1.7e9)
    f1 = enc.heartbeat()
    f2 = enc.heartbeat()
    good = Decoder(signing_key=KEY)
    assert len(_feed_all(good, [f1, f2, f1])) == 2  # the replayed f1 is rejected
    assert good.counters["bad_signature"] == 1
    wrong = Decoder(signing_key=bytes(32))
    assert _feed_all(wrong, [f1, f2]) == [] and wrong.counters["bad_signature"] == 2
    strict = Decoder(signing_key=KEY, accept_unsigned=False)
    assert _feed_all(strict, [encode_heartbeat()]) == []
    assert strict.counters["unsigned_rejected"] == 1


def test_signed_wind_cov_is_accepted_by_a_signed_pymavlink_receiver() -> None:
    enc = Encoder(sysid=1, compid=191, signing_key=KEY, link_id=3, signing_time_s=1.7e9)
    data = b"".join(
        enc.wind_cov(time_boot_us=k, wind_ned_mps=(1.0, 2.0, 0.0), var_ned_m2ps2=(0.1, 0.1, 0.1))
        for k in range(3)
    )
    rx = mav.MAVLink(None)
    rx.signing.secret_key = KEY
    msgs = rx.parse_buffer(data) or []
    assert [m.get_type() for m in msgs] == ["WIND_COV"] * 3
    assert rx.signing.goodsig_count == 3 and rx.signing.badsig_count == 0
    assert all(m._signed and m._link_id == 3 for m in msgs)


def test_signing_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError):
        Signing(b"short", 0, 0)
    with pytest.raises(ValueError):
        Signing(KEY, 256, 0)


# -- encoding ----------------------------------------------------------------------------


def test_wind_cov_round_trip_through_pymavlink() -> None:
    # Mapping (encode.py docstring): horiz_accuracy = sqrt(var_n + var_e), vert = sqrt(var_d).
    data = encode_wind_cov(
        time_boot_us=123_456_789,
        wind_ned_mps=(3.5, -2.25, 0.125),
        var_ned_m2ps2=(0.09, 0.16, 0.04),
        sysid=7,
        compid=191,
        seq=42,
        wind_alt_msl_m=512.0,
    )
    rx = mav.MAVLink(None)
    (m,) = rx.parse_buffer(data) or []
    assert m.get_type() == "WIND_COV" and data[0] == 0xFD  # MAVLink 2
    assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (7, 191, 42)
    assert (m.time_usec, m.wind_x, m.wind_y, m.wind_z) == (123_456_789, 3.5, -2.25, 0.125)
    assert m.horiz_accuracy == pytest.approx(0.5, rel=1e-6)
    assert m.vert_accuracy == pytest.approx(0.2, rel=1e-6)
    assert math.isnan(m.var_horiz) and math.isnan(m.var_vert)
    assert m.wind_alt == 512.0
    # ... and through our own decoder.
    (r,) = Decoder().feed(data)
    assert (r.sysid, r.compid, r.seq) == (7, 191, 42)
    assert r.record == AutopilotWind(123_456_789, 3.5, -2.25, 0.125, None, None, "WIND_COV")


def test_command_and_heartbeat_encoders() -> None:
    rx = mav.MAVLink(None)
    (m,) = rx.parse_buffer(encode_set_message_interval(30, 20_000, 1, 1, sysid=1, compid=191)) or []
    assert m.get_type() == "COMMAND_LONG" and m.command == 511
    assert (m.param1, m.param2, m.target_system, m.target_component) == (30.0, 20_000.0, 1, 1)
    (c,) = rx.parse_buffer(encode_command_long(512, (33.0,), target_system=1, target_component=1)) or []
    assert c.command == 512 and c.param1 == 33.0 and c.param7 == 0.0
    (h,) = rx.parse_buffer(encode_heartbeat(sysid=1, compid=191)) or []
    assert (h.type, h.autopilot) == (mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID)
    with pytest.raises(ValueError):
        encode_command_long(1, tuple([0.0] * 8), target_system=1, target_component=1)


def test_encoder_increments_sequence_numbers() -> None:
    enc = Encoder(sysid=2, compid=191)
    seqs = [Decoder().feed(enc.heartbeat())[0].seq for _ in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0


# -- records -----------------------------------------------------------------------------


@pytest.mark.parametrize(("roll", "pitch", "yaw"), [(0.3, -0.2, 2.5), (-1.0, 0.7, -3.0), (0, 0, 0)])
def test_euler_from_quaternion_inverts_the_zyx_construction(roll: float, pitch: float, yaw: float) -> None:
    # Closed form: q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll) for ZYX Euler angles.
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    assert euler_from_quaternion_wxyz(w, x, y, z) == pytest.approx((roll, pitch, yaw), abs=1e-12)
