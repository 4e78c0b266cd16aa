"""The name each record is counted under: the MAVLink message (or ULog topic) it came from,
and the time a rate meter notes it at. Live links and replays meter rates by these names, so
the summary of a replay reads like that of a live run.
"""

from __future__ import annotations

from onboard.records import (
    Attitude,
    AttitudeQuaternion,
    AutopilotWind,
    CommandAck,
    GlobalPosition,
    Heartbeat,
    PositionNed,
    Received,
    Record,
    SystemTime,
    VehicleStatus,
    VfrHud,
)

# MAVLink message name of each record type (ULog records use the same names, so the
# summary of a replay reads like that of a live run); records with a ``source`` field
# (BodyRates, ActuatorOutputs, AutopilotWind) are named by it.
_MESSAGE_NAME: dict[type, str] = {
    Attitude: "ATTITUDE",
    AttitudeQuaternion: "ATTITUDE_QUATERNION",
    PositionNed: "LOCAL_POSITION_NED",
    GlobalPosition: "GLOBAL_POSITION_INT",
    Heartbeat: "HEARTBEAT",
    VfrHud: "VFR_HUD",
    CommandAck: "COMMAND_ACK",
    SystemTime: "SYSTEM_TIME",
    VehicleStatus: "vehicle_status",
}


def record_kind(rec: Record) -> str:
    """The message (or ULog topic) a record came from, e.g. ``ATTITUDE``, ``SERVO_OUTPUT_RAW``."""
    if not isinstance(rec, AutopilotWind):
        src = getattr(rec, "source", None)
        if isinstance(src, str) and src:
            return src
    elif rec.source:
        return rec.source
    return _MESSAGE_NAME.get(type(rec), type(rec).__name__)


def record_time_s(item: Received) -> float | None:
    """Receive time if known (tlog, live), else the autopilot time (ULog)."""
    if item.recv_time_s is not None:
        return item.recv_time_s
    t = getattr(item.record, "time_boot_us", None)
    return t * 1e-6 if isinstance(t, int) else None
