"""WIND_COV (MAVLink 231) output: one encoder, the message definition's mapping, the
configured source ids, and MAVLink2 signing, checked with pymavlink as the peer.

Expected values: the WIND_COV definition in pymavlink's common dialect (wind_x/y/z NED;
horiz_accuracy/vert_accuracy the 1-σ accuracy, "0 if unknown"; var_horiz/var_vert the
variability of a 1 Hz low-passed wind, "NaN if unknown"), recomputed here in closed form
(sqrt(var_n + var_e), sqrt(var_d)); the rows of the same replay's CSV; pymavlink's own signature
check (sha256 of key + frame, 48-bit timestamp, link id) as the judge of the signed stream.
"""

from __future__ import annotations

import csv
import json
import math
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.config import load_config
from onboard.errors import ConfigError
from onboard.gain_file import GainFile
from onboard.mavlink.encode import Signing, encode_wind_cov, signing_timestamp_from_unix
from onboard.rows import EstimateRow
from onboard.sinks.mavlink_sink import MavlinkWindCovSink, load_signing_key, wind_cov_arguments
from tests.onboard import test_pipeline as tp
from tests.onboard.test_pipeline import make_flight

nominal_gain_path = tp.nominal_gain_path
gain = tp.gain

REPO = Path(__file__).resolve().parents[2]
KEY = bytes(range(100, 132))
F32: dict[str, Any] = {"rel": 1e-6, "abs": 1e-6}  # the message's fields are float32


def _decode(data: bytes) -> list[Any]:
    return mavlink2.MAVLink(None).parse_buffer(data) or []


# ------------------------------------------------------------------ mapping, one encoder
def test_sink_frame_follows_the_definition() -> None:
    """gPC row: accuracies = 1-σ of the estimate (closed form), variability NaN (unknown),
    default ids 1/191 and one sequence counter per sink. Nominal row (variance 0, "not
    computed"): accuracies 0 = the definition's "unknown"."""
    gpc = EstimateRow.from_cov(12.345678, [3.5, -1.25, 0.2], np.diag([0.04, 0.09, 0.01]), True,
                               alt_msl_m=512.0, time_usec=12_345_678)
    nominal = EstimateRow.from_cov(13.0, [1.0, 2.0, 0.0], np.zeros((3, 3)), False)
    with MavlinkWindCovSink("udpout:127.0.0.1:9") as sink:
        (m,) = _decode(sink.frame(gpc))
        (m2,) = _decode(sink.frame(nominal))
    assert m.get_type() == "WIND_COV"
    assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (1, 191, 0)
    assert m2.get_seq() == 1
    assert m.time_usec == 12_345_678 and m2.time_usec == 13_000_000  # round(time_s · 1e6)
    assert (m.wind_x, m.wind_y, m.wind_z) == (pytest.approx(3.5, **F32), pytest.approx(-1.25, **F32),
                                              pytest.approx(0.2, **F32))
    assert m.horiz_accuracy == pytest.approx(math.sqrt(0.04 + 0.09), **F32)
    assert m.vert_accuracy == pytest.approx(0.1, **F32)
    assert math.isnan(m.var_horiz) and math.isnan(m.var_vert)
    assert m.wind_alt == pytest.approx(512.0)
    assert m2.horiz_accuracy == 0.0 and m2.vert_accuracy == 0.0 and math.isnan(m2.wind_alt)


