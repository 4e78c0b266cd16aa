"""Issue #17 item 9, floods: a burst of more than 255 lost frames from one sender is
invisible to the 8-bit sequence numbers alone; the receive times and the sender's frame rate
resolve the wraps (onboard.mavlink.verification.SeqTracker). The expected counts are the
test's own arithmetic: the frames it leaves out."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.mavlink.decode import Decoder

RATE_HZ = 100.0  # one sender's frames, evenly spaced (its frame rate)


def _frames(n_before: int, n_lost: int, n_after: int, restart: bool = False) -> list[tuple[bytes, float]]:
    """ATTITUDE frames k = 0, 1, ... at k / RATE_HZ s (receive time advancing as if every one
    had been sent), frames n_before .. n_before + n_lost - 1 missing. ``restart``: the
    numbering restarts at 0 after the gap (a reboot: the sender silent, not lost)."""
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n_before + n_lost + n_after):
        if restart and k == n_before + n_lost:
            m.seq = 0
        msg = m.attitude_encode(1000 + 10 * k, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0)
        frame = bytes(msg.pack(m))
        m.seq = (m.seq + 1) % 256
        if not n_before <= k < n_before + n_lost:
            out.append((frame, 1000.0 + k / RATE_HZ))
    return out


def _counters(frames: list[tuple[bytes, float]]) -> dict[str, int]:
    dec = Decoder()
    for f, t in frames:
        dec.feed(f, t)
    return dict(dec.counters)


@pytest.mark.parametrize("n_lost", [1_051, 120, 5, 256, 300, 700, 2_560])
def test_a_flood_counts_every_lost_frame(n_lost: int) -> None:
    """Before (the committed tracker, same frames): 1 051 lost read as 27 (1 051 mod 256),
    256 as 0, 300 as 44, 700 as a seq_reset and 0 lost, 2 560 as 0; 120 and 5 were right."""
    c = _counters(_frames(400, n_lost, 100))
    assert c["lost"] == n_lost
    assert c["seq_reset"] == c["duplicate"] == c["out_of_sequence"] == 0


def test_a_flood_with_jittered_receive_times() -> None:
    """Receive times with ±30 % jitter of the interval (a mean rate still 100 Hz)."""
    import numpy as np

    rng = np.random.default_rng(1)
    frames = [(f, t + float(rng.uniform(-0.003, 0.003))) for f, t in _frames(400, 1_051, 100)]
    assert _counters(frames)["lost"] == 1_051


def test_a_reboot_after_a_silence_stays_a_restart() -> None:
    """The sender silent 10 s (1 000 frame intervals), then numbered from 0: not 1 000 lost.
    Without times, the counts a restart gives (the gap to 0, or a seq_reset): the same."""
    frames = _frames(400, 1_000, 100, restart=True)
    c = _counters(frames)
    untimed = Decoder()
    for f, _t in frames:
        untimed.feed(f, None)
    assert c["lost"] < 256
    assert {k: c[k] for k in ("lost", "seq_reset", "duplicate")} == {
        k: untimed.counters[k] for k in ("lost", "seq_reset", "duplicate")}


def test_no_rate_established_no_wraps() -> None:
    """Under 2 s (one window) of frames before the flood: the rate is not established, d only
    (as before)."""
    assert _counters(_frames(150, 1_051, 100))["lost"] == 1_051 % 256


def test_a_short_stall_without_loss_is_not_a_loss() -> None:
    """The next number after a stall of 100 intervals (below the 129 that could hide a
    wrap): nothing lost."""
    frames = _frames(400, 0, 100)
    frames = [(f, t + (1.0 if i >= 400 else 0.0)) for i, (f, t) in enumerate(frames)]
    assert _counters(frames)["lost"] == 0


def test_frames_delivered_in_bursts_are_not_lost() -> None:
    """A sender whose frames arrive in bursts (a SITL's tlog: ~200 frames at once, then 1 s of
    nothing) loses nothing: its ordinary silences are no flood (BURST_FACTOR x the longest
    recent interval). (A first version without that guard read the quadplane SITL log's 738 lost
    as 175 814.)"""
    frames = _frames(4_000, 0, 0)
    bursty = [(f, 1000.0 + (i // 200) * 1.0 + (i % 200) * 1e-5) for i, (f, _t) in enumerate(frames)]
    c = _counters(bursty)
    assert c["lost"] == 0 and c["seq_reset"] == 0
