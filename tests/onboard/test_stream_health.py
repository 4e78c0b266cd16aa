"""onboard.stream_health: the rate and link-fault checks on synthetic sample times.

Expected values are counts in closed form: a stream at f Hz has f * w samples in a window of
w s; decimated by 5 it has a fifth of them; the established rate is an EMA with time constant
tau, so after T s at a new rate it has moved 1 - exp(-T / tau) of the way.
"""

from __future__ import annotations

import pytest

from onboard.stream_health import HealthConfig, StreamHealth

CFG = HealthConfig()  # window 0.5 s (8 periods at 50 Hz = 0.16 s is shorter), fraction 0.5


def feed(h: StreamHealth, times: list[float]) -> list[tuple[float, str | None]]:
    """Accept each sample, then judge one step just after it (as the estimator does)."""
    out = []
    prev = None
    for t in times:
        out.append((t, h.problem("attitude", t)))  # the step at t comes before the sample
        h.accepted(t, None if prev is None else t - prev)
        prev = t
    return out


def grid(t0: float, t1: float, hz: float) -> list[float]:
    n = round((t1 - t0) * hz)
    return [t0 + k / hz for k in range(n)]


def test_steady_stream_is_healthy_and_establishes_its_rate() -> None:
    h = StreamHealth(CFG)
    verdicts = feed(h, grid(0.0, 10.0, 50.0))
    assert all(v is None for _, v in verdicts)
    assert h.baseline_hz == pytest.approx(50.0, rel=0.03)  # 25 samples per 0.5 s window


def test_throttle_is_flagged_then_cleared_with_hysteresis() -> None:
    h = StreamHealth(CFG)
    times = grid(0.0, 10.0, 50.0) + grid(10.0, 13.0, 10.0) + grid(13.0, 16.0, 50.0)
    verdicts = feed(h, times)
    bad = [t for t, v in verdicts if v is not None]
    assert all(v is None or v.startswith("rate: attitude") for _, v in verdicts)
    # Onset: the 0.5 s window drops below 25/2 samples once 50(0.5 - d) + 10 d < 12.5, d > 0.31 s.
    assert bad[0] == pytest.approx(10.31, abs=0.05)
    # Clear at 0.75 of 50 Hz: 50 d + 10 (0.5 - d) >= 18.75, d >= 0.34 s after 13 s.
    assert bad[-1] == pytest.approx(13.34, abs=0.05)
    assert bad == [t for t in times if bad[0] <= t <= bad[-1]]  # one window, no flicker


def test_requested_rate_is_the_reference_when_given() -> None:
    h = StreamHealth(CFG, expected_hz=100.0)
    verdicts = feed(h, grid(0.0, 3.0, 30.0))
    bad = [v for t, v in verdicts if t >= 0.5]
    assert bad and all(v is not None and "requested 100.0 Hz" in v for v in bad)
    assert all(v is None for t, v in verdicts if t < 0.5)  # judged only after one full window


def test_a_permanent_rate_change_is_adopted() -> None:
    """50 Hz for 20 s, then 10 Hz for 4 tau: the established rate becomes 10 Hz, to the
    window's resolution, and the stream is no longer flagged.

    Source, in closed form from this input: each sample moves the established rate
    b <- b + a (r - b), a = dt / tau = 0.1 / 30, towards the windowed rate r = n / w.
    - While b >= 16 Hz the window is w = max(0.5, 8 / b) = 0.5 s; from the 6th 10 Hz sample
      (t = 20.5 s) on it holds only 10 Hz samples, n = 5: r = 10 Hz, so
      b_k = 10 + (b_5 - 10) (1 - a)^(k - 5). Checked at k = 100 (t = 30 s) to 1e-12 (the
      rounding of ~100 multiply-adds; later, t - w rounding below a grid time counts one
      sample twice now and then: +a * 2 Hz each).
    - Below 16 Hz the window is w = 8 / b and holds n = ceil(10 w) samples: r = ceil(80 / b) b / 8
      >= b, and every b in [10, 80 / 7) is a fixed point (n = 8 in w in (0.7, 0.8]): b decreases
      until it enters that band and stays there, within one sample per window of 10 Hz.
    """
    tau = CFG.baseline_tau_s
    a = 0.1 / tau
    h = StreamHealth(CFG)
    feed(h, grid(0.0, 20.0, 50.0))
    verdicts, bases = [], []  # feed(h, 10 Hz samples), with the established rate after each
    prev = None
    for t in grid(20.0, 20.0 + 4 * tau, 10.0):
        verdicts.append(h.problem("attitude", t))
        h.accepted(t, None if prev is None else t - prev)
        prev = t
        bases.append(h.baseline_hz)
    b5 = bases[5]
    assert b5 is not None
    assert bases[100] == pytest.approx(10.0 + (b5 - 10.0) * (1.0 - a) ** 95, rel=1e-12)
    assert verdicts[-1] is None  # the established rate has followed the new one
    assert h.baseline_hz is not None and 10.0 <= h.baseline_hz < 80.0 / 7.0