def test_sink_bytes_are_the_encoders_bytes() -> None:
    """One definition: the sink's frames equal encode_wind_cov's, unsigned and signed (with
    the signing timestamp from the sink's clock, one tick more per frame)."""
    rows = [EstimateRow.from_cov(k / 50, [k, -k, 0.1 * k], np.diag([0.01 * k, 0.02, 0.03]), True)
            for k in range(1, 5)]
    with MavlinkWindCovSink("udpout:127.0.0.1:9", sysid=42, compid=158) as plain:
        got = [plain.frame(r) for r in rows]
    want = [encode_wind_cov(**wind_cov_arguments(r), sysid=42, compid=158, seq=k)
            for k, r in enumerate(rows)]
    assert got == want
    now = 1.8e9
    with MavlinkWindCovSink("udpout:127.0.0.1:9", signing_key=KEY, link_id=7,
                            clock=lambda: now) as signed:
        got_s = [signed.frame(r) for r in rows]
    ts0 = signing_timestamp_from_unix(now)
    want_s = [encode_wind_cov(**wind_cov_arguments(r), seq=k, signing=Signing(KEY, 7, ts0 + 1 + k))
              for k, r in enumerate(rows)]
    assert got_s == want_s
    assert all(len(s) == len(u) + 13 for s, u in zip(got_s, want))  # the signature block


def test_load_signing_key(tmp_path: Path) -> None:
    raw, hexed, bad = tmp_path / "k.bin", tmp_path / "k.hex", tmp_path / "short"
    raw.write_bytes(KEY)
    hexed.write_text(KEY.hex() + "\n")
    bad.write_bytes(b"0123")
    assert load_signing_key(KEY.hex()) == KEY
    assert load_signing_key(KEY.hex().upper()) == KEY
    assert load_signing_key(str(raw)) == KEY == load_signing_key(str(hexed)) == load_signing_key(KEY)
    for spec in (str(bad), str(tmp_path / "missing"), "abc", b"x" * 31):
        with pytest.raises(ConfigError):
            load_signing_key(spec)
    with pytest.raises(ConfigError, match="link id"):
        MavlinkWindCovSink("udpout:127.0.0.1:9", signing_key=KEY, link_id=256)


def test_signing_key_in_config_file_is_relative_to_it(tmp_path: Path) -> None:
    (tmp_path / "etc").mkdir()
    (tmp_path / "etc" / "wind.key").write_bytes(KEY)
    cfg_path = tmp_path / "etc" / "onboard.toml"
    cfg_path.write_text('[output]\nwind_cov = "udpout:127.0.0.1:14550"\n'
                        'wind_cov_signing_key = "wind.key"\nwind_cov_link_id = 4\n')
    o = load_config(cfg_path).output
    assert o.wind_cov_signing_key == str(tmp_path / "etc" / "wind.key") and o.wind_cov_link_id == 4
    cfg_path.write_text(f'[output]\nwind_cov_signing_key = "{KEY.hex()}"\n')
    assert load_config(cfg_path).output.wind_cov_signing_key == KEY.hex()  # hex kept as is
    cfg_path.write_text("[output]\nwind_cov_link_id = 300\n")
    with pytest.raises(ConfigError, match="wind_cov_link_id"):
        load_config(cfg_path)


# ------------------------------------------------------------------ pymavlink on loopback
def _mavutil() -> Any:
    from pymavlink import mavutil

    # mavutil reads MAVLINK20 only in set_dialect, to pick the v20 (not v10) dialect package;
    # the connections made afterwards frame with that module. So the variable is set for that
    # call alone, and monkeypatch removes it again at once (no leak into other tests).
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MAVLINK20", "1")
        mavutil.set_dialect("common")
    assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    return mavutil


class Receiver:
    """A pymavlink mavutil ``udpin`` connection on a free loopback port, read in a thread."""

    def __init__(self, signing_key: bytes | None = None) -> None:
        mavutil = _mavutil()
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        if signing_key is not None:
            # No allow_unsigned_callback: unsigned frames (and bad signatures) are rejected.
            self.conn.setup_signing(signing_key, sign_outgoing=False, allow_unsigned_callback=None)
        self.port = int(self.conn.port.getsockname()[1])
        self.wind: list[Any] = []
        self.bad = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "WIND_COV":
                self.wind.append(m)
            elif m.get_type() == "BAD_DATA":
                self.bad += 1

    def stop(self) -> None:
        # Drain what is queued, then stop.
        while True:
            n = len(self.wind) + self.bad
            self._stop.wait(0.5)
            if len(self.wind) + self.bad == n:
                break
        self._stop.set()
        self._thread.join(5)
        self.conn.close()


