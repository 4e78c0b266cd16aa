"""Issue #2: a malformed airframe file gives a one-line error naming the key; the CLI exits 2."""

from __future__ import annotations

import re
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

from offline_synth.airframe import load_airframe
from offline_synth.errors import AirframeError

MTD = resources.files("offline_synth").joinpath("data/mtd.toml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


CASES = [
    # (description, edit of the MTD text, key that must be named, reason fragment)
    (
        "missing key",
        lambda s: s.replace("mass_kg = 3.311\n", ""),
        "mass_properties.mass_kg",
        "missing key",
    ),
    (
        "wrong type",
        lambda s: s.replace("span_m = 1.800", 'span_m = "wide"'),
        "geometry.span_m",
        "expected a number",
    ),
    (
        "negative mass",
        lambda s: s.replace("mass_kg = 3.311", "mass_kg = -3.311"),
        "mass_properties.mass_kg",
        "must be > 0",
    ),
    (
        "negative sigma",
        lambda s: s.replace("std = 0.074", "std = -0.074"),
        "coefficients.CZ0.std",
        "must be >= 0",
    ),
    (
        "unknown family",
        lambda s: s.replace('std = 0.547, family = "gaussian"', 'std = 0.547, family = "cauchy"'),
        "coefficients.CYr.family",
        "must be one of",
    ),
    (
        "missing coefficient",
        lambda s: re.sub(r"\nCm0 .*\n", "\n", s),
        "coefficients.Cm0",
        "missing table",
    ),
    (
        "bad channel",
        lambda s: s.replace("throttle = [4, 5]", "throttle = [4, 17]"),
        "actuators.throttle",
        "1..16",
    ),
    ("not toml", lambda s: s + "\n[[[", "<file>", "not valid TOML"),
]


@pytest.mark.parametrize(("what", "edit", "key", "reason"), CASES, ids=[c[0] for c in CASES])
def test_bad_airframe_names_key(tmp_path, what, edit, key, reason):
    # Source: issue #2 acceptance (file, key and reason in one line).
    path = _write(tmp_path, edit(MTD))
    with pytest.raises(AirframeError) as info:
        load_airframe(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path))
    assert key in msg and reason in msg


@pytest.mark.parametrize(
    ("what", "edit", "key", "reason"), CASES[:4], ids=[c[0] for c in CASES[:4]]
)
def test_cli_exit_status_2_and_one_line(tmp_path, what, edit, key, reason):
    path = _write(tmp_path, edit(MTD))
    out = subprocess.run(
        [sys.executable, "-m", "offline_synth", "linearize", "--airframe", str(path)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in out.stderr


def test_missing_file(tmp_path):
    with pytest.raises(AirframeError, match="No such file"):
        load_airframe(tmp_path / "nope.toml")
