"""Standard telemetry log (.tlog): each MAVLink frame preceded by its 8-byte big-endian
timestamp in microseconds since the Unix epoch (the format MAVProxy and QGroundControl write
and pymavlink's `mavutil.mavlink_connection(path)` reads)."""

from __future__ import annotations

import struct
from pathlib import Path
from types import TracebackType

from sitl.errors import OutputError

_TS = struct.Struct(">Q")


class TlogWriter:
    """Append-only .tlog writer. Use as a context manager or call `close`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._f = open(self.path, "wb")
        except OSError as exc:
            raise OutputError(f"cannot write tlog {self.path}: {exc.strerror or exc}") from None
        self.frames = 0

    def write(self, frame: bytes, time_unix_us: int) -> None:
        self._f.write(_TS.pack(int(time_unix_us)))
        self._f.write(frame)
        self.frames += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
