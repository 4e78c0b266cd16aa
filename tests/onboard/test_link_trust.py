"""Issue #17 items 1, 3, 4: one vehicle, signing on input, the udpout socket.

Attack frames are built with pymavlink's own encoder (ardupilotmega dialect); the expected
records are the attack's own arithmetic (how many frames each sender sent)."""

from __future__ import annotations

import asyncio
import itertools
import socket
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.mavlink.decode import Decoder
from onboard.mavlink.verification import SourceFilter
from onboard.pipeline import Pipeline
from onboard.records import Attitude, Heartbeat
from onboard.sources.live import open_link
from onboard.sources.tlog import TlogReader


def _enc(sysid: int, compid: int = 1, key: bytes | None = None) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 0
        m.signing.timestamp = 1
    return m


def _packed(m: mav.MAVLink, msg: mav.MAVLink_message) -> bytes:
    frame = bytes(msg.pack(m))
    m.seq = (m.seq + 1) % 256  # (what pymavlink's send() does after packing)
    return frame


def _hb(m: mav.MAVLink, mav_type: int, autopilot: int = mav.MAV_AUTOPILOT_PX4) -> bytes:
    return _packed(m, m.heartbeat_encode(mav_type, autopilot, 0, 0, 0))


def _att(m: mav.MAVLink, t_ms: int) -> bytes:
    return _packed(m, m.attitude_encode(t_ms, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0))


def _records(dec: Decoder, frames: list[bytes]) -> list:
    out = []
    for f in frames:
        out.extend(dec.feed(f, None))
    return out


def _two_vehicles() -> list[bytes]:
    """Vehicle 1 (fixed wing, boot clock ~100 s) and vehicle 2 (quadrotor, boot clock ~4.0e6 s)
    appearing after it: one HEARTBEAT each, then 50 ATTITUDE each, interleaved."""
    v1, v2 = _enc(1), _enc(2)
    frames = [_hb(v1, mav.MAV_TYPE_FIXED_WING), _hb(v2, mav.MAV_TYPE_QUADROTOR)]
    for k in range(50):
        frames += [_att(v1, 100_000 + 20 * k), _att(v2, 4_000_000_000 + 20 * k)]
    return frames


def test_second_vehicle_is_counted_not_used() -> None:
    """Before: every record of both vehicles came out (102), vehicle 2's clock a "reboot" at
    each interleaving; the quadrotor's HEARTBEAT marked the aircraft not fixed-wing."""
    dec = Decoder(source=SourceFilter())
    out = _records(dec, _two_vehicles())
    assert {(r.sysid, r.compid) for r in out} == {(1, 1)}
    assert len(out) == 51  # vehicle 1: 1 HEARTBEAT + 50 ATTITUDE
    assert all(not isinstance(r.record, Heartbeat) or r.record.mav_type == 1 for r in out)
    assert dec.counters["other_sender"] == 51  # vehicle 2: 1 HEARTBEAT + 50 ATTITUDE
    assert dec.senders["target"] == "1:1"
    assert dec.senders["others"] == {"2:1": {"frames": 51, "records": 51}}


def test_gcs_heartbeat_first_does_not_become_the_autopilot() -> None:
    gcs, v1 = _enc(255, 190), _enc(1)
    frames = [_hb(gcs, mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID), _hb(v1, mav.MAV_TYPE_FIXED_WING),
              _att(v1, 1000)]
    dec = Decoder(source=SourceFilter())
    out = _records(dec, frames)
    assert [(r.sysid, r.compid) for r in out] == [(1, 1), (1, 1)]
    assert dec.source is not None and dec.source.target == (1, 1) and dec.source.locked


def test_configured_target_system() -> None:
    dec = Decoder(source=SourceFilter(2, None))
    out = _records(dec, _two_vehicles())
    assert {r.sysid for r in out} == {2} and len(out) == 51
    assert sum(isinstance(r.record, Attitude) for r in out) == 50