def _replay(log: Path, gain_path: Path, out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """`replay`, the convergence gate off: a 4 s flight does not converge from the 10 m/s wind
    prior, and these tests are about WIND_COV's delivery (the gate: test_convergence.py)."""
    return subprocess.run([sys.executable, "-m", "onboard", "replay", str(log), "--gain", str(gain_path),
                           "--out", str(out), "--no-convergence-gate", *args],
                          cwd=REPO, capture_output=True, text=True, timeout=120)


def _valid_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [r for r in csv.DictReader(f) if r["valid"] == "1"]


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory: pytest.TempPathFactory, gain: GainFile) -> Path:
    """4 s straight flight (tests/onboard/test_pipeline.py): about 200 rows, most valid."""
    log = tmp_path_factory.mktemp("wind_cov") / "f.tlog"
    make_flight(gain, 4.0, turn=(10.0, 11.0)).write_tlog(log)
    return log


@pytest.mark.network
@pytest.mark.parametrize("ids", [(), ("--wind-cov-sysid", "42", "--wind-cov-compid", "158")],
                         ids=["default-ids", "configured-ids"])
def test_replay_wind_cov_reaches_a_mavutil_receiver(ids: tuple[str, ...], flight_log: Path,
                                                    nominal_gain_path: Path, tmp_path: Path) -> None:
    """`replay LOG --wind-cov udpout:...`: one WIND_COV per valid CSV row, in order, with the
    row's wind, from sysid/compid 1/191 by default or as configured."""
    rx = Receiver()
    try:
        r = _replay(flight_log, nominal_gain_path, tmp_path / "e.csv",
                    "--wind-cov", f"udpout:127.0.0.1:{rx.port}", "--summary-json", str(tmp_path / "s.json"),
                    *ids)
    finally:
        rx.stop()
    assert r.returncode == 0, r.stderr
    rows = _valid_rows(tmp_path / "e.csv")
    assert len(rows) > 100
    want_ids = (42, 158) if ids else (1, 191)
    # time_usec is the autopilot's time (µs since boot): CSV time + the first sample's boot time.
    boot0_s = json.loads((tmp_path / "s.json").read_text())["estimator"]["first_sample_boot_s"]
    assert boot0_s == pytest.approx(100.0)  # make_flight's boot_s
    assert len(rx.wind) == len(rows)
    for k, (m, row) in enumerate(zip(rx.wind, rows)):
        assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (*want_ids, k % 256)
        assert abs(m.time_usec - (float(row["time_s"]) + boot0_s) * 1e6) <= 1.0
        assert (m.wind_x, m.wind_y, m.wind_z) == tuple(pytest.approx(float(row[c]), **F32)
                                                       for c in ("wind_n", "wind_e", "wind_d"))
        # The total 1-σ (issue #14): vertical sqrt(var_total_d); horizontal the worst direction's,
        # between the larger axis's σ and sqrt of the sum; var_horiz the turbulence σ (finite).
        vn, ve, vd = (float(row[f"var_total_{c}"]) for c in "ned")
        assert m.vert_accuracy == pytest.approx(math.sqrt(vd), **F32)
        assert math.sqrt(max(vn, ve)) * (1 - 1e-6) <= m.horiz_accuracy <= math.sqrt(vn + ve) * (1 + 1e-6)
        assert math.isfinite(m.var_horiz) and math.isfinite(m.var_vert)


