"""The defaults the config file documents are the estimator's own.

Reference: the dataclass defaults (onboard.estimator.EstimatorConfig, onboard.frames.EnvelopeConfig,
onboard.stream_health.HealthConfig), against the ``[estimator]`` block of onboard/config.py's
docstring and of deploy/onboard.example.toml (a stale one had max_yaw_rate_dps = 8 for 6).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import onboard.config
from onboard.config import EstimatorSettings, estimator_config

REPO = Path(__file__).resolve().parents[2]


def _documented(text: str) -> dict[str, float]:
    block = text.split("[estimator]", 1)[1]
    out: dict[str, float] = {}
    for line in block.splitlines()[1:]:
        m = re.match(r"\s*#?\s*([a-z_]+)\s*=\s*([-0-9.e]+)", line)
        if m:
            out[m.group(1)] = float(m.group(2))
        else:
            stripped = line.strip()
            other = stripped and not stripped.startswith("#") and "=" not in stripped
            if stripped.startswith("[") or other:
                break
    return out


def _default(name: str) -> float:
    """The estimator's default of a settings key, in the key's unit (degrees for *_deg/_dps)."""
    cfg = estimator_config(EstimatorSettings())
    con = {"consistency_window_s": "window_s", **{f"nis_bound_{g}": f"bound_{g}" for g in
           ("attitude", "rates", "airspeed", "position")}}  # fmt: skip
    if name in con:  # the consistency check's keys (issue #18): a bound of None is written 0
        v = getattr(cfg.consistency, con[name])
        return 0.0 if v is None else float(v)
    for obj in (cfg, cfg.envelope, cfg.health, cfg.uncertainty):
        for attr in (name, name.replace("_deg", "_rad").replace("_dps", "_radps")):
            if hasattr(obj, attr):
                v = float(getattr(obj, attr))
                return math.degrees(v) if attr != name else v
    raise AssertionError(f"{name}: not an estimator setting")


def test_documented_estimator_defaults_are_the_defaults() -> None:
    for text in (onboard.config.__doc__ or "", (REPO / "deploy" / "onboard.example.toml").read_text()):
        doc = _documented(text)
        assert len(doc) >= 10
        for name, value in doc.items():
            assert math.isclose(value, _default(name), rel_tol=1e-9), (name, value, _default(name))


def test_heading_residual_key(tmp_path: Path) -> None:
    """[estimator] heading_residual = false reaches EstimatorConfig; a non-boolean is one line."""
    import pytest

    from onboard.config import load_config
    from onboard.errors import ConfigError

    f = tmp_path / "c.toml"
    f.write_text("[estimator]\nheading_residual = false\n")
    assert estimator_config(load_config(f).estimator).heading_residual is False
    assert estimator_config(EstimatorSettings()).heading_residual is True  # the default
    f.write_text('[estimator]\nheading_residual = "yes"\n')
    with pytest.raises(ConfigError, match="heading_residual"):
        load_config(f)