def _tlog(path: Path, frames: list[bytes]) -> Path:
    path.write_bytes(b"".join(struct.pack(">Q", 1_700_000_000_000_000 + 10_000 * k) + f
                              for k, f in enumerate(frames)))
    return path


def test_tlog_replay_reads_one_vehicle(tmp_path: Path) -> None:
    log = _tlog(tmp_path / "two.tlog", _two_vehicles())
    for cols in (False, True):
        r = TlogReader(log)
        items = [it for b in r.replay_batches(256, (), columns=cols) for it in
                 (b.records() if hasattr(b, "records") else b.items)]
        assert {it.sysid for it in items} == {1} and len(items) == 51
        assert r.counters["other_sender"] == 51


KEY = bytes(range(32))


def test_require_signing_refuses_unsigned_and_wrongly_signed(tmp_path: Path) -> None:
    good, wrong, plain = _enc(1, key=KEY), _enc(1, key=bytes(32)), _enc(1)
    frames = [_hb(good, 1), _att(good, 1000), _att(wrong, 1020), _att(plain, 1040), _att(good, 1060)]
    log = _tlog(tmp_path / "s.tlog", frames)
    r = TlogReader(log, signing_key=KEY)
    items = list(r)
    assert len(items) == 3  # the three frames signed with KEY (pymavlink's signature)
    assert r.counters["bad_signature"] == 1 and r.counters["unsigned_rejected"] == 1
    replayed = _tlog(tmp_path / "r.tlog", [frames[0], frames[1], frames[1]])
    r2 = TlogReader(replayed, signing_key=KEY)
    assert len(list(r2)) == 2 and r2.counters["bad_signature"] == 1  # timestamp not increasing


def test_udpout_binds_loopback_and_drops_foreign_datagrams() -> None:
    """Before: the udpout socket was bound to 0.0.0.0 and a third party's HEARTBEAT sent to
    it was adopted as the autopilot."""
    async def main() -> tuple[str, int, tuple[int, int] | None]:
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        third = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        third.bind(("127.0.0.1", 0))
        link = open_link(f"udpout:127.0.0.1:{peer.getsockname()[1]}", request_streams=False,
                         log=lambda _m: None)
        got: list = []
        await link.open(got.extend)
        try:
            assert link.local_address is not None
            third.sendto(_hb(_enc(7), mav.MAV_TYPE_FIXED_WING), ("127.0.0.1", link.local_address[1]))
            for _ in range(100):
                await asyncio.sleep(0.01)
                if link.foreign_datagrams:  # type: ignore[attr-defined]
                    break
            return link.local_address[0], link.foreign_datagrams, link.target  # type: ignore[attr-defined]
        finally:
            await link.close()
            peer.close()
            third.close()

    host, foreign, target = asyncio.run(asyncio.wait_for(main(), 10))
    assert host == "127.0.0.1" and foreign == 1 and target is None


# -- one clock (item 2) -------------------------------------------------------------------

def _sitl_records(tmp_path: Path) -> list:
    from sitl.scenario import FlightConfig, fly

    p = tmp_path / "c.tlog"
    fly(FlightConfig(scenario="passes", seed=5, duration_s=20.0, turbulence="light", tlog_path=str(p)))
    return list(TlogReader(p))


def _run(records: list) -> tuple[list, object]:
    from onboard.cli import load_gain
    from onboard.estimator import Estimator

    est = Estimator(load_gain(None))
    rows = [r for it in records for r in est.feed(it)]
    return rows, est.counters


