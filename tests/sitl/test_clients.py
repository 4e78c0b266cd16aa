"""Real MAVLink clients against a running sitl on loopback: mavsdk 4.1 and pymavlink mavutil.

sitl runs as `python -m sitl fly --realtime --udp 127.0.0.1:<port>` in a subprocess; the
client listens on that free port (udpin), as a companion does with PX4's onboard link.
"""

from __future__ import annotations

import asyncio
import math
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.network


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def _sitl(port: int, duration_s: float = 30.0) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "fly", "--realtime", "--udp", f"127.0.0.1:{port}",
         "--duration", str(duration_s), "--turbulence", "light"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def test_mavsdk_discovers_sets_rate_and_receives() -> None:
    """mavsdk 4.1 (ctypes, mavsdk.asyncio): discovers the autopilot, set_rate_attitude_euler
    returns without a timeout (sitl ACKs SET_MESSAGE_INTERVAL within MAVSDK's 2 s), and
    attitude and position telemetry arrive within 5 s of that."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = _free_udp_port()

    async def first(gen, timeout: float):  # type: ignore[no-untyped-def]
        async def one():  # type: ignore[no-untyped-def]
            async for item in gen:
                return item

        return await asyncio.wait_for(one(), timeout)

    async def run() -> tuple[object, object, float]:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{port}")
            with _sitl(port):
                system = await m.first_autopilot(timeout_s=15.0)
                assert system is not None
                tel = TelemetryAsync(system)
                await tel.set_rate_attitude_euler(20.0)  # raises TelemetryError on timeout
                t0 = time.monotonic()
                att = await first(tel.subscribe_attitude_euler(), 5.0)
                pos = await first(tel.subscribe_position(), 5.0)
                return att, pos, time.monotonic() - t0

    att, pos, elapsed = asyncio.run(run())
    assert elapsed < 5.0
    assert abs(att.roll_deg) < 60 and abs(att.pitch_deg) < 30  # type: ignore[attr-defined]
    assert abs(pos.relative_altitude_m - 76.0) < 15.0  # type: ignore[attr-defined]
    assert abs(pos.latitude_deg - 36.1627) < 0.01  # type: ignore[attr-defined]


def test_mavsdk_status_params_and_ftp_answer_without_timeouts() -> None:
    """Issue #17 item 12 (attack: sitl sent no SYS_STATUS, EXTENDED_SYS_STATE, GPS_RAW_INT or
    BATTERY_STATUS and ignored PARAM_* and FTP, so these MAVSDK calls timed out or read False).
    Expected values, their source: landed_state IN_AIR and in_air True (sitl's
    EXTENDED_SYS_STATE), a 3D fix with 14 satellites (its GPS_RAW_INT), a 3S pack between
    10.5 V and 12.45 V (3 x 3.5 .. 3 x 4.15 V, its battery model), the health of the sensors
    it declares present and healthy in SYS_STATUS, FW_AIRSPD_TRIM the flight's trim airspeed
    (what sitl sends; the MTD trims at 12..25 m/s), a set-and-read-back of a PX4 INT32
    parameter, and FTP refused (an FtpError, not a timeout) within the 5 s bound."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FixType, LandedState, TelemetryAsync

    port = _free_udp_port()

    async def first(gen, timeout: float = 5.0):  # type: ignore[no-untyped-def]
        async def one():  # type: ignore[no-untyped-def]
            async for item in gen:
                return item

        return await asyncio.wait_for(one(), timeout)

    async def run() -> dict[str, object]:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{port}")
            with _sitl(port):
                system = await m.first_autopilot(timeout_s=15.0)
                assert system is not None
                tel, par, ftp = TelemetryAsync(system), ParamAsync(system), FtpAsync(system)
                got: dict[str, object] = {
                    "in_air": await first(tel.subscribe_in_air()),
                    "landed": await first(tel.subscribe_landed_state()),
                    "gps": await first(tel.subscribe_gps_info()),
                    "battery": await first(tel.subscribe_battery()),
                    "health": await first(tel.subscribe_health()),
                }
                got["trim"] = await asyncio.wait_for(par.get_param_float("FW_AIRSPD_TRIM"), 5.0)
                await asyncio.wait_for(par.set_param_int("BAT1_N_CELLS", 4), 5.0)
                got["cells"] = await asyncio.wait_for(par.get_param_int("BAT1_N_CELLS"), 5.0)
                got["autostart"] = await asyncio.wait_for(par.get_param_int("SYS_AUTOSTART"), 5.0)
                t0 = time.monotonic()
                try:
                    await asyncio.wait_for(ftp.list_directory("/fs/microsd"), 5.0)
                    got["ftp"] = "answered"
                except FtpError as exc:
                    got["ftp"] = str(exc)
                got["ftp_s"] = time.monotonic() - t0
                return got

    got = asyncio.run(run())
    assert got["in_air"] is True
    assert got["landed"] == LandedState.IN_AIR
    gps = got["gps"]
    assert gps.fix_type == FixType.FIX_3D and gps.num_satellites == 14  # type: ignore[attr-defined]
    bat = got["battery"]
    assert 10.5 <= bat.voltage_v <= 12.45  # type: ignore[attr-defined]
    health = got["health"]
    for flag in ("is_gyrometer_calibration_ok", "is_accelerometer_calibration_ok",
                 "is_magnetometer_calibration_ok", "is_global_position_ok", "is_home_position_ok"):
        assert getattr(health, flag) is True, flag
    assert 12.0 <= float(got["trim"]) <= 25.0  # type: ignore[arg-type]
    assert got["cells"] == 4 and got["autostart"] == 1030
    assert got["ftp"] != "answered" and float(got["ftp_s"]) < 5.0  # type: ignore[arg-type]


