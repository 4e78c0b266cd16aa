"""Real MAVLink clients against a running sitl on loopback: mavsdk 4.1 and pymavlink mavutil.

sitl runs as `python -m sitl fly --realtime --udp 127.0.0.1:<port>` in a subprocess; the
client listens on that free port (udpin), as a companion does with PX4's onboard link.
"""

from __future__ import annotations

import asyncio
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