def test_a_lone_sample_off_the_clock_moves_nothing(tmp_path: Path) -> None:
    """Before: one ATTITUDE a day ahead shifted every later time_s by 86 400 s and skipped
    4 319 999 steps; one 10 s back was taken as a reboot. After: each is dropped (bad_values)
    and the rows are those of the flight without them (the expected rows: that replay)."""
    from dataclasses import replace

    from onboard.records import Received

    recs = _sitl_records(tmp_path)
    ref_rows, ref_c = _run(recs)
    atts = [i for i, it in enumerate(recs) if isinstance(it.record, Attitude)]
    spoofed = list(recs)
    for i, dt_us in ((atts[len(atts) // 3], 86_400_000_000), (atts[2 * len(atts) // 3], -10_000_000)):
        it = recs[i]
        fake = replace(it.record, time_boot_us=it.record.time_boot_us + dt_us)
        spoofed.insert(i + 1, Received(fake, it.sysid, it.compid, it.seq, it.recv_time_s))
    rows, c = _run(spoofed)
    assert c.reboots == ref_c.reboots == 0 and c.skipped_steps == ref_c.skipped_steps
    assert c.bad_values == ref_c.bad_values + 2
    assert [(r.time_s, r.valid) for r in rows] == [(r.time_s, r.valid) for r in ref_rows]


# -- sequence accounting (item 9) ---------------------------------------------------------

def test_spoofed_sequence_numbers_are_out_of_sequence_not_lost() -> None:
    """Before: frames forged under the vehicle's ids with random sequence numbers raised `lost`
    by thousands with nothing lost. After: each forged frame that jumps ahead is
    out_of_sequence, lost stays 0 (nothing of the real stream is missing)."""
    import numpy as np

    real, spoof = _enc(1), _enc(1)
    rng = np.random.default_rng(3)
    frames: list[bytes] = []
    n_spoof = short = 0
    for k in range(600):
        frames.append(_att(real, 1000 + 20 * k))
        if k % 3 == 1:
            spoof.seq = int(rng.integers(0, 256))
            short += 1 <= (spoof.seq - k - 1) % 256 <= 8  # (a short gap: counted lost at once)
            frames.append(_att(spoof, 1000 + 20 * k + 5))
            n_spoof += 1
    dec = Decoder()
    _records(dec, frames)
    c = dec.counters
    # before: lost 7 199, seq_reset 100 (of 200 forged frames); the bound: at most CONFIRM (8)
    # lost per forged frame landing a short gap ahead
    assert c["lost"] <= 8 * short < 100
    assert c["out_of_sequence"] > 0.4 * n_spoof  # (half the forged numbers land ahead, far)


def test_a_real_loss_is_counted_one_frame_later() -> None:
    """0..9, then 40..49 (30 lost, the gap's arithmetic), and a burst of 5 lost right after
    the jump (50..54 missing, 55 next: a short gap, lost at once: CONFIRM = 8)."""
    m = _enc(1)
    frames = []
    for s in [*range(10), *range(40, 50), *range(55, 60)]:
        m.seq = s
        frames.append(_att(m, 1000 + 20 * s))
    dec = Decoder()
    _records(dec, frames)
    assert dec.counters["lost"] == 30 + 5 and dec.counters["out_of_sequence"] == 0


# -- link outages (item 11) ---------------------------------------------------------------

def test_live_outage_writes_invalid_link_rows_once() -> None:
    """Before: during a live outage no row was written until data returned. After: once no
    record has come for outage_after_s (wall clock), one invalid "link: no data" row per step;
    when data returns its steps follow them (time_s strictly increasing: none written twice).
    No wall-clock figure is asserted: only that such rows exist, and the grid."""
    from tests.onboard.test_replay_batches import _ListSink

    async def go() -> tuple[list, dict]:
        sink = _ListSink()
        pipe, run, stop, dst = await _watched_link(sink)
        ap = _enc(1)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(_hb(ap, mav.MAV_TYPE_FIXED_WING), dst)
        t_ms = 1000
        for _ in range(25):  # 0.5 s of ATTITUDE at 50 Hz
            tx.sendto(_att(ap, t_ms), dst)
            t_ms += 20
            await asyncio.sleep(0.02)
        for _ in range(300):  # silent until the watchdog has written rows (bounded: 3 s)
            await asyncio.sleep(0.01)
            if pipe.outage_rows >= 5:
                break
        t_ms += 2000
        for _ in range(10):
            tx.sendto(_att(ap, t_ms), dst)
            t_ms += 20
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.1)
        stop.set()
        summary = await asyncio.wait_for(run, 10)
        tx.close()
        return sink.rows, summary

    rows, summary = asyncio.run(go())
    link_rows = [r for r in rows if r.reason.startswith("link: no data for")]
    assert len(link_rows) == summary["link_outage_rows"] >= 5
    assert not any(r.valid for r in link_rows)
    times = [r.time_s for r in rows]
    assert all(b > a for a, b in itertools.pairwise(times))  # no step written twice
    assert rows[-1].time_s > link_rows[-1].time_s  # data returned after them


def _readdressed(frame: bytes, sysid: int) -> bytes:
    """A MAVLink2 frame (unsigned) re-sent under another sysid: its CRC recomputed (X.25 over
    the frame after the marker, then the message's CRC_EXTRA: pymavlink's x25crc)."""
    from pymavlink.generator.mavcrc import x25crc

    f = bytearray(frame)
    f[5] = sysid
    msgid = f[7] | f[8] << 8 | f[9] << 16
    crc = x25crc(bytes(f[1:-2]))
    crc.accumulate(bytes([mav.mavlink_map[msgid].crc_extra]))
    f[-2:] = crc.crc.to_bytes(2, "little")
    return bytes(f)


def test_a_second_vehicle_in_a_replay_changes_no_row(tmp_path: Path) -> None:
    """Attack: a second vehicle (sysid 2) streams the same messages on its own clock (here the
    first vehicle's frames of 10 s earlier), interleaved. Before: its samples were reboots of
    the first vehicle's streams (rows broken). After: the rows equal those of the flight
    alone (the expected rows: that replay), and vehicle 2's frames are counted."""
    from onboard.cli import load_gain
    from onboard.estimator import Estimator
    from sitl.scenario import FlightConfig, fly

    p = tmp_path / "one.tlog"
    fly(FlightConfig(scenario="passes", seed=5, duration_s=20.0, turbulence="light", tlog_path=str(p)))
    data = p.read_bytes()
    recs, i = [], 0
    while i + 10 < len(data):
        n = data[i + 9] + 12 + (13 if data[i + 10] & 1 else 0)  # (v2 header + CRC [+ signature])
        recs.append((data[i : i + 8], data[i + 8 : i + 8 + n]))
        i += 8 + n
    assert all(f[0] == 0xFD for _, f in recs)
    lag = len(recs) // 2  # vehicle 2 sends vehicle 1's frames of ~10 s before
    mixed = bytearray()
    for k, (ts, f) in enumerate(recs):
        mixed += ts + f
        if k >= lag:
            mixed += ts + _readdressed(recs[k - lag][1], 2)
    two = tmp_path / "two.tlog"
    two.write_bytes(bytes(mixed))

    def rows_of(log: Path) -> tuple[list, TlogReader]:
        r = TlogReader(log)
        est = Estimator(load_gain(None))
        return [row for it in r for row in est.feed(it)], r

    ref, _ = rows_of(p)
    got, reader = rows_of(two)
    assert [(r.time_s, r.valid, r.reason) for r in got] == [(r.time_s, r.valid, r.reason) for r in ref]
    others = reader.senders["others"]
    assert list(others) == ["2:1"] and others["2:1"]["frames"] == len(recs) - lag


def _with_forged(recs: list, at: float, dts_us: list[int]) -> list:
    """The records with forged ATTITUDE samples (the real one's fields, time + each of
    ``dts_us``) inserted right after the real ATTITUDE at fraction ``at`` of them."""
    from dataclasses import replace

    from onboard.records import Received

    atts = [i for i, it in enumerate(recs) if isinstance(it.record, Attitude)]
    i = atts[int(at * len(atts))]
    it = recs[i]
    fakes = [Received(replace(it.record, time_boot_us=it.record.time_boot_us + dt), it.sysid, it.compid,
                      it.seq, it.recv_time_s) for dt in dts_us]
    return [*recs[: i + 1], *fakes, *recs[i + 1 :]]


@pytest.mark.parametrize("dt_us", [86_400_000_000, -10_000_000])
def test_several_samples_of_one_stream_off_the_clock_move_nothing(tmp_path: Path, dt_us: int) -> None:
    """Item 2: "a reboot needs the evidence of several streams". Before (the committed one-clock
    check, these records): the second forged ATTITUDE (the same stream going on from the first)
    confirmed the jump: a day ahead moved the last time_s from 20.0 to 86 420.04 s (4 320 000
    more skipped steps, then the real samples a "reboot"); 10 s back was a reboot, the last
    time_s 30.0. After: one stream is no evidence; each forged sample is a bad value and the
    rows are those of the flight without them (that replay)."""
    recs = _sitl_records(tmp_path)
    ref_rows, ref_c = _run(recs)
    rows, c = _run(_with_forged(recs, 0.5, [dt_us, dt_us + 20_000, dt_us + 40_000]))
    assert c.reboots == ref_c.reboots == 0 and c.skipped_steps == ref_c.skipped_steps
    assert c.bad_values == ref_c.bad_values + 3
    assert [(r.time_s, r.valid) for r in rows] == [(r.time_s, r.valid) for r in ref_rows]


def test_another_stream_or_system_time_confirms_a_reboot() -> None:
    """The alignment's rule (alignment.off_clock): the same stream again confirms nothing;
    another stream within 2 s of receive time does, later than that does not; SYSTEM_TIME
    gone back confirms at once."""
    from onboard.alignment import StreamAlignment
    from onboard.stream_health import HealthConfig

    def fresh() -> StreamAlignment:
        return StreamAlignment(HealthConfig(), {}, 0.02)

    al = fresh()
    assert not al.off_clock("attitude", 1.0, True, 5.0, 100.0)
    assert not al.off_clock("attitude", 1.02, True, 5.0, 100.02)  # (the same stream)
    assert al.off_clock("position", 1.03, True, 5.0, 100.03)  # another stream: a reboot
    al = fresh()
    assert not al.off_clock("attitude", 1.0, True, 5.0, 100.0)
    assert not al.off_clock("position", 1.5, True, 5.0, 103.0)  # 3 s later: no evidence
    al = fresh()
    al.note_system_time(500.0, 99.0, 1.0)
    al.note_system_time(0.9, 99.5, 1.0)  # SYSTEM_TIME went back 499 s
    assert al.off_clock("attitude", 1.0, True, 5.0, 100.0)


# ------------------------------------------------------------------ found in review (issue #17)
def test_one_stream_paused_longer_than_max_gap_is_taken_again(box120_tlog: Path) -> None:
    """One stream (LOCAL_POSITION_NED) paused for 7 s (> max_gap_s, 5 s) while the others went
    on: its first sample after the pause is ahead of its own newest by 7 s, but the other
    streams are on that clock already, so it is taken (alignment.off_clock). Before the fix it
    was held as a lone jump with nothing to confirm it, every later sample too: the stream was
    dropped for the rest of the run (all rows "stale"). Expected: from 3 s after the pause on,
    the rows' validity is the uncut flight's (the same gating of the same samples) but for the
    few rows where the segment structure shifts (a segment starts anew after the pause: its
    envelope checks run against another start heading, and the convergence gate after the
    pause's gap), at most 2 %."""
    from onboard.cli import load_gain
    from onboard.estimator import Estimator
    from onboard.records import PositionNed

    items = list(TlogReader(box120_tlog))
    t0 = next(it.record.time_boot_us for it in items if isinstance(it.record, Attitude)) * 1e-6
    cut_from, cut_to = t0 + 30.0, t0 + 37.0

    def paused(it: object) -> bool:
        r = it.record  # type: ignore[attr-defined]
        return isinstance(r, PositionNed) and cut_from < r.time_boot_us * 1e-6 < cut_to

    def validity(recs: list) -> dict[int, bool]:  # type: ignore[type-arg]
        est = Estimator(load_gain(None))
        rows = [r for it in recs for r in est.feed(it)]
        return {r.time_usec: r.valid for r in rows if r.time_usec is not None
                and r.time_usec * 1e-6 > cut_to + 3.0}  # fmt: skip

    whole = validity(items)
    cut = validity([it for it in items if not paused(it)])
    assert len(cut) == len(whole) > 3000
    assert sum(whole.values()) > 1000
    # (before: 0 valid). Since issue #14 the segment after the pause also converges again (its
    # gap grew the wind's uncertainty): 49 more "converging" rows of 4000 (1.2 %) here
    assert abs(sum(cut.values()) - sum(whole.values())) <= 0.02 * len(whole)
    assert sum(cut[k] == whole[k] for k in whole) >= 0.98 * len(whole)


async def _watched_link(
    sink: object,
) -> tuple[Pipeline, asyncio.Task[dict[str, object]], asyncio.Event, tuple[str, int]]:
    """A live udpin pipeline on a free loopback port with the link watchdog at 0.2 s (the
    default gain, one file sink): the pipeline, its run task, its stop event and the address
    to send to."""
    from onboard.cli import load_gain
    from onboard.estimator import Estimator
    from onboard.pipeline import PipelineConfig

    link = open_link("udpin:127.0.0.1:0", request_streams=False, log=lambda _m: None)
    pipe = Pipeline(Estimator(load_gain(None)), [sink], cfg=PipelineConfig(outage_after_s=0.2))  # type: ignore[list-item]
    stop = asyncio.Event()
    run = asyncio.create_task(pipe.run_live(link, stop_event=stop))
    for _ in range(500):
        if link.local_address is not None:
            break
        await asyncio.sleep(0.01)
    assert link.local_address is not None
    return pipe, run, stop, ("127.0.0.1", link.local_address[1])


def test_watchdog_output_error_ends_the_run_with_exit_6() -> None:
    """A file sink that fails while the link watchdog writes its "link: no data" rows (a disk
    full during an outage) ends the live run with the OutputError (exit 6), as a failure in
    the estimator task does. Before the fix the watchdog task died silently and run_live
    returned normally with no error."""
    from onboard.pipeline import OutputError
    from onboard.rows import EstimateRow

    class Failing:
        def __init__(self) -> None:
            self.rows: list[EstimateRow] = []

        def write(self, row: EstimateRow) -> None:
            if (row.reason or "").startswith("link"):
                raise OSError(28, "No space left on device")
            self.rows.append(row)

        def close(self) -> None:
            pass

    async def go() -> None:
        _, run, stop, dst = await _watched_link(Failing())
        ap = _enc(1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(_hb(ap, mav.MAV_TYPE_FIXED_WING), dst)
            for k in range(25):
                tx.sendto(_att(ap, 1000 + 20 * k), dst)
                await asyncio.sleep(0.02)
            try:
                with pytest.raises(OutputError, match="No space left"):
                    await asyncio.wait_for(run, 10)  # the outage after 0.2 s: the watchdog writes
            finally:
                stop.set()

    asyncio.run(go())


def test_heartbeats_alone_are_an_outage_for_the_watchdog() -> None:
    """Found in review: the watchdog's clock was the last batch of any kind, so a link that
    still carried HEARTBEATs (or VFR_HUD) while the streams stopped wrote neither rows nor
    "link: no data" rows. Only the records the estimator steps on reset it now: after 0.6 s of
    HEARTBEATs alone (outage_after_s 0.2, 50 Hz steps) there are "link" rows."""
    from tests.onboard.test_replay_batches import _ListSink

    sink = _ListSink()

    async def go() -> None:
        _, run, stop, dst = await _watched_link(sink)
        ap = _enc(1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for k in range(25):
                tx.sendto(_hb(ap, mav.MAV_TYPE_FIXED_WING), dst)
                tx.sendto(_att(ap, 1000 + 20 * k), dst)
                await asyncio.sleep(0.02)
            for _ in range(6):
                tx.sendto(_hb(ap, mav.MAV_TYPE_FIXED_WING), dst)
                await asyncio.sleep(0.1)
        stop.set()
        await asyncio.wait_for(run, 10)

    asyncio.run(go())
    assert any((r.reason or "").startswith("link: no data") for r in sink.rows)
