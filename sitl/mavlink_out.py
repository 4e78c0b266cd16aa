"""PX4-like MAVLink 2 output: the streams PX4 sends a companion in onboard mode, and the
command protocol clients rely on (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, COMMAND_ACK).

Uses the pymavlink `common` dialect module directly (MAVLink 2 framing, no `mavutil`, so the
MAVLINK20 environment variable is not needed) with bytes sinks: the UDP link and the tlog.
Identity: sysid 1, compid 1 (MAV_COMP_ID_AUTOPILOT1), HEARTBEAT MAV_TYPE_FIXED_WING /
MAV_AUTOPILOT_PX4, custom mode AUTO.MISSION, armed.

Default rates (Hz) follow issue #4: HEARTBEAT 1, ATTITUDE 100, ATTITUDE_QUATERNION 50,
HIGHRES_IMU 50, GLOBAL_POSITION_INT 50, LOCAL_POSITION_NED 30, SERVO_OUTPUT_RAW 10, VFR_HUD 10,
SYSTEM_TIME 1, HOME_POSITION 0.5; ACTUATOR_OUTPUT_STATUS only when requested.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mav

from offline_synth.airframe import ActuatorMap
from sitl.errors import OutputError
from sitl.sensors import Estimate, Home

if TYPE_CHECKING:
    from sitl.faults import FaultInjector

SYSID = 1
COMPID = mav.MAV_COMP_ID_AUTOPILOT1

DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 0.0,
}
#: Messages that can only be sent on request (no periodic stream of their own).
ON_REQUEST = (mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)

# PX4 custom mode: main mode AUTO (4), sub mode MISSION (4): (main << 16) | (sub << 24).
PX4_CUSTOM_MODE_AUTO_MISSION = (4 << 16) | (4 << 24)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 release


@dataclass(frozen=True)
class VehicleOutputs:
    """Non-estimator quantities a stream needs: commanded inputs and their PWM."""

    u_cmd: tuple[float, float, float, float]
    pwm_us: tuple[float, ...]


Sink = Callable[[bytes, int], None]  # (frame, time_unix_us)


class MavlinkOut:
    """Schedules and encodes the streams; `handle` answers incoming bytes.

    `tick(time_boot_us, est, outputs)` emits every stream that is due at that time.
    """

    def __init__(
        self,
        home: Home,
        actuators: ActuatorMap,
        epoch_unix_us: int,
        sinks: Sequence[Sink],
        rates_hz: dict[int, float] | None = None,
        faults: FaultInjector | None = None,
    ) -> None:
        self.home = home
        self.actuators = actuators
        self.epoch_unix_us = int(epoch_unix_us)
        self.sinks = list(sinks)
        self._enc = mav.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        self._dec = mav.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        self._dec.robust_parsing = True
        self.default_interval_us = {
            k: (round(1e6 / v) if v > 0 else -1) for k, v in (rates_hz or DEFAULT_RATES_HZ).items()
        }
        self.interval_us = dict(self.default_interval_us)
        self._next_due_us: dict[int, int] = {k: 0 for k in self.interval_us}
        self._pending: list[int] = []  # one-shot requests
        self.sent: dict[int, int] = {}
        self.received: dict[str, int] = {}
        self._now_us = 0
        self._last_est: Estimate | None = None
        self._last_out: VehicleOutputs | None = None
        self._encoder_table = self._encoders()
        self.faults = faults  # sitl.faults: what a faulty link / autopilot does to the output

    def restart(self) -> None:
        """Autopilot reboot (fault injection): sequence numbers from 0, requested message
        intervals forgotten, every stream due at once."""
        self._enc.seq = 0
        self.interval_us = dict(self.default_interval_us)
        self._next_due_us = {k: 0 for k in self.interval_us}

    # ------------------------------------------------------------------ output
    def _emit(self, msg: mav.MAVLink_message) -> None:
        frame = msg.pack(self._enc)
        self._enc.seq = (self._enc.seq + 1) % 256
        t_unix = self.epoch_unix_us + self._now_us
        mid = msg.get_msgId()
        frames = [frame] if self.faults is None else self.faults.on_frame(frame, mid)
        for f in frames:
            for sink in self.sinks:
                sink(f, t_unix)
        self.sent[mid] = self.sent.get(mid, 0) + 1

    def tick(self, time_boot_us: int, est: Estimate, out: VehicleOutputs) -> None:
        if self.faults is not None:
            time_boot_us, est = self.faults.on_tick(self, int(time_boot_us), est)
        self._now_us = int(time_boot_us)
        self._last_est, self._last_out = est, out
        for mid in self._pending:
            self._send(mid, est, out)
        self._pending.clear()
        for mid, interval in self.interval_us.items():
            if interval <= 0:
                continue
            due = self._next_due_us[mid]
            if self._now_us >= due:
                self._send(mid, est, out)
                due += interval
                if due <= self._now_us:  # fell behind (rate faster than the tick): resync
                    due = self._now_us + interval
                self._next_due_us[mid] = due

    def _send(self, mid: int, est: Estimate, out: VehicleOutputs) -> None:
        enc = self._encoder_table.get(mid)
        if enc is not None:
            self._emit(enc(est, out))

    def _encoders(self) -> dict[int, Callable[[Estimate, VehicleOutputs], mav.MAVLink_message]]:
        return {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mav.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mav.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._servo_output_raw,
            mav.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._actuator_output_status,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    # ------------------------------------------------------------------ encoders
    def _ms(self) -> int:
        return (self._now_us // 1000) & 0xFFFFFFFF

    def _heartbeat(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        base = (
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mav.MAV_MODE_FLAG_SAFETY_ARMED
            | mav.MAV_MODE_FLAG_AUTO_ENABLED
            | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
        return self._enc.heartbeat_encode(
            mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_PX4, base,
            PX4_CUSTOM_MODE_AUTO_MISSION, mav.MAV_STATE_ACTIVE,
        )  # fmt: skip

    def _attitude(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        r, p, y = est.euler_rad
        wx, wy, wz = est.rates_body_radps
        return self._enc.attitude_encode(self._ms(), r, p, y, wx, wy, wz)

    def _attitude_quaternion(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        q = est.quaternion_wxyz
        wx, wy, wz = est.rates_body_radps
        return self._enc.attitude_quaternion_encode(
            self._ms(), q[0], q[1], q[2], q[3], wx, wy, wz, [0.0, 0.0, 0.0, 0.0]
        )

    def _highres_imu(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        a, g, m = est.accel_body_mps2, est.gyro_body_radps, est.mag_body_gauss
        return self._enc.highres_imu_encode(
            self._now_us, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
            est.abs_pressure_hpa, est.diff_pressure_hpa, est.pressure_alt_m, 25.0, 0x1FFF, 0,
        )  # fmt: skip

    def _global_position_int(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        vn, ve, vd = est.vel_ned_mps
        hdg = round(math.degrees(est.euler_rad[2]) * 100.0) % 36000
        return self._enc.global_position_int_encode(
            self._ms(),
            round(est.lat_deg * 1e7),
            round(est.lon_deg * 1e7),
            round(est.alt_amsl_m * 1000.0),
            round((est.alt_amsl_m - self.home.alt_amsl_m) * 1000.0),
            _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0),
            hdg,
        )  # fmt: skip

    def _local_position_ned(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        x, y, z = est.pos_ned_m
        vx, vy, vz = est.vel_ned_mps
        return self._enc.local_position_ned_encode(self._ms(), x, y, z, vx, vy, vz)

    def _servo_output_raw(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        pwm = [round(v) for v in out.pwm_us[:16]]
        pwm += [0] * (16 - len(pwm))
        return self._enc.servo_output_raw_encode(self._now_us & 0xFFFFFFFF, 0, *pwm)

    def _vfr_hud(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        hdg = round(math.degrees(est.euler_rad[2])) % 360
        thr = round(100.0 * min(max(out.u_cmd[0], 0.0), 1.0))
        return self._enc.vfr_hud_encode(
            est.airspeed_mps, est.groundspeed_mps, hdg, thr, est.alt_amsl_m, -est.vel_ned_mps[2]
        )

    def _system_time(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        return self._enc.system_time_encode(self.epoch_unix_us + self._now_us, self._ms())

    def _home_position(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        h = self.home
        return self._enc.home_position_encode(
            round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), round(h.alt_amsl_m * 1000.0),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._now_us,
        )  # fmt: skip

    def _actuator_output_status(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        vals = [float(v) for v in out.pwm_us[:32]]
        active = (1 << len(vals)) - 1
        return self._enc.actuator_output_status_encode(self._now_us, active, vals + [0.0] * (32 - len(vals)))

    def _autopilot_version(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        caps = (
            mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        )
        return self._enc.autopilot_version_encode(
            caps,
            PX4_VERSION,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x5349544C,  # "SITL"
        )

    # ------------------------------------------------------------------ input
    def handle(self, data: bytes) -> None:
        """Parse bytes from a client and act on the commands in them."""
        try:
            msgs = self._dec.parse_buffer(data) or []
        except mav.MAVError:
            return
        for msg in msgs:
            name = msg.get_type()
            self.received[name] = self.received.get(name, 0) + 1
            if name == "COMMAND_LONG":
                self._command_long(msg)
            elif name == "TIMESYNC" and msg.tc1 == 0:
                now_ns = (self.epoch_unix_us + self._now_us) * 1000
                self._emit(self._enc.timesync_encode(now_ns, msg.ts1))

    def _command_long(self, msg: mav.MAVLink_command_long_message) -> None:
        if msg.target_system not in (0, SYSID) or msg.target_component not in (0, COMPID):
            return
        cmd = msg.command
        result = mav.MAV_RESULT_ACCEPTED
        send_now: int | None = None
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, interval = int(msg.param1), float(msg.param2)
            if mid not in self.interval_us:
                result = mav.MAV_RESULT_DENIED
            elif self.faults is not None and self.faults.ignores_rate_requests:
                pass  # fault "rates-ignored": acknowledged, no effect
            elif interval == 0:
                self.interval_us[mid] = self.default_interval_us[mid]
            elif interval < 0:
                self.interval_us[mid] = -1
            else:
                self.interval_us[mid] = max(int(interval), 1000)  # at most 1 kHz
            if result == mav.MAV_RESULT_ACCEPTED:
                self._next_due_us[mid] = self._now_us
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            mid = int(msg.param1)
            if mid in self.interval_us or mid in ON_REQUEST:
                send_now = mid
            else:
                result = mav.MAV_RESULT_DENIED
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            send_now = mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        self._emit(self._enc.command_ack_encode(cmd, result, 0, 0, src_sys, src_comp))
        if send_now is not None:
            if self._last_est is not None and self._last_out is not None:
                self._send(send_now, self._last_est, self._last_out)
            else:
                self._pending.append(send_now)


def _i16(v: float) -> int:
    return max(min(round(v), 32767), -32768)


class UdpLink:
    """One UDP socket: sends to `target`, receives replies on the same socket (bound to `bind`)."""

    def __init__(self, target: tuple[str, int], bind: tuple[str, int] = ("127.0.0.1", 0)) -> None:
        self.target = target
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(bind)
        except OSError as exc:
            raise OutputError(f"cannot open UDP socket on {bind[0]}:{bind[1]}: {exc}") from None
        self.sock.setblocking(False)
        self.errors = 0

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def send(self, frame: bytes, time_unix_us: int) -> None:
        try:
            self.sock.sendto(frame, self.target)
        except OSError:  # nobody listening yet (ICMP port unreachable) or buffer full
            self.errors += 1

    def receive(self) -> list[bytes]:
        out: list[bytes] = []
        for _ in range(10000):
            try:
                data, _addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED reported for an earlier send
                self.errors += 1
                continue
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()
