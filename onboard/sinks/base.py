"""The sink side of the estimator's output: the Sink protocol, FanOut, and the plumbing the
text sinks (CSV, JSON lines) share. The rows themselves (EstimateRow and its invariants) are
the core's: :mod:`onboard.rows`.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Protocol, TextIO, runtime_checkable

from onboard.errors import ConfigError
from onboard.rows import EstimateRow


@runtime_checkable
class Sink(Protocol):
    """Receives rows; ``close`` flushes and releases the destination (idempotent)."""

    def write(self, row: EstimateRow) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class BatchSink(Sink, Protocol):
    """A sink that also takes a burst of rows in one call (the columnar replay hands its rows
    over in bursts): the same output as ``write`` of each row in turn, less per-row overhead."""

    def write_many(self, rows: Sequence[EstimateRow]) -> None: ...


class FanOut:
    """Writes each row to every sink; closes all of them (also after an error in one)."""

    def __init__(self, sinks: Iterable[Sink]) -> None:
        self.sinks = list(sinks)

    def write(self, row: EstimateRow) -> None:
        for s in self.sinks:
            s.write(row)

    def close(self) -> None:
        first: BaseException | None = None
        for s in self.sinks:
            try:
                s.close()
            except Exception as exc:  # close the others, then re-raise the first
                first = first or exc
        if first is not None:
            raise first

    def __enter__(self) -> FanOut:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- shared plumbing of the text sinks (CSV, JSON lines) ---------------------------------

def open_text_destination(dest: str | os.PathLike[str] | TextIO | None) -> tuple[TextIO, bool]:
    """(stream, owned). ``None`` or ``"-"`` is stdout (not closed by the sink)."""
    if dest is None or (isinstance(dest, str) and dest == "-"):
        return sys.stdout, False
    if not isinstance(dest, str | os.PathLike):  # a stream (it has ``write``)
        return dest, False
    p = Path(dest)
    try:
        # Line-buffered, and the sinks also flush after every row: a kill loses at most
        # the row being written.
        return p.open("w", encoding="utf-8", newline="", buffering=1), True
    except OSError as exc:
        raise ConfigError(f"cannot open output {p}: {exc.strerror or exc}") from exc


def fmt_float(x: float) -> str:
    """Shortest round-trip text of a float (``repr``): ``nan``, ``inf``, ``0.1``, ``1e-05``."""
    return repr(float(x))


def flush_stream(stream: TextIO, fsync: bool) -> None:
    stream.flush()
    if fsync:
        try:
            os.fsync(stream.fileno())
        except (OSError, ValueError):
            pass
