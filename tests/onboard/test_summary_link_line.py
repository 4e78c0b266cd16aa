"""Issue #17: the text summary's line of other senders and link-trust counters
(onboard.summary.format_summary), from a replay's summary and from made-up summaries."""

from __future__ import annotations

from pathlib import Path

import pytest

from onboard.summary import format_summary

_BASE = {"mode": "live", "input": "udpin", "stopped_by": "signal", "elapsed_s": 1.0, "rows_written": 0,
         "rows_valid": 0, "rows_invalid": 0, "records_in": 0, "estimator": {}, "drops": {}}


def _line(s: dict) -> list[str]:
    return [ln for ln in format_summary(s).splitlines() if "other systems on the link" in ln]


def test_the_line_names_other_senders_and_non_zero_counters() -> None:
    s = dict(_BASE, link_outage_rows=7, source={
        "senders": {"target": "1:1", "locked": True, "others": {
            "2:1": {"frames": 51, "records": 51}, "255:190": {"frames": 261, "records": 261}}},
        "decoder": {"other_sender": 312, "out_of_sequence": 4, "unsigned_rejected": 0, "bad_signature": 2},
        "foreign_datagrams": 1})
    assert _line(s) == ["  other systems on the link: 2:1 (51 frames), 255:190 (261 frames); "
                        "out_of_sequence 4, other_sender 312, bad_signature 2, foreign_datagrams 1, "
                        "link_outage_rows 7"]


def test_no_line_when_there_is_nothing_to_say() -> None:
    s = dict(_BASE, link_outage_rows=0, source={"senders": {"target": "1:1", "locked": True, "others": {}},
                                                "decoder": {"other_sender": 0, "out_of_sequence": 0}})
    assert _line(s) == []
    s["source"]["decoder"]["unsigned_rejected"] = 3  # type: ignore[index]
    assert _line(s) == ["  other systems on the link: none; unsigned_rejected 3"]


def test_a_replay_with_a_gcs_on_the_link(real_data_dir: Path, tmp_path: Path) -> None:
    """The alfa log carries a GCS at 255:190: the CLI's summary JSON counts its frames, and the
    text summary on stderr names it with that count."""
    import json
    import subprocess
    import sys

    log = real_data_dir / "alfa_carbonZ_2018-07-18-15-53-31_engine_failure.tlog"
    if not log.exists():
        pytest.skip("alfa log not present")
    out = tmp_path / "s.json"
    cmd = [sys.executable, "-m", "onboard", "replay", str(log), "--out", str(tmp_path / "r.csv"),
           "--summary-json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out.read_text())
    n = summary["source"]["senders"]["others"]["255:190"]["frames"]
    assert n > 0 and summary["source"]["decoder"]["other_sender"] == n
    want = f"  other systems on the link: 255:190 ({n} frames); other_sender {n}"
    assert _line(summary) == [want]
    assert want in proc.stderr.splitlines()
