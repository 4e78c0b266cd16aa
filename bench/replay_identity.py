#!/usr/bin/env python3
"""Behaviour-unchanged check for refactors: replay a fixed set of logs and compare the outputs.

  python bench/replay_identity.py save DIR [--logs LOG ...]     # before the change
  python bench/replay_identity.py compare DIR                   # after it

`save` replays every log with `python -m onboard replay LOG --out .. --jsonl .. --summary-json ..`
(the shipped default gain, the default config) and keeps the three outputs with a manifest.
Without --logs it takes the five real logs of ../shared/data/real and every *.tlog of DIR/logs
(put the 600 s and 120 s sitl tlogs and a demo flight's tlog there first; `sitl fly` makes them).

`compare` replays the same logs with the code as it is now and prints, per log, whether the CSV,
JSON lines and summary (less its wall time and output paths) are byte-identical, else the
largest numeric difference of the CSV and JSON-lines fields. Exit 0 when every log is byte-identical or within
--tol (default 1e-12) with the same non-numeric fields, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REAL = ROOT.parent / "shared" / "data" / "real"
OUTPUTS = ("csv", "jsonl", "summary.json")


def _replay(log: Path, out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable, "-m", "onboard", "replay", str(log),
        "--out", str(out / "csv"), "--jsonl", str(out / "jsonl"),
        "--summary-json", str(out / "summary.json"),
    ]  # fmt: skip
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    (out / "stderr").write_text(p.stderr)
    return p.returncode


def _default_logs(d: Path) -> list[Path]:
    logs = sorted((d / "logs").glob("*.tlog")) if (d / "logs").is_dir() else []
    if REAL.is_dir():
        logs += sorted(p for p in REAL.iterdir() if p.suffix in (".tlog", ".ulg"))
    return logs


def _numbers(text: str) -> list[object]:
    """The fields of every CSV / JSON-lines line, numbers as floats."""
    out: list[object] = []
    for line in text.splitlines():
        if line.startswith("{"):
            _flatten(json.loads(line), out)
        else:
            for f in line.split(","):
                try:
                    out.append(float(f))
                except ValueError:
                    out.append(f)
    return out


def _flatten(v: object, out: list[object]) -> None:
    if isinstance(v, dict):
        for k in v:
            out.append(k)
            _flatten(v[k], out)
    elif isinstance(v, list):
        for x in v:
            _flatten(x, out)
    elif isinstance(v, bool) or v is None or isinstance(v, str):
        out.append(v)
    else:
        out.append(float(v))  # type: ignore[arg-type]


def _max_diff(a: str, b: str) -> float:
    fa, fb = _numbers(a), _numbers(b)
    if len(fa) != len(fb):
        return math.inf
    worst = 0.0
    for x, y in zip(fa, fb):
        if isinstance(x, float) and isinstance(y, float):
            if math.isnan(x) and math.isnan(y):
                continue
            worst = max(worst, abs(x - y))
        elif x != y:
            return math.inf
    return worst


def _normalized_summary(text: str, out: Path) -> str:
    if not text:
        return text
    s = json.loads(text.replace(str(out), "OUT"))
    s.pop("elapsed_s", None)
    return json.dumps(s, sort_keys=True)


def save(d: Path, logs: list[Path]) -> int:
    manifest = []
    for i, log in enumerate(logs):
        rc = _replay(log, d / f"run{i}")
        manifest.append({"log": str(log.resolve()), "dir": f"run{i}", "rc": rc})
        print(f"saved {log.name}: exit {rc}")
    (d / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return 0


def compare(d: Path, tol: float, tag: str) -> int:
    manifest = json.loads((d / "manifest.json").read_text())
    bad = 0
    for m in manifest:
        log = Path(m["log"])
        new = d / f"{m['dir']}.now-{tag}"
        rc = _replay(log, new)
        parts = []
        ok = rc == m["rc"]
        if not ok:
            parts.append(f"exit {m['rc']} -> {rc}")
        for name in OUTPUTS:
            a_p, b_p = d / m["dir"] / name, new / name
            a = a_p.read_text() if a_p.exists() else ""
            b = b_p.read_text() if b_p.exists() else ""
            if name == "summary.json":  # the run's own: its wall time and output paths
                a, b = _normalized_summary(a, d / m["dir"]), _normalized_summary(b, new)
            if a == b:
                parts.append(f"{name} identical")
                continue
            diff = _max_diff(a, b) if name != "summary.json" else math.inf
            parts.append(f"{name} max|d| {diff:.2g}")
            ok = ok and diff <= tol
        bad += not ok
        print(f"{'OK  ' if ok else 'DIFF'} {log.name}: {'; '.join(parts)}")
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("save", "compare"))
    ap.add_argument("dir", type=Path)
    ap.add_argument("--logs", nargs="*", type=Path, help="logs to replay (default: see the docstring)")
    ap.add_argument("--tol", type=float, default=1e-12, help="largest numeric difference accepted")
    ap.add_argument("--tag", default="now",
                    help="compare: name the fresh outputs DIR/runN.now-TAG (several checkers at once)")
    a = ap.parse_args()
    a.dir.mkdir(parents=True, exist_ok=True)
    if a.mode == "save":
        return save(a.dir, a.logs or _default_logs(a.dir))
    return compare(a.dir, a.tol, a.tag)


if __name__ == "__main__":
    sys.exit(main())