def test_pymavlink_params_ftp_nak_and_request_data_stream(mavutil_v2: ModuleType) -> None:
    """pymavlink (what MAVProxy is built on): PARAM_REQUEST_LIST gets every PARAM_VALUE of
    sitl.mavlink_out.PARAMS (count and indices from that table); PARAM_REQUEST_READ by name;
    FTP OpenFileRO of MAVProxy's "@PARAM/param.pck" gets a NAK (opcode 129) with error 10
    FileNotFound, req_opcode 4, seq + 1 (the MAVLink FTP definition); REQUEST_DATA_STREAM is
    ignored as PX4 ignores it: no answer, and the streams go on."""
    from sitl.mavlink_out import PARAMS

    mavutil = mavutil_v2
    port = _free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                      source_component=190)  # fmt: skip
    mav = mavutil.mavlink
    try:
        with _sitl(port):
            assert conn.wait_heartbeat(timeout=15) is not None
            conn.mav.param_request_list_send(1, 1)
            seen: dict[int, str] = {}
            deadline = time.monotonic() + 5.0
            while len(seen) < len(PARAMS) and time.monotonic() < deadline:
                pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
                if pv is not None:
                    assert pv.param_count == len(PARAMS)
                    seen[pv.param_index] = pv.param_id
            assert sorted(seen) == list(range(len(PARAMS)))
            assert [seen[i] for i in range(len(PARAMS))] == [n for n, _, _ in PARAMS]
            conn.mav.param_request_read_send(1, 1, b"MAV_SYS_ID", -1)
            pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
            assert pv is not None and pv.param_id == "MAV_SYS_ID"
            payload = bytearray(251)
            payload[0:2] = (7).to_bytes(2, "little")
            payload[3], payload[4] = 4, len(b"@PARAM/param.pck")
            payload[12:12 + 16] = b"@PARAM/param.pck"
            conn.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
            nak = conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=2)
            assert nak is not None
            body = bytes(nak.payload)
            assert int.from_bytes(body[0:2], "little") == 8
            assert (body[3], body[5], body[12]) == (129, 4, 10)
            conn.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 10, 1)
            assert conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
            assert conn.recv_match(type="ATTITUDE", blocking=True, timeout=2) is not None
    finally:
        conn.close()


def test_pymavlink_client_commands_and_streams(mavutil_v2: ModuleType) -> None:
    """pymavlink mavutil (MAVLink 2): heartbeat is PX4 fixed wing from 1/1; SET_MESSAGE_INTERVAL
    (511) for ACTUATOR_OUTPUT_STATUS is ACKed ACCEPTED and the stream starts at ~10 Hz;
    REQUEST_MESSAGE (512) of AUTOPILOT_VERSION is ACKed and answered; an unknown command is
    ACKed UNSUPPORTED; ATTITUDE and GLOBAL_POSITION_INT arrive within 5 s."""
    mavutil = mavutil_v2  # MAVLink 2 `common` dialect (tests/sitl/conftest.py)
    port = _free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                      source_component=190)  # fmt: skip
    mav = mavutil.mavlink
    try:
        with _sitl(port):
            hb = conn.wait_heartbeat(timeout=15)
            assert hb is not None and hb.type == mav.MAV_TYPE_FIXED_WING
            assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
            assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
            assert conn.recv_match(type="ATTITUDE", blocking=True, timeout=5) is not None
            assert conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)

            def command(cmd: int, *params: float):  # type: ignore[no-untyped-def]
                p = [*params] + [0.0] * (7 - len(params))
                conn.mav.command_long_send(1, 1, cmd, 0, *p)
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline:
                    ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                    if ack is not None and ack.command == cmd:
                        return ack
                return None

            aos = mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
            ack = command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, aos, 100000)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
            t0, n = time.monotonic(), 0
            while time.monotonic() - t0 < 2.0:
                if conn.recv_match(type="ACTUATOR_OUTPUT_STATUS", blocking=True, timeout=0.2):
                    n += 1
            assert 14 <= n <= 26  # 10 Hz for 2 s
            ack = command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
            ver = conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=2)
            assert ver is not None and ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            ack = command(mav.MAV_CMD_DO_SET_SERVO, 1, 1500)
            assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED
    finally:
        conn.close()


