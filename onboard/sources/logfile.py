"""Open a flight log file as the reader of its kind: a ULog (``.ulg``, pyulog) or a tlog.

The one place that tells the two apart (by the ULog magic, or a ``.ulg`` name without a MAVLink
start marker) and turns a missing, unreadable or directory path into a one-line LogError; used
by the runtime's replay (onboard.cli) and by identification (offline_synth.identify).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from onboard.errors import LogError, require_optional

if TYPE_CHECKING:
    from onboard.sources.tlog import TlogReader
    from onboard.sources.ulog import UlogReader

ULOG_MAGIC = b"ULog\x01\x12\x35"


def open_log_file(
    path: str | os.PathLike[str],
    target: tuple[int | None, int | None] | None = (None, None),
    signing_key: bytes | None = None,
) -> tuple[TlogReader | UlogReader, str]:
    """(iterable of Received, "ulog" | "tlog"); ``target`` and ``signing_key`` as TlogReader's.
    LogError (exit 4) when the file cannot be read; MissingDependencyError (exit 7) for a ULog
    without pyulog."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            head = f.read(len(ULOG_MAGIC))
    except FileNotFoundError:
        raise LogError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise LogError(f"{p}: is a directory, not a log") from None
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if head == ULOG_MAGIC or (p.suffix.lower() == ".ulg" and not head.startswith((b"\xfd", b"\xfe"))):
        require_optional("pyulog", "ulog", "reading .ulg files")  # exit 7 when missing
        from onboard.sources.ulog import read_ulog

        return read_ulog(p), "ulog"
    from onboard.sources.tlog import TlogReader

    return TlogReader(p, target=target, signing_key=signing_key), "tlog"
