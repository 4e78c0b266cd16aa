"""Errors raised by the study. Each carries a one-line message fit for a CLI user.

`python -m study` maps every `StudyError` (and every offline_synth `WindGpcSynthError` its
syntheses raise) to one line on stderr and exit status 2.
"""

from __future__ import annotations


class StudyError(Exception):
    """Base class: a problem with the study's inputs the user can act on."""


class StudyConfigError(StudyError):
    """A bad option or combination of options, or an output directory that cannot be written."""


class FlightError(StudyError):
    """A flight log or truth file that cannot be read, or a flight with nothing to study."""


class GainFileError(StudyError):
    """A given gain file that cannot be read or re-derived from its embedded synth_config."""


class SchedulerError(StudyError):
    """Dask distributed is not installed, or its scheduler cannot be reached."""