def test_duplicates_and_reorders_are_a_link_fault() -> None:
    h = StreamHealth(CFG)
    feed(h, grid(0.0, 5.0, 50.0))
    for t in grid(5.0, 6.0, 50.0):  # every sample arrives twice
        h.accepted(t, 0.02)
        h.dropped_at(t)
    why = h.problem("attitude", 6.0)
    assert why is not None and why.startswith("link: attitude 50 %")
    feed(h, grid(6.0, 6.52, 50.0))  # one window of clean samples clears it
    assert h.problem("attitude", 6.52) is None


def test_redundant_link_setting_accepts_duplicates() -> None:
    h = StreamHealth(HealthConfig(max_link_fault_fraction=1.0))
    feed(h, grid(0.0, 2.0, 50.0))
    for t in grid(2.0, 3.0, 50.0):
        h.accepted(t, 0.02)
        h.dropped_at(t)
    assert h.problem("attitude", 3.0) is None


def test_restart_forgets_the_window_keeps_the_rate() -> None:
    h = StreamHealth(CFG)
    feed(h, grid(0.0, 5.0, 50.0))
    h.restart()
    assert h.problem("attitude", 0.1) is None  # new clock: not judged before a full window
    assert h.baseline_hz == pytest.approx(50.0, rel=0.03)


@pytest.mark.parametrize("expected_hz", [None, 10.0])
def test_accepted_many_equals_accepted_one_by_one(expected_hz: float | None) -> None:
    """The bulk form (a replay's) leaves the state accepted() leaves, sample by sample, with
    drops and steps between the bulks: the reference is accepted() itself. Jittered times
    (seeded) at 10 Hz, a 3 s gap and a rate change, so that the window follows the rate."""
    import numpy as np

    rng = np.random.default_rng(41)
    times = np.cumsum(np.concatenate([rng.uniform(0.08, 0.12, 60), [3.0], rng.uniform(0.02, 0.3, 80)]))
    ts = times.tolist()
    one, many = StreamHealth(CFG, expected_hz), StreamHealth(CFG, expected_hz)
    prev = None
    for i in range(0, len(ts), 7):
        chunk = ts[i : i + 7]
        many.accepted_many(chunk, prev)
        for t in chunk:
            one.accepted(t, None if prev is None else t - prev)
            prev = t
        for h in (one, many):
            h.dropped_at(prev)
        step = prev + 0.01
        assert one.problem("actuators", step) == many.problem("actuators", step)
        for a in StreamHealth.__slots__:
            va, vb = getattr(one, a), getattr(many, a)
            assert (list(va) == list(vb)) if hasattr(va, "popleft") else va == vb, a
    assert one.baseline_hz is not None and one.t_first == ts[0]


def test_window_is_bounded_and_default_clear_level_unchanged() -> None:
    """Issue #17 items 7-8: the window deque is capped (maxlen), whatever the clock; the default
    clear level is (1 + 0.5) / 2 = 0.75, today's fixed value."""
    from onboard.stream_health import MAX_WINDOW_SAMPLES

    h = StreamHealth(CFG)
    for _ in range(MAX_WINDOW_SAMPLES + 100):
        h.accepted(1.0, 0.0)  # a frozen clock: every sample inside the window
    assert len(h.times) == MAX_WINDOW_SAMPLES
    assert CFG.clear_rate_fraction == 0.75