def _cut_tlog(src: Path, dst: Path, from_boot_ms: int) -> None:
    """The frames of ``src`` from the first one stamped at or after ``from_boot_ms``."""
    import os
    import struct

    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(src), dialect="common")
    keep = False
    with dst.open("wb") as out:
        while (msg := m.recv_msg()) is not None:
            if msg.get_type() == "BAD_DATA":
                continue
            tb = getattr(msg, "time_boot_ms", None)
            keep = keep or (tb is not None and tb >= from_boot_ms)
            if keep:
                out.write(struct.pack(">Q", int(msg._timestamp * 1e6)) + msg.get_msgbuf())


def test_via_mavsdk_rows_equal_a_replay_of_the_same_samples(tmp_path: Path) -> None:
    """Issue #17 item 12 (attack: `run --via mavsdk` differed from a replay of the same flight
    by up to 0.61 m/s over the first 10 s, 22 validity mismatches). sitl flies 20 s into
    `python -m onboard run --via mavsdk` over loopback and writes its tlog; the tlog replayed
    from the first sample the live run got (its summary's first_sample_boot_s) gives the same
    rows: same validity on every step, wind within 1e-9 m/s (the two paths feed one Decoder and
    one Estimator; the expected difference is 0). The whole-flight replay differs only by the
    start-up transient of a late join (onboard/sources/mavsdk_source.py's docstring)."""
    import json

    pytest.importorskip("mavsdk")
    port = _free_udp_port()
    live, summ, tlog = tmp_path / "live.jsonl", tmp_path / "live.json", tmp_path / "f.tlog"
    run = subprocess.Popen(
        [sys.executable, "-m", "onboard", "run", "--connect", f"udpin:127.0.0.1:{port}", "--via", "mavsdk",
         "--duration", "20", "--jsonl", str(live), "--summary-json", str(summ), "--out", "/dev/null"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(2.0)  # MAVSDK up and listening (a late join is also fine: the replay is cut)
        subprocess.run([sys.executable, "-m", "sitl", "fly", "--realtime", "--udp", f"127.0.0.1:{port}",
                        "--duration", "20", "--turbulence", "light", "--tlog", str(tlog)],
                       cwd=REPO, check=True, capture_output=True, timeout=90)  # fmt: skip
        _, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait(timeout=10)
    assert run.returncode == 0, err
    origin = json.loads(summ.read_text())["estimator"]["first_sample_boot_s"]
    cut, rep, rsum = tmp_path / "cut.tlog", tmp_path / "rep.jsonl", tmp_path / "rep.json"
    _cut_tlog(tlog, cut, round(origin * 1000))
    r = subprocess.run([sys.executable, "-m", "onboard", "replay", str(cut), "--jsonl", str(rep),
                        "--summary-json", str(rsum), "--out", "/dev/null"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(rsum.read_text())["estimator"]["first_sample_boot_s"] == pytest.approx(origin)
    lrows = [json.loads(x) for x in live.read_text().splitlines()]
    rrows = {round(d["time_s"] * 1000): d for d in map(json.loads, rep.read_text().splitlines())}
    assert len(lrows) > 500
    matched = 0
    for a in lrows:
        b = rrows.get(round(a["time_s"] * 1000))
        if b is None:  # (the live run's last steps, after sitl stopped, are not in the tlog)
            continue
        matched += 1
        assert a["valid"] == b["valid"], (a, b)
        if a["valid"]:
            assert math.dist([a["wind_n"], a["wind_e"], a["wind_d"]],
                             [b["wind_n"], b["wind_e"], b["wind_d"]]) < 1e-9
    assert matched > 0.9 * len(lrows)
