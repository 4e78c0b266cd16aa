"""The sink side of the estimator's output: the Sink protocol, FanOut, and the plumbing the
text sinks (CSV, JSON lines) share. The rows themselves (EstimateRow and its invariants) are
the core's: :mod:`onboard.rows`.
"""

from __future__ import annotations

import errno
import os
import stat
import sys
from collections.abc import Iterable, Sequence
from typing import Protocol, TextIO, runtime_checkable

from onboard.errors import ConfigError, OnboardError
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

class OutputWriteError(OnboardError):
    """An output could not be opened for writing or its first line not written (disk full,
    /dev/full): exit status 6, the message names the path."""

    exit_status = 6


_DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG})


class LineOutput:
    """Where a text sink's lines go, written whole (issue #17 item 6).

    A path is opened unbuffered (``O_WRONLY|O_CREAT|O_TRUNC``) and each call of :meth:`write`
    (a line, or a burst of lines) is one encoded buffer written to the end (short writes
    continued). When a write fails (disk full, EIO), a seekable file is truncated back to the
    end of the last whole write, so the file never ends in a partial line, and the OSError
    is raised again with the path. A stream (stdout, an open text file) is written with one
    ``write`` and flushed; it cannot be cut back.
    """

    def __init__(self, dest: str | os.PathLike[str] | TextIO | None, *, fsync: bool = False) -> None:
        self.fsync = fsync
        self.fd: int | None = None
        self.stream: TextIO | None = None
        self.offset = 0  # bytes of whole writes (a file's)
        self.seekable = False
        if dest is None or (isinstance(dest, str) and dest == "-"):
            self.stream, self.name = sys.stdout, "-"
        elif not isinstance(dest, str | os.PathLike):
            self.stream, self.name = dest, str(getattr(dest, "name", "stream"))
        else:
            self.name = os.fspath(dest)
            try:
                self.fd = os.open(self.name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC
                                  | getattr(os, "O_CLOEXEC", 0), 0o644)
            except OSError as exc:  # a bad path is the command line's (2); a full disk is 6
                err = OutputWriteError if exc.errno in _DISK_ERRNOS else ConfigError
                raise err(f"cannot open output {self.name}: {exc.strerror or exc}") from None
            try:
                self.seekable = stat.S_ISREG(os.fstat(self.fd).st_mode)
            except OSError:
                self.seekable = False
        # A line-buffered stream is flushed by the newline already; any other one is flushed
        # after every write.
        st = self.stream
        self._flush_stream = st is not None and (fsync or getattr(st, "line_buffering", False) is not True)

    def write(self, text: str) -> None:
        """Write ``text`` (whole lines) at once; OSError (with the path) when it cannot be."""
        fd = self.fd
        if fd is None:
            st = self.stream
            assert st is not None
            try:
                st.write(text)
                if self._flush_stream:
                    flush_stream(st, self.fsync)
            except OSError as exc:
                raise _with_name(exc, self.name) from None
            return
        data = text.encode("utf-8")
        view = memoryview(data)
        done = 0
        try:
            while done < len(data):
                done += os.write(fd, view[done:])
            if self.fsync:
                os.fsync(fd)
        except OSError as exc:
            if done and self.seekable:
                try:  # cut the partial line off: the file ends at the last whole write
                    os.ftruncate(fd, self.offset)
                    os.lseek(fd, self.offset, os.SEEK_SET)
                except OSError:
                    pass
            raise _with_name(exc, self.name) from None
        self.offset += done

    def close(self) -> None:
        if self.fd is not None:
            fd, self.fd = self.fd, None
            os.close(fd)
        elif self.stream is not None:
            try:
                flush_stream(self.stream, self.fsync)
            except OSError as exc:
                raise _with_name(exc, self.name) from None


def _with_name(exc: OSError, name: str) -> OSError:
    """The OSError ``exc`` with the output's path (``[Errno 28] No space left on device: 'F'``)."""
    return OSError(exc.errno, exc.strerror or str(exc), name)


# -- output paths --------------------------------------------------------------------------

def check_output_paths(outputs: Sequence[tuple[str, str | None]],
                       inputs: Sequence[tuple[str, str | None]]) -> None:
    """Refuse an output that is an input or another output (issue #17 item 6): ConfigError
    (exit 2), one line naming both. ``outputs`` / ``inputs``: (what, path or None) pairs, e.g.
    ("--out", "est.csv"), ("log", "v.tlog"). Paths are compared resolved (symlinks, ``..``)
    and, where both exist, as the same file (st_dev, st_ino: hard links). ``-`` (stdout) may
    be named by one output only; None is not named."""
    seen: list[tuple[str, str, tuple[int, int] | None]] = []
    for what, path in inputs:
        if path is not None and path != "-":
            i_real, i_ident = _identity(path)
            if i_real is not None:
                seen.append((what, i_real, i_ident))
    stdout_by: str | None = None
    for what, path in outputs:
        if path is None:
            continue
        if path == "-":
            if stdout_by is not None:
                raise ConfigError(f"{what} and {stdout_by} both write to stdout ('-'): name one of them only")
            stdout_by = what
            continue
        real, ident = _identity(path)
        if real is None:
            continue
        for other, o_real, o_ident in seen:
            if real == o_real or (ident is not None and ident == o_ident):
                raise ConfigError(f"{what} {path} is the same file as {other} ({o_real}): "
                                  "an output may not overwrite an input or another output")
        seen.append((what, real, ident))


def _identity(path: str) -> tuple[str | None, tuple[int, int] | None]:
    """(resolved path, (st_dev, st_ino) if it exists); (None, None) for a device or pipe."""
    try:
        real = os.path.realpath(path)
    except (OSError, ValueError):
        real = os.path.abspath(path)
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return real, None
    if not stat.S_ISREG(st.st_mode):  # /dev/null, /dev/full, a pipe, a tty: not a file to destroy
        return None, None
    return real, (st.st_dev, st.st_ino)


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
