"""Replay of PX4 ULog files (``.ulg``) through pyulog, imported only when a ULog is read.

Topics mapped (PX4 v1.9 - v1.16; field names checked on the real logs in
``../shared/data/real``):

======================================  ===================================================
``vehicle_attitude`` q[0..3]            :class:`AttitudeQuaternion` (with ``quat_reset_counter``)
                                        and :class:`Attitude` (ZYX Euler from q); v1.9's
                                        rollspeed/pitchspeed/yawspeed fill the rates, later
                                        versions have none (``None``)
body rates, first present of            :class:`BodyRates` (``source`` = topic)
``vehicle_angular_velocity`` xyz[0..2],
``vehicle_attitude`` rollspeed.. (v1.9),
``sensor_combined`` gyro_rad[0..2]
``vehicle_local_position``              :class:`PositionNed` (x, y, z, vx, vy, vz), instance 0
``actuator_outputs`` output[0..n-1]     :class:`ActuatorOutputs` PWM µs, ``port`` = instance,
                                        n = ``noutputs``
``actuator_servos`` / ``actuator_motors``  :class:`ActuatorOutputs` normalized (v1.14+)
 control[]
``actuator_controls_0`` control[0..7]   :class:`ActuatorOutputs` normalized (≤ v1.13:
                                        roll, pitch, yaw, throttle, ...)
wind, first present of ``wind``,        :class:`AutopilotWind` (variances in m²/s²),
``wind_estimate``, ``estimator_wind``   lowest instance
``vehicle_status``                      :class:`VehicleStatus`
======================================  ===================================================

Times are the topics' ``timestamp`` (µs since boot; the same field PX4 copies into its
MAVLink messages). Records of all topics are merged in time order; within a topic the
samples are sorted (stable) first, because corrupt or appended logs carry out-of-order
chunks; each backwards step is counted.

pyulog accepts truncated and corrupt files without complaint, so this module checks:
pyulog's own ``file_corruption`` flag, a short final read (a file cut inside a message),
logging dropouts, samples with a zero timestamp, non-finite or absurd values, and it
captures pyulog's printed warnings. A file with no attitude, rate, position or actuator
record raises :class:`~onboard.errors.LogError`.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.errors import LogError
from onboard.mavlink.limits import (
    MAX_POS_M,
    MAX_RATE_RADPS,
    MAX_SPEED_MPS,
    MAX_WIND_MPS,
    QUAT_NORM_TOL,
)
from onboard.records import (
    ActuatorOutputs,
    Attitude,
    AttitudeQuaternion,
    AutopilotWind,
    BodyRates,
    PositionNed,
    Received,
    Record,
    VehicleStatus,
    VfrHud,
    euler_from_quaternion_wxyz,
)

if TYPE_CHECKING:
    from pyulog import ULog  # (imported where a ULog is read: only a ULog replay needs pyulog)

RATE_TOPICS = ("vehicle_angular_velocity", "vehicle_attitude", "sensor_combined")
WIND_TOPICS = ("wind", "wind_estimate", "estimator_wind")
AIRSPEED_TOPICS = ("airspeed_validated", "airspeed")  # PX4 >= v1.12, older: true_airspeed_m_s
ACTUATOR_TOPICS = ("actuator_outputs", "actuator_servos", "actuator_motors", "actuator_controls_0")
TOPICS = (
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "sensor_combined",
    "vehicle_local_position",
    *ACTUATOR_TOPICS,
    *WIND_TOPICS,
    "vehicle_status",
    *AIRSPEED_TOPICS,
)
_CORE = (Attitude, BodyRates, PositionNed, ActuatorOutputs)
_ARMING_STATE_ARMED = 2
_VEHICLE_TYPE_FIXED_WING = 2

ULOG_COUNTER_KEYS: tuple[str, ...] = (
    "records",
    "file_corrupt",
    "truncated",
    "dropouts",
    "dropout_ms",
    "pyulog_warnings",
    "out_of_order",
    "duplicate_time",
    "zero_time",
    "nan_field",
)

Columns = dict[str, np.ndarray]


class _ReadTracker(io.RawIOBase):
    """A read-only file that remembers whether its last read came back short but not
    empty: pyulog stops silently at a message cut by the end of the file."""

    def __init__(self, raw: io.BufferedReader) -> None:
        super().__init__()
        self._raw = raw
        self.last_short = False

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def read(self, size: int | None = -1) -> bytes:
        data = self._raw.read(size)
        self.last_short = size is not None and size > 0 and 0 < len(data) < size
        return data

    def readinto(self, buffer: Any) -> int:  # (typeshed's Buffer, which has no item assignment)
        data = self.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()


class UlogReader:
    """Iterable over the records of one ULog, in time order. ``counters`` (keys
    :data:`ULOG_COUNTER_KEYS`), ``topics_used`` (record kind -> topic names) and
    ``info`` (a few header strings: ``sys_name``, ``ver_sw``, ``ver_hw``) are filled
    when the file is opened."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.counters: dict[str, int] = dict.fromkeys(ULOG_COUNTER_KEYS, 0)
        self.topics_used: dict[str, list[str]] = {}
        ulog = _load(self.path, self.counters)
        self.info = {
            k: str(ulog.msg_info_dict[k]) for k in ("sys_name", "ver_sw", "ver_hw") if k in ulog.msg_info_dict
        }
        self._streams = self._build(ulog)
        if not any(isinstance(s[0][2].record, _CORE) for s in self._streams if s):
            raise LogError(f"{self.path}: no usable attitude, rate, position or actuator data in this ULog")

    def __iter__(self) -> Iterator[Received]:
        for _, _, rec in heapq.merge(*self._streams, key=lambda e: (e[0], e[1])):
            yield rec

    def _build(self, ulog: ULog) -> list[list[tuple[int, int, Received]]]:
        topics = _topics(ulog)
        plan: list[tuple[str, int, Callable[[Columns, int], list[Record]]]] = []

        def use(kind: str, name: str, make: Callable[[Columns, int], list[Record]]) -> None:
            for inst in sorted(topics.get(name, {})):
                plan.append((name, inst, make))
                self.topics_used.setdefault(kind, [])
                if name not in self.topics_used[kind]:
                    self.topics_used[kind].append(name)

        if "vehicle_attitude" in topics:
            use("attitude", "vehicle_attitude", self._attitude)
        rate = next((t for t in RATE_TOPICS if t in topics and _has_rates(topics, t)), None)
        if rate is not None:
            use("body_rates", rate, self._rates_maker(rate))
        if "vehicle_local_position" in topics:
            inst = min(topics["vehicle_local_position"])
            topics["vehicle_local_position"] = {inst: topics["vehicle_local_position"][inst]}
            use("position", "vehicle_local_position", self._position)
        for name in ACTUATOR_TOPICS:
            if name in topics:
                use("actuators", name, self._actuator_maker(name))
        wind = next((t for t in WIND_TOPICS if t in topics), None)
        if wind is not None:
            inst = min(topics[wind])
            topics[wind] = {inst: topics[wind][inst]}
            use("wind", wind, self._wind_maker(wind))
        if "vehicle_status" in topics:
            use("status", "vehicle_status", self._status)
        aspd = next(
            (a for a in AIRSPEED_TOPICS
             if a in topics and "true_airspeed_m_s" in next(iter(topics[a].values()))),
            None,
        )
        if aspd is not None:
            inst = min(topics[aspd])
            topics[aspd] = {inst: topics[aspd][inst]}
            use("airspeed", aspd, self._airspeed)

        streams: list[list[tuple[int, int, Received]]] = []
        order = 0
        for name, inst, make in plan:
            cols = topics[name][inst]
            cols = self._clean_times(cols)
            records = make(cols, inst)
            stream = []
            for rec in records:
                stream.append((_time_of(rec), order, Received(rec, 0, 0, None, None)))
                order += 1
            streams.append(stream)
            self.counters["records"] += len(stream)
        return streams

    # -- columns -> records -------------------------------------------------------------

    def _clean_times(self, cols: Columns) -> Columns:
        t = cols["timestamp"].astype(np.int64)
        dt = np.diff(t)
        self.counters["out_of_order"] += int(np.count_nonzero(dt < 0))
        self.counters["duplicate_time"] += int(np.count_nonzero(dt == 0))
        keep = t > 0
        self.counters["zero_time"] += int(np.count_nonzero(~keep))
        order = np.argsort(t[keep], kind="stable")
        return {k: np.asarray(v)[keep][order] for k, v in cols.items()}

    def _finite_mask(self, *arrays: np.ndarray, limit: float) -> np.ndarray:
        mask = np.ones(len(arrays[0]), dtype=bool)
        for a in arrays:
            af = a.astype(np.float64)
            mask &= np.isfinite(af) & (np.abs(af) <= limit)
        return mask

    def _reject(self, mask: np.ndarray) -> None:
        self.counters["nan_field"] += int(np.count_nonzero(~mask))

    def _attitude(self, cols: Columns, inst: int) -> list[Record]:
        q = [cols[f"q[{i}]"].astype(np.float64) for i in range(4)]
        norm = np.sqrt(sum(c * c for c in q))
        mask = self._finite_mask(*q, limit=1.0 + QUAT_NORM_TOL)
        with np.errstate(invalid="ignore"):
            mask &= np.abs(norm - 1.0) <= QUAT_NORM_TOL
        has_rates = "rollspeed" in cols
        rates = [cols[k] for k in ("rollspeed", "pitchspeed", "yawspeed")] if has_rates else []
        if has_rates:
            mask &= self._finite_mask(*rates, limit=MAX_RATE_RADPS)
        self._reject(mask)
        t = cols["timestamp"][mask].tolist()
        qs = [c[mask].tolist() for c in q]
        rs: list[list[float | None]] = (
            [r[mask].astype(np.float64).tolist() for r in rates] if has_rates else [[None] * len(t)] * 3
        )
        reset = cols["quat_reset_counter"][mask].tolist() if "quat_reset_counter" in cols else None
        out: list[Record] = []
        for k, tk in enumerate(t):
            w, x, y, z = qs[0][k], qs[1][k], qs[2][k], qs[3][k]
            roll, pitch, yaw = euler_from_quaternion_wxyz(w, x, y, z)
            p, qq, r = rs[0][k], rs[1][k], rs[2][k]
            out.append(Attitude(int(tk), roll, pitch, yaw, p, qq, r))
            out.append(
                AttitudeQuaternion(int(tk), (w, x, y, z), p, qq, r, None if reset is None else int(reset[k]))
            )
        return out

    def _rates_maker(self, topic: str) -> Callable[[Columns, int], list[Record]]:
        fields = {
            "vehicle_angular_velocity": ("xyz[0]", "xyz[1]", "xyz[2]"),
            "vehicle_attitude": ("rollspeed", "pitchspeed", "yawspeed"),
            "sensor_combined": ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"),
        }[topic]

        acc_fields = tuple(f"accelerometer_m_s2[{i}]" for i in range(3)) if topic == "sensor_combined" else ()

        def make(cols: Columns, inst: int) -> list[Record]:
            arrays = [cols[f].astype(np.float64) for f in fields]
            mask = self._finite_mask(*arrays, limit=MAX_RATE_RADPS)
            self._reject(mask)
            t = cols["timestamp"][mask].tolist()
            p, q, r = (a[mask].tolist() for a in arrays)
            if acc_fields and all(f in cols for f in acc_fields):  # sensor_combined: the specific force too
                a3 = np.stack([cols[f].astype(np.float64)[mask] for f in acc_fields], axis=1)
                acc = [tuple(row) if np.all(np.isfinite(row)) else None for row in a3.tolist()]
                return [BodyRates(int(tk), pk, qk, rk, topic, ak)  # type: ignore[arg-type]
                        for tk, pk, qk, rk, ak in zip(t, p, q, r, acc)]  # fmt: skip
            return [BodyRates(int(tk), pk, qk, rk, topic) for tk, pk, qk, rk in zip(t, p, q, r)]

        return make

    def _position(self, cols: Columns, inst: int) -> list[Record]:
        pos = [cols[k].astype(np.float64) for k in ("x", "y", "z")]
        vel = [cols[k].astype(np.float64) for k in ("vx", "vy", "vz")]
        mask = self._finite_mask(*pos, limit=MAX_POS_M) & self._finite_mask(*vel, limit=MAX_SPEED_MPS)
        self._reject(mask)
        t = cols["timestamp"][mask].tolist()
        cs = [a[mask].tolist() for a in (*pos, *vel)]
        return [PositionNed(int(tk), *(c[k] for c in cs)) for k, tk in enumerate(t)]

    def _actuator_maker(self, topic: str) -> Callable[[Columns, int], list[Record]]:
        prefix = "output" if topic == "actuator_outputs" else "control"
        normalized = topic != "actuator_outputs"

        def make(cols: Columns, inst: int) -> list[Record]:
            names = sorted(
                (k for k in cols if k.startswith(prefix + "[")),
                key=lambda k: int(k[len(prefix) + 1 : -1]),
            )
            if not names:
                return []
            mat = np.column_stack([cols[k].astype(np.float64) for k in names])
            if "noutputs" in cols:
                n_out = np.clip(cols["noutputs"].astype(np.int64), 0, len(names)).tolist()
            else:
                n_out = [len(names)] * len(mat)
            # NaN is PX4's "unused/disarmed" on normalized topics and is kept; inf or
            # absurd values are not.
            with np.errstate(invalid="ignore"):
                bad = np.isinf(mat) | (np.abs(mat) > (1e5 if not normalized else 10.0))
            mask: np.ndarray = np.asarray(~bad.any(axis=1), dtype=bool)
            self._reject(mask)
            t = cols["timestamp"].tolist()
            rows: list[list[float]] = mat.tolist()
            keep: list[bool] = mask.tolist()
            return [
                ActuatorOutputs(int(t[k]), tuple(rows[k][: n_out[k]]), normalized, inst, topic)
                for k in range(len(t))
                if keep[k]
            ]

        return make

    def _wind_maker(self, topic: str) -> Callable[[Columns, int], list[Record]]:
        def make(cols: Columns, inst: int) -> list[Record]:
            wn = cols["windspeed_north"].astype(np.float64)
            we = cols["windspeed_east"].astype(np.float64)
            vn = cols["variance_north"].astype(np.float64)
            ve = cols["variance_east"].astype(np.float64)
            mask = self._finite_mask(wn, we, limit=MAX_WIND_MPS)
            mask &= self._finite_mask(vn, ve, limit=MAX_WIND_MPS**2)
            self._reject(mask)
            t = cols["timestamp"][mask].tolist()
            cs = [a[mask].tolist() for a in (wn, we, vn, ve)]
            return [
                AutopilotWind(int(tk), cs[0][k], cs[1][k], None, cs[2][k], cs[3][k], topic)
                for k, tk in enumerate(t)
            ]

        return make

    def _airspeed(self, cols: Columns, inst: int) -> list[Record]:
        """True airspeed as a VfrHud (its other fields NaN). VFR_HUD has no time field, so the
        record is timed by its place in the merge; the estimator ages it by the attitude."""
        v = cols["true_airspeed_m_s"].astype(np.float64)
        mask = self._finite_mask(v, v, limit=MAX_WIND_MPS * 10)
        self._reject(mask)
        t = cols["timestamp"][mask].tolist()
        nan = float("nan")
        return [VfrHud(float(x), nan, nan, nan, nan, nan, int(tk)) for x, tk in zip(v[mask].tolist(), t)]

    def _status(self, cols: Columns, inst: int) -> list[Record]:
        n = len(cols["timestamp"])
        t = cols["timestamp"].tolist()
        armed = (
            (cols["arming_state"] == _ARMING_STATE_ARMED).tolist() if "arming_state" in cols else [False] * n
        )
        mav_type: list[int | None] = cols["system_type"].tolist() if "system_type" in cols else [None] * n
        if "vehicle_type" in cols:
            fw: list[bool | None] = (cols["vehicle_type"] == _VEHICLE_TYPE_FIXED_WING).tolist()
        elif "is_rotary_wing" in cols:
            fw = (cols["is_rotary_wing"] == 0).tolist()
        else:
            fw = [None] * n
        trans: list[bool | None] = (
            (cols["in_transition_mode"] != 0).tolist() if "in_transition_mode" in cols else [None] * n
        )
        return [
            VehicleStatus(
                int(t[k]),
                _opt_int(mav_type[k]),
                bool(armed[k]),
                fw[k],
                trans[k],
            )
            for k in range(n)
        ]


