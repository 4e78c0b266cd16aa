"""Errors raised by offline_synth. Each carries a one-line message fit for a CLI user.

The CLI maps every `WindGpcSynthError` to one line on stderr and exit status 2.
"""

from __future__ import annotations


class WindGpcSynthError(Exception):
    """Base class: a problem the user can act on (bad file, bad option, infeasible problem)."""


class AirframeError(WindGpcSynthError):
    """An airframe file that cannot be read or fails validation.

    The message names the file, the key and the reason.
    """

    def __init__(self, path: str, key: str, reason: str) -> None:
        self.path = path
        self.key = key
        self.reason = reason
        super().__init__(f"{path}: {key}: {reason}")


class TrimError(WindGpcSynthError):
    """The trim solver did not reach an equilibrium (e.g. thrust cannot balance drag)."""


class SynthesisError(WindGpcSynthError):
    """An H-infinity synthesis failed: infeasible, solver failure, or an unstable result."""


class ConfigError(WindGpcSynthError):
    """A bad option or combination of options."""


class IdentifyError(WindGpcSynthError):
    """A log that cannot be identified from: unreadable, too short, a stream or the excitation missing.

    The message names the file and what is missing.
    """