@pytest.mark.network
def test_signed_wind_cov_accepted_by_a_signing_receiver_unsigned_rejected(
        flight_log: Path, nominal_gain_path: Path, tmp_path: Path) -> None:
    """A pymavlink receiver with the same key and no unsigned callback accepts every signed
    frame (good signatures, our link id) and rejects every frame of an unsigned stream."""
    keyfile = tmp_path / "wind.key"
    keyfile.write_text(KEY.hex() + "\n")
    signed_rx = Receiver(signing_key=KEY)
    try:
        r = _replay(flight_log, nominal_gain_path, tmp_path / "s.csv",
                    "--wind-cov", f"udpout:127.0.0.1:{signed_rx.port}",
                    "--wind-cov-signing-key", str(keyfile), "--wind-cov-link-id", "5")
    finally:
        signed_rx.stop()
    assert r.returncode == 0, r.stderr
    n_valid = len(_valid_rows(tmp_path / "s.csv"))
    sig = signed_rx.conn.mav.signing
    assert len(signed_rx.wind) == n_valid > 100 and signed_rx.bad == 0
    assert sig.goodsig_count == n_valid and sig.badsig_count == 0
    assert all(m._signed and m._link_id == 5 for m in signed_rx.wind)

    strict_rx = Receiver(signing_key=KEY)
    try:
        r = _replay(flight_log, nominal_gain_path, tmp_path / "u.csv",
                    "--wind-cov", f"udpout:127.0.0.1:{strict_rx.port}")
    finally:
        strict_rx.stop()
    assert r.returncode == 0, r.stderr
    assert strict_rx.wind == [] and strict_rx.bad == n_valid


def test_bad_signing_key_is_a_one_line_error(flight_log: Path, nominal_gain_path: Path,
                                             tmp_path: Path) -> None:
    r = _replay(flight_log, nominal_gain_path, tmp_path / "e.csv", "--wind-cov", "udpout:127.0.0.1:9",
                "--wind-cov-signing-key", str(tmp_path / "nokey"))
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "signing key" in lines[0], r.stderr
    assert not (tmp_path / "e.csv").exists()  # checked before any output is opened