def read_ulog(path: str | os.PathLike[str]) -> UlogReader:
    """Open a PX4 ULog for replay (the whole file is parsed here). Raises
    :class:`~onboard.errors.LogError` (one line) for a missing, empty, unreadable or
    corrupt-beyond-use file, or one without any usable record."""
    return UlogReader(path)


def _load(path: Path, counters: dict[str, int]) -> ULog:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a ULog")
    if size == 0:
        raise LogError(f"{path}: empty file")
    try:
        from pyulog import ULog  # lazy: only a ULog replay needs pyulog
    except ImportError:
        raise LogError("reading .ulg files needs pyulog (pip install 'windgpc[ulog]')") from None
    printed = io.StringIO()
    try:
        with path.open("rb") as raw, contextlib.redirect_stdout(printed):
            tracker = _ReadTracker(raw)
            ulog = ULog(tracker, list(TOPICS), True)
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    except Exception as exc:  # pyulog raises ULogException, struct.error, ... on bad input
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise LogError(f"{path}: not a readable ULog ({msg})") from None
    counters["truncated"] = int(tracker.last_short)
    counters["file_corrupt"] = int(bool(getattr(ulog, "file_corruption", False)))
    counters["pyulog_warnings"] = sum(1 for line in printed.getvalue().splitlines() if line.strip())
    dropouts = list(getattr(ulog, "dropouts", []))
    counters["dropouts"] = len(dropouts)
    counters["dropout_ms"] = int(sum(int(d.duration) for d in dropouts))
    return ulog


def _topics(ulog: ULog) -> dict[str, dict[int, Columns]]:
    out: dict[str, dict[int, Columns]] = {}
    for d in ulog.data_list:
        if d.name in TOPICS and "timestamp" in d.data and len(d.data["timestamp"]):
            out.setdefault(d.name, {})[int(d.multi_id)] = dict(d.data)
    return out


def _has_rates(topics: dict[str, dict[int, Columns]], topic: str) -> bool:
    first = topics[topic][min(topics[topic])]
    need = {
        "vehicle_angular_velocity": "xyz[0]",
        "vehicle_attitude": "rollspeed",
        "sensor_combined": "gyro_rad[0]",
    }[topic]
    return need in first


def _opt_int(v: int | None) -> int | None:
    return None if v is None else int(v)


def _time_of(rec: Record) -> int:
    t = getattr(rec, "time_boot_us", None)
    return int(t) if t is not None else 0
