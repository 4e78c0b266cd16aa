"""32-byte secret keys from the forms a user has them in: the MAVLink 2 signing keys (WIND_COV
output, ``--require-signing`` input) and the gain-file HMAC key (``--gain-key``, ``synth
--sign-key``) share one reader.

A key is 64 hex digits given directly, or the path of a file holding the 32 raw bytes or 64 hex
digits (surrounding whitespace ignored). Anything else is a ConfigError with one line (exit 2).
MAVProxy and QGroundControl derive a MAVLink key from a passphrase as sha256(passphrase): pass
that digest's hex. Prefer a file: a command line shows in ``ps``.
"""

from __future__ import annotations

import re
from pathlib import Path

from onboard.errors import ConfigError

KEY_BYTES = 32
_HEX64 = re.compile(r"^[0-9a-fA-F]{64}$")


def load_key(spec: str, what: str) -> bytes:
    """The 32-byte key that ``spec`` gives; ``what`` names it in the error ("signing key")."""
    text = spec.strip()
    if _HEX64.match(text):
        return bytes.fromhex(text)
    p = Path(text).expanduser()
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{what} {text!r}: neither 64 hex digits nor an existing file") from None
    except OSError as exc:
        raise ConfigError(f"{what} file {p}: cannot read: {exc.strerror or exc}") from None
    if len(data) == KEY_BYTES:
        return data
    stripped = data.strip().decode("ascii", errors="replace")
    if _HEX64.match(stripped):
        return bytes.fromhex(stripped)
    raise ConfigError(f"{what} file {p}: expected {KEY_BYTES} raw bytes or 64 hex digits, "
                      f"got {len(data)} bytes")
