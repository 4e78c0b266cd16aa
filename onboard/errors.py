"""Errors raised by the onboard runtime. Each carries a one-line message for the CLI.

Exit statuses used by `python -m onboard` (documented in the README):
  2  bad command line or config
  3  gain file unreadable (truncated, bad checksum, unknown schema, wrong airframe/rate)
  4  input log unreadable (empty, truncated, not a log, no usable flight)
  5  connection could not be opened
"""

from __future__ import annotations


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