# ------------------------------------------------------------------ wind_alt (issue #17 item 12)
def test_wind_alt_is_the_global_position_altitude(box120_tlog: Path) -> None:
    """Attack: WIND_COV wind_alt was NaN on every frame although GLOBAL_POSITION_INT gives the
    altitude (EstimateRow.alt_msl_m was never set). Records of a sitl tlog fed one by one (as a
    live link delivers them: GLOBAL_POSITION_INT records built) give valid rows whose
    alt_msl_m is GLOBAL_POSITION_INT.alt (mm -> m, pymavlink's decode of the same log) of the
    step: within 0.5 m (sitl's GLOBAL_POSITION_INT and LOCAL_POSITION_NED come from one
    estimate; between their samples (<= 33 ms) the aircraft climbs < 0.2 m at its < 5 m/s)."""
    from pymavlink import mavutil

    from onboard.cli import load_gain
    from onboard.estimator import Estimator
    from onboard.sources.tlog import read_tlog

    log = box120_tlog  # a 120 s sitl tlog (tests/conftest.py)
    est = Estimator(load_gain(None))
    rows = []
    for item in read_tlog(log):
        rows.extend(est.feed(item))
        if len(rows) >= 2000:
            break
    valid = [r for r in rows if r.valid]
    assert len(valid) > 500
    gpi: list[tuple[float, float]] = []  # (time_boot_s, alt m) from pymavlink
    m = mavutil.mavlink_connection(str(log), dialect="common")
    while (msg := m.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        gpi.append((msg.time_boot_ms * 1e-3, msg.alt * 1e-3))
        if len(gpi) > 3000:
            break
    times = np.array([t for t, _ in gpi])
    alts = np.array([a for _, a in gpi])
    for r in valid[:: max(1, len(valid) // 50)]:
        assert r.alt_msl_m is not None and r.time_usec is not None
        t = r.time_usec * 1e-6
        i = int(np.argmin(np.abs(times - t)))
        assert abs(times[i] - t) < 0.03
        assert r.alt_msl_m == pytest.approx(alts[i], abs=0.5)
        assert wind_cov_arguments(r)["wind_alt_msl_m"] == r.alt_msl_m


def test_replay_rows_carry_no_altitude_and_build_no_global_position(flight_log: Path) -> None:
    """The replay's cost: without a WIND_COV sink GLOBAL_POSITION_INT stays count-only
    (onboard.pipeline COUNT_ONLY_MESSAGES), so such a replay's rows keep alt_msl_m None."""
    from onboard.pipeline import COUNT_ONLY_MESSAGES, PipelineConfig

    assert "GLOBAL_POSITION_INT" in COUNT_ONLY_MESSAGES
    assert PipelineConfig().replay_builds == frozenset()


@pytest.mark.network
def test_replay_with_wind_cov_fills_wind_alt(box120_tlog: Path, tmp_path: Path) -> None:
    """`replay LOG --wind-cov udpout:...` builds GLOBAL_POSITION_INT (PipelineConfig.
    replay_builds), so its WIND_COV carry the altitude too: each frame's wind_alt is the
    GLOBAL_POSITION_INT altitude (mm -> m, pymavlink's decode of the same log) nearest its
    time_usec, within 0.5 m (the bound of test_wind_alt_is_the_global_position_altitude)."""
    from pymavlink import mavutil

    rx = Receiver()
    try:
        r = subprocess.run([sys.executable, "-m", "onboard", "replay", str(box120_tlog), "--out",
                            str(tmp_path / "e.csv"), "--wind-cov", f"udpout:127.0.0.1:{rx.port}"],
                           cwd=REPO, capture_output=True, text=True, timeout=120)
    finally:
        rx.stop()
    assert r.returncode == 0, r.stderr
    assert len(rx.wind) == len(_valid_rows(tmp_path / "e.csv")) > 500
    gpi: list[tuple[float, float]] = []
    m = mavutil.mavlink_connection(str(box120_tlog), dialect="common")
    while (msg := m.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        gpi.append((msg.time_boot_ms * 1e-3, msg.alt * 1e-3))
    times = np.array([t for t, _ in gpi])
    alts = np.array([a for _, a in gpi])
    for w in rx.wind[:: max(1, len(rx.wind) // 50)]:
        i = int(np.argmin(np.abs(times - w.time_usec * 1e-6)))
        assert abs(times[i] - w.time_usec * 1e-6) < 0.03
        assert w.wind_alt == pytest.approx(alts[i], abs=0.5)


# ------------------------------------------------------------------ the socket (issue #17 item 4)
def test_wind_cov_socket_binds_to_the_routed_local_address_and_ignores_input() -> None:
    """Attack: the WIND_COV socket was bound to 0.0.0.0 on an ephemeral port (a sendto on an
    unbound UDP socket), so anyone who could reach the host could send to it. Now it is
    connected to the destination: bound to the local address the route to the destination
    uses (127.0.0.1 for a loopback destination, getsockname), never the wildcard, and the
    kernel delivers it nothing from other peers; the sink never reads."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as dest:
        dest.bind(("127.0.0.1", 0))
        with MavlinkWindCovSink(f"udpout:127.0.0.1:{dest.getsockname()[1]}") as sink:
            sink.write(EstimateRow.from_cov(1.0, [1.0, 2.0, 0.0], np.eye(3) * 0.01, True))
            host, port = sink._sock.getsockname()[:2]
            assert host == "127.0.0.1" and port != 0
            dest.settimeout(2.0)
            assert _decode(dest.recv(1024))[0].get_type() == "WIND_COV"
            hb = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1).heartbeat_encode(
                mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as third:
                third.sendto(hb.pack(mavlink2.MAVLink(None, srcSystem=9)), (host, port))
            sink._sock.settimeout(0.2)
            with pytest.raises((TimeoutError, BlockingIOError, socket.timeout)):
                sink._sock.recv(1024)  # the third party's datagram was not delivered
