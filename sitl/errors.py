"""Errors raised by sitl; the CLI prints one line and exits 2."""

from __future__ import annotations


class SitlError(Exception):
    """Base class for errors the user can act on."""


class ScenarioError(SitlError):
    """Unknown scenario or bad scenario arguments."""


class ParameterDrawError(SitlError):
    """No trimmable parameter draw found within the allowed number of redraws."""


class OutputError(SitlError):
    """An output (tlog, truth CSV, UDP socket) cannot be opened or written."""
