"""PX4-like MAVLink 2 output: the streams PX4 sends a companion in onboard mode, and the
command protocol clients rely on (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, COMMAND_ACK), the
parameter protocol (a small set of real PX4 parameters) and an FTP that refuses every request.

Uses the pymavlink `common` dialect module directly (MAVLink 2 framing, no `mavutil`, so the
MAVLINK20 environment variable is not needed) with bytes sinks: the UDP link and the tlog.
Identity: sysid 1, compid 1 (MAV_COMP_ID_AUTOPILOT1), HEARTBEAT MAV_TYPE_FIXED_WING /
MAV_AUTOPILOT_PX4, custom mode AUTO.MISSION, armed.

Default rates (Hz) are PX4's onboard mode: PX4-Autopilot ``src/modules/mavlink/mavlink_main.cpp``,
``Mavlink::configure_streams_to_default``, ``case MAVLINK_MODE_ONBOARD`` (its
``configure_stream_local`` calls): HEARTBEAT 1, ATTITUDE 100, ATTITUDE_QUATERNION 50,
HIGHRES_IMU 50, GLOBAL_POSITION_INT 50, LOCAL_POSITION_NED 30, SERVO_OUTPUT_RAW(_0) 10,
VFR_HUD 10, SYSTEM_TIME 1, HOME_POSITION 0.5, SYS_STATUS 5, EXTENDED_SYS_STATE 5,
BATTERY_STATUS 0.5; GPS_RAW_INT is ``unlimited_rate`` there (one message per GPS fix), sent
here at 5 Hz, the fix rate of a u-blox receiver at PX4's default GPS_UBX settings;
ACTUATOR_OUTPUT_STATUS only when requested.

What clients see of the vehicle's status (MAVSDK's health, in_air, landed_state, gps_info,
battery): SYS_STATUS with the sensors present, enabled and healthy; EXTENDED_SYS_STATE with
landed_state MAV_LANDED_STATE_IN_AIR and vtol_state MAV_VTOL_STATE_UNDEFINED (what PX4 sends
for a vehicle that is not a VTOL: ``streams/EXTENDED_SYS_STATE.hpp`` sets FW/MC only when
``is_vtol``); GPS_RAW_INT a 3D fix; BATTERY_STATUS a 3S pack draining with the throttle.

Parameters (PARAM_REQUEST_LIST, PARAM_REQUEST_READ by index or name, PARAM_SET): the table
:data:`PARAMS` of real PX4 names; a value is sent in one PARAM_VALUE, INT32 ones encoded
bytewise (the int's 4 bytes in the float field) as PX4 does, and AUTOPILOT_VERSION says so
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE). A PARAM_SET of a known name changes the value
and echoes it; an unknown name gets no answer (PX4's param_find fails, nothing is sent).

FTP (FILE_TRANSFER_PROTOCOL): every request is answered at once with a NAK (opcode 129): error
10 FileNotFound for the requests that name a file or directory (open, list, CRC), 1 Fail for
the others, so a client (MAVSDK, MAVProxy's ``ftp`` / parameter download) gives up at once
instead of waiting for its timeout. AUTOPILOT_VERSION does not claim MAV_PROTOCOL_CAPABILITY_FTP.

REQUEST_DATA_STREAM (deprecated in common.xml): ignored, as PX4 does (its MavlinkReceiver has no
handler for it; clients use SET_MESSAGE_INTERVAL, which is answered).
"""

from __future__ import annotations

import math
import socket
import struct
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
    mav.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 0.0,
}
#: The identify scenario's streams (issue #16): what identification needs, at the rates PX4 gives
#: on request (MAV_CMD_SET_MESSAGE_INTERVAL; the default 10 Hz SERVO_OUTPUT_RAW is too slow for
#: a 3-2-1-1 with 0.3 s pulses): the surface commands and the IMU (specific force and body rates)
#: at the control rate (sitl's 200 Hz step: the streams tick every step, IDENTIFY_TICK_HZ), airspeed
#: (VFR_HUD) and the velocity (LOCAL_POSITION_NED) at 50 Hz. Why every command: the rate loops
#: move the surfaces with the turbulence at up to the control rate, and SERVO_OUTPUT_RAW at half of
#: it (100 Hz) biased the identified servo lag by 6 ms and Clp by -9 % on a light-turbulence flight.
IDENTIFY_TICK_HZ = 200.0
IDENTIFY_RATES_HZ: dict[int, float] = {
    **DEFAULT_RATES_HZ,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 200.0,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU: 200.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 50.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
}
#: Messages that can only be sent on request (no periodic stream of their own).
ON_REQUEST = (mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)

