#!/usr/bin/env python3
"""Fuzz bench (issue #7 item 1): >= 100 000 inputs through the sans-I/O MAVLink decoder and the
tlog / ULog readers; counts escaped exceptions, hangs (a SIGALRM time bound per input), records
with non-finite or absurd values, and inputs rejected by kind. Generators and harness:
tests/reliability/fuzzlib.py (the CI sample is tests/reliability/test_fuzz.py).

Inputs:
* decoder: --decoder N inputs, round-robin over the kinds random, bitflip, bad_crc, truncated,
  overlong, unknown_id, signed_no_key, signed_wrong_key, absurd_values, mixed; each fed in
  chunks of a random size (1..511 bytes);
* tlog: --tlog N mutants (bit flips, truncation, deleted / duplicated / random blocks, corrupt
  timestamps) of 8..64 kB windows of the real tlogs in ../shared/data/real/ (when present) and
  of a 30-s sitl tlog made here;
* ULog: --ulog N mutants of the real ULogs (when present; pyulog needed).

    python bench/fuzz.py [--decoder 100000] [--tlog 2000] [--ulog 60] [--seed 0] [--json FILE]

Exit status 0 when nothing escaped, nothing hung and no bad record came out; 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from tests.reliability.fuzzlib import (  # noqa: E402
    DECODER_KINDS,
    FILE_MUTATIONS,
    FramePool,
    Tally,
    decoder_input,
    mutate,
    run_decoder,
    run_tlog,
    run_ulog,
    scratch_dir,
)

REAL = (REPO / ".." / "shared" / "data" / "real").resolve()


def sitl_tlog(path: Path) -> Path:
    from sitl.scenario import FlightConfig, fly

    fly(FlightConfig(scenario="passes", seed=5, duration_s=30.0, turbulence="moderate", tlog_path=str(path)))
    return path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--decoder", type=int, default=100_000)
    p.add_argument("--tlog", type=int, default=2000)
    p.add_argument("--ulog", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="write the counts as JSON here")
    a = p.parse_args()
    rng = np.random.default_rng(a.seed)
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    t_start = time.perf_counter()
    results: dict[str, dict[str, object]] = {}

    # -- decoder
    pool = FramePool(rng)
    per_kind = {k: Tally() for k in DECODER_KINDS}
    t0 = time.perf_counter()
    for i in range(a.decoder):
        kind = DECODER_KINDS[i % len(DECODER_KINDS)]
        data, dec = decoder_input(kind, rng, pool)
        per_kind[kind].add(run_decoder(data, dec, int(rng.integers(1, 512))), f"decoder/{kind}#{i}")
        if (i + 1) % 10000 == 0:
            print(f"fuzz: decoder {i + 1}/{a.decoder} ({time.perf_counter() - t0:.0f} s)", flush=True)
    for k, t in per_kind.items():
        results[f"decoder/{k}"] = t.__dict__

    # -- tlog
    sources: list[tuple[str, bytes]] = []
    tmp = Path(tempfile.mkdtemp(prefix="fuzz_", dir=scratch_dir()))
    sources.append(("sitl", sitl_tlog(tmp / "sitl.tlog").read_bytes()))
    if REAL.is_dir():
        for f in sorted(REAL.glob("*.tlog")):
            sources.append((f.name, f.read_bytes()))
    tl = Tally()
    path = tmp / "mutant.tlog"
    for i in range(a.tlog):
        name, data = sources[i % len(sources)]
        w = int(rng.integers(8 << 10, 64 << 10))
        off = int(rng.integers(0, max(len(data) - w, 1)))
        kind = FILE_MUTATIONS[int(rng.integers(len(FILE_MUTATIONS)))]
        path.write_bytes(mutate(data[off : off + w], kind, rng))
        tl.add(run_tlog(path), f"tlog/{name}@{off}+{w}/{kind}")
    results["tlog"] = tl.__dict__

    # -- ULog
    ul = Tally()
    ulogs = sorted(REAL.glob("*.ulg")) if REAL.is_dir() else []
    try:
        import pyulog  # noqa: F401
    except ImportError:
        ulogs = []
    if ulogs:
        udata = [(f.name, f.read_bytes()) for f in ulogs]
        upath = tmp / "mutant.ulg"
        for i in range(a.ulog):
            name, data = udata[i % len(udata)]
            kind = FILE_MUTATIONS[int(rng.integers(len(FILE_MUTATIONS) - 1))]  # no tlog timestamps
            upath.write_bytes(mutate(data, kind, rng))
            ul.add(run_ulog(upath), f"ulog/{name}/{kind}")
    results["ulog"] = ul.__dict__
    for f in tmp.iterdir():
        f.unlink()
    tmp.rmdir()

    total = {k: sum(int(r[k]) for r in results.values())  # type: ignore[call-overload]
             for k in ("inputs", "escaped", "hangs", "bad_records", "log_errors", "records")}
    elapsed = time.perf_counter() - t_start
    report = {"date": started, "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpus, "
              f"Python {platform.python_version()}", "seed": a.seed, "elapsed_s": round(elapsed, 1),
              "total": total, "by_source": results}  # fmt: skip
    print(f"fuzz: {total['inputs']} inputs in {elapsed:.0f} s: escaped {total['escaped']}, hangs "
          f"{total['hangs']}, bad records {total['bad_records']}, log errors (one line, expected) "
          f"{total['log_errors']}, records decoded {total['records']}")
    print(f"{'source':28s} {'inputs':>7s} {'esc':>4s} {'hang':>4s} {'bad':>4s} {'max s':>6s}  "
          "inputs rejected by kind")
    for k, r in results.items():
        rej = ", ".join(f"{n} {v}" for n, v in sorted(r["inputs_rejected_by"].items()))  # type: ignore[attr-defined]
        print(f"{k:28s} {r['inputs']:7d} {r['escaped']:4d} {r['hangs']:4d} {r['bad_records']:4d} "
              f"{r['max_seconds']:6.2f}  {rej}")
        for ex in r["examples"]:  # type: ignore[attr-defined]
            print(f"    example: {ex}")
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=2) + "\n")
    bad = total["escaped"] + total["hangs"] + total["bad_records"]
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
