"""Errors raised by the onboard runtime. Each carries a one-line message for the CLI.

Exit statuses used by `python -m onboard` (documented in the README):
  2  bad command line or config
  3  gain file unreadable (truncated, bad checksum, unknown schema, wrong airframe/rate)
  4  input log unreadable (empty, truncated, not a log, no usable flight)
  5  connection could not be opened
  6  an output could not be written (onboard.pipeline.OutputError)
  7  an optional dependency is not installed (MissingDependencyError: pyulog, mavsdk,
     rerun-sdk); the one-line message gives the pip command
"""

from __future__ import annotations

import importlib


class OnboardError(Exception):
    """Base class for errors the user can act on."""

    exit_status = 1


class ConfigError(OnboardError):
    exit_status = 2


class GainFileError(OnboardError):
    exit_status = 3


class LogError(OnboardError):
    exit_status = 4


class ConnectionError_(OnboardError):
    exit_status = 5


class MissingDependencyError(OnboardError):
    """An optional dependency the command needs is not installed (one status for all)."""

    exit_status = 7


def missing_dependency(package: str, extra: str, needed_for: str) -> MissingDependencyError:
    """The one-line error for a missing optional ``package`` (the ``windgpc[extra]`` install)."""
    return MissingDependencyError(f"{needed_for} needs {package}: pip install 'windgpc[{extra}]'")


def require_optional(module: str, extra: str, needed_for: str) -> None:
    """Import ``module`` (an optional dependency) or raise MissingDependencyError (exit 7)."""
    try:
        importlib.import_module(module)
    except ImportError:
        raise missing_dependency(module, extra, needed_for) from None