# PX4 custom mode: main mode AUTO (4), sub mode MISSION (4): (main << 16) | (sub << 24).
PX4_CUSTOM_MODE_AUTO_MISSION = (4 << 16) | (4 << 24)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 release

_F32, _I32 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32
#: The parameter set (PX4 names and defaults; SYS_AUTOSTART 1030 is PX4 SITL's plane airframe,
#: MAV_0_MODE 2 the onboard mode). FW_AIRSPD_TRIM is replaced by the flight's trim airspeed.
PARAMS: tuple[tuple[str, int, float], ...] = (
    ("SYS_AUTOSTART", _I32, 1030),
    ("MAV_SYS_ID", _I32, SYSID),
    ("MAV_COMP_ID", _I32, COMPID),
    ("MAV_TYPE", _I32, mav.MAV_TYPE_FIXED_WING),
    ("MAV_0_MODE", _I32, 2),
    ("BAT1_N_CELLS", _I32, 3),
    ("FW_AIRSPD_MIN", _F32, 10.0),
    ("FW_AIRSPD_TRIM", _F32, 15.0),
    ("FW_AIRSPD_MAX", _F32, 20.0),
    ("FW_R_LIM", _F32, 50.0),
    ("FW_P_LIM_MAX", _F32, 30.0),
    ("NAV_LOITER_RAD", _F32, 80.0),
)
#: FTP (MAVLink FTP protocol): NAK opcode, and the error codes sent.
FTP_NAK = 129
FTP_ERR_FAIL = 1
FTP_ERR_FILE_NOT_FOUND = 10
#: Requests that name a path: ListDirectory 3, OpenFileRO 4, CreateFile 6, RemoveFile 8,
#: CreateDirectory 9, RemoveDirectory 10, OpenFileWO 11, TruncateFile 12, Rename 13, CalcFileCRC32 14.
_FTP_PATH_OPCODES = frozenset({3, 4, 6, 8, 9, 10, 11, 12, 13, 14})
#: Battery model of BATTERY_STATUS / SYS_STATUS: 3S, 4.15 V per cell full, 5 Ah.
_CELLS, _CELL_FULL_V, _CAPACITY_AH = 3, 4.15, 5.0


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
        actuators: ActuatorMap | None,  # the airframe's map (None: a JSBSim aircraft, PWM made by its engine)
        epoch_unix_us: int,
        sinks: Sequence[Sink],
        rates_hz: dict[int, float] | None = None,
        faults: FaultInjector | None = None,
        airspeed_trim_mps: float | None = None,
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
        self.params: dict[str, tuple[int, float]] = {n: (t, float(v)) for n, t, v in PARAMS}
        if airspeed_trim_mps is not None:
            self.params["FW_AIRSPD_TRIM"] = (_F32, float(airspeed_trim_mps))
        self._param_names = [n for n, _, _ in PARAMS]
        self._consumed_ah = 0.0
        self._last_batt_us: int | None = None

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
            mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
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
            | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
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

    # -- status streams (what PX4 reports of the vehicle; MAVSDK's health, in_air, gps, battery)
    _SENSORS = (
        mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | mav.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
        | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK
    )  # fmt: skip

    def _battery(self, out: VehicleOutputs) -> tuple[float, float, int]:
        """(pack voltage V, current A, remaining %): 2 A + 18 A at full throttle, coulomb count."""
        thr = min(max(out.u_cmd[0], 0.0), 1.0)
        current = 2.0 + 18.0 * thr
        if self._last_batt_us is not None and self._now_us > self._last_batt_us:
            self._consumed_ah += current * (self._now_us - self._last_batt_us) / 3.6e9
        self._last_batt_us = self._now_us
        frac = max(0.0, 1.0 - self._consumed_ah / _CAPACITY_AH)
        volts = _CELLS * (3.5 + (_CELL_FULL_V - 3.5) * frac) - 0.01 * current
        return volts, current, round(100.0 * frac)

    def _sys_status(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        volts, amps, remaining = self._battery(out)
        s = self._SENSORS
        return self._enc.sys_status_encode(s, s, s, 250, round(volts * 1000.0), round(amps * 100.0),
                                           remaining, 0, 0, 0, 0, 0, 0)

    def _extended_sys_state(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        return self._enc.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, mav.MAV_LANDED_STATE_IN_AIR)

    def _gps_raw_int(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        vn, ve, _vd = est.vel_ned_mps
        cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000
        return self._enc.gps_raw_int_encode(
            self._now_us, mav.GPS_FIX_TYPE_3D_FIX, round(est.lat_deg * 1e7), round(est.lon_deg * 1e7),
            round(est.alt_amsl_m * 1000.0), 80, 120, round(math.hypot(vn, ve) * 100.0), cog, 14,
            round(est.alt_amsl_m * 1000.0), 800, 1200, 150, 0, 0,
        )  # fmt: skip

    def _battery_status(self, est: Estimate, out: VehicleOutputs) -> mav.MAVLink_message:
        volts, amps, remaining = self._battery(out)
        cell_mv = round(volts * 1000.0 / _CELLS)
        return self._enc.battery_status_encode(
            0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500,
            [cell_mv] * _CELLS + [65535] * (10 - _CELLS), round(amps * 100.0),
            round(self._consumed_ah * 1000.0), -1, remaining,
        )  # fmt: skip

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
            elif name in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
                if msg.target_system in (0, SYSID) and msg.target_component in (0, COMPID):
                    self._param(name, msg)
            elif name == "FILE_TRANSFER_PROTOCOL":
                if msg.target_system in (0, SYSID) and msg.target_component in (0, COMPID):
                    self._ftp_nak(msg)
            elif name == "TIMESYNC" and msg.tc1 == 0:
                now_ns = (self.epoch_unix_us + self._now_us) * 1000
                self._emit(self._enc.timesync_encode(now_ns, msg.ts1))

    def _param_value(self, name: str) -> None:
        ptype, value = self.params[name]
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if ptype == _I32 else value
        self._emit(self._enc.param_value_encode(name.encode("ascii"), wire, ptype, len(self._param_names),
                                                self._param_names.index(name)))

    def _param(self, kind: str, msg: mav.MAVLink_message) -> None:
        """PARAM_REQUEST_LIST: every value; PARAM_REQUEST_READ: one, by index (>= 0) or name;
        PARAM_SET: a known name is set (INT32 decoded bytewise) and echoed. Unknown: no answer."""
        if kind == "PARAM_REQUEST_LIST":
            for name in self._param_names:
                self._param_value(name)
            return
        if kind == "PARAM_REQUEST_READ" and 0 <= msg.param_index < len(self._param_names):
            self._param_value(self._param_names[msg.param_index])
            return
        raw = msg.param_id
        pid = (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).split("\x00")[0]
        if pid not in self.params:
            return
        if kind == "PARAM_SET":
            ptype, _old = self.params[pid]
            v = float(msg.param_value)
            if ptype == _I32:
                v = float(struct.unpack("<i", struct.pack("<f", v))[0])
            if not math.isfinite(v):
                return
            self.params[pid] = (ptype, v)
        self._param_value(pid)

    def _ftp_nak(self, msg: mav.MAVLink_file_transfer_protocol_message) -> None:
        """NAK (opcode 129) of one FTP request: seq + 1, same session, req_opcode, one error byte."""
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq = (req[0] | (req[1] << 8)) + 1
        opcode = req[3]
        err = FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_PATH_OPCODES else FTP_ERR_FAIL
        nak = bytearray(251)
        nak[0:2] = (seq & 0xFFFF).to_bytes(2, "little")
        nak[2], nak[3], nak[4], nak[5] = req[2], FTP_NAK, 1, opcode
        nak[12] = err
        self._emit(self._enc.file_transfer_protocol_encode(
            msg.target_network, msg.get_srcSystem(), msg.get_srcComponent(), list(nak)))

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
