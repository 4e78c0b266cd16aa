"""Issue #17 item 8: every numeric setting has a documented range, and the slow-stream
hysteresis never inverts.

Attack (reproduced on the code before the fix): ``min_rate_fraction`` above 0.75 inverted the
hysteresis, because the clear level was fixed at 0.75 (onboard/stream_health.py): a stream at
77 % of its rate with min_rate_fraction 0.8 alternated slow / cleared every step; 1e300 was
accepted.

Expected values: the ranges are onboard/config.py's ESTIMATOR_RANGES (the documented table);
the clear level is (1 + f) / 2 (0.75 for the default 0.5, as before); the verdicts of a 50 Hz
stream decimated to 77 % are counted in closed form (its window count sits between f and the
clear level, so it must stay slow without flipping).
"""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.config import ESTIMATOR_RANGES, MAX_DURATION_S, load_config
from onboard.errors import ConfigError
from onboard.stream_health import HealthConfig, StreamHealth

REPO = Path(__file__).resolve().parents[2]


def _cfg(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("key", sorted(ESTIMATOR_RANGES))
def test_every_estimator_setting_has_its_range(key: str, tmp_path: Path) -> None:
    lo, hi, _unit = ESTIMATOR_RANGES[key]
    load_config(_cfg(tmp_path, f"[estimator]\n{key} = {hi!r}\n"))  # the top of the range: accepted
    for bad in (lo, -1.0, hi * 1.5 + 1.0, 1e300):
        with pytest.raises(ConfigError) as e:
            load_config(_cfg(tmp_path, f"[estimator]\n{key} = {bad!r}\n"))
        msg = str(e.value)
        assert "\n" not in msg and f"estimator.{key}" in msg and repr(bad) in msg
        assert f"{hi:g}" in msg  # the range is named


def test_top_level_ranges(tmp_path: Path) -> None:
    for text in (f"duration_s = {MAX_DURATION_S * 2}\n", "status_interval_s = 1e300\n",
                 "duration_s = -1\n"):
        with pytest.raises(ConfigError, match="must be in"):
            load_config(_cfg(tmp_path, text))


def test_cli_refuses_an_out_of_range_fraction_with_one_line(tmp_path: Path) -> None:
    p = _cfg(tmp_path, "[estimator]\nmin_rate_fraction = 1e300\n")
    r = subprocess.run([sys.executable, "-m", "onboard", "replay", "x.tlog", "--config", str(p)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2  # (before the fix: accepted)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "estimator.min_rate_fraction" in lines[0] and "1e+300" in lines[0]


def test_clear_level_follows_the_fraction() -> None:
    assert HealthConfig().clear_rate_fraction == 0.75  # today's default behaviour, unchanged
    assert HealthConfig(min_rate_fraction=0.8).clear_rate_fraction == pytest.approx(0.9)
    assert HealthConfig(min_rate_fraction=0.2).clear_rate_fraction == pytest.approx(0.6)
    with pytest.raises(ValueError):
        HealthConfig(min_rate_fraction=0.8, clear_rate_fraction=0.75)  # an inverted band


def test_hysteresis_does_not_flip_above_the_old_fixed_clear_level() -> None:
    """min_rate_fraction 0.8; a 50 Hz stream delivering 77 samples of each 100 (evenly):
    below the limit (0.8) and above the old clear level (0.75)."""
    h = StreamHealth(HealthConfig(min_rate_fraction=0.8), expected_hz=50.0)
    verdicts = []
    prev = None
    for k in range(2000):  # 40 s
        if (k * 77) // 100 != ((k + 1) * 77) // 100:  # keep 77 % of the samples, evenly
            t = k * 0.02
            h.accepted(t, None if prev is None else t - prev)
            prev = t
        verdicts.append(h.problem("attitude", k * 0.02 + 0.01))
    judged = [v is not None for v in verdicts[100:]]  # after the first windows
    flips = sum(1 for a, b in itertools.pairwise(judged) if a != b)
    assert all(judged)  # slow throughout
    assert flips == 0  # (before the fix: it alternated valid and invalid every step)
