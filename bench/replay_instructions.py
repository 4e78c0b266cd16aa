"""Instructions a tlog replay executes, counted by valgrind: a figure this shared VM cannot move.

The replay benchmark (``bench_onboard.py``) reports CPU time, which on a shared VM changes by
up to 2.5x within minutes; the instruction count of the same work does not (to ~0.1 %). This
runs, under ``valgrind --tool=cachegrind --cache-sim=no``, the columnar replay of a tlog
(decode, estimator, CSV rows to a temporary file) and the same interpreter with the same
imports and gain file but no replay, and prints the difference: the replay's instructions,
per filter step. With ``--tree`` (another checkout, e.g. a ``git worktree`` of the base
commit) it counts that tree's replay too, for a before/after ratio.

Needs valgrind (not a project dependency; the script says so and exits 2 without it). Under
valgrind Python runs ~25x slower: use a short tlog (``python -m sitl fly --scenario passes
--duration 120 --tlog F``: ~1 min per tree).

  python bench/replay_instructions.py --tlog F [--tree DIR]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

_REPLAY = """
import sys
from onboard.cli import load_gain
from onboard.estimator import Estimator
from onboard.fastpath.columns import ColumnBatch
from onboard.pipeline import COUNT_ONLY_MESSAGES
from onboard.sinks.csv_sink import CsvSink
from onboard.sources.tlog import read_tlog
gain = load_gain(None)
if sys.argv[1] == "replay":
    est, sink = Estimator(gain), CsvSink(sys.argv[3])
    for b in read_tlog(sys.argv[2]).replay_batches(4096, COUNT_ONLY_MESSAGES, columns=True):
        if type(b) is not ColumnBatch:
            for it in b.items:
                sink.write_many(est.feed(it))
        elif est.feed_columns(b, sink.write_many) is None:
            for it in b.records():
                sink.write_many(est.feed(it))
    sink.close()
    print(est.counters.steps, file=sys.stderr)
"""


def _count(tree: Path, what: str, tlog: Path, out: Path) -> tuple[int, int]:
    """(instructions, filter steps) of one run of _REPLAY in ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.run(
        ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null",
         sys.executable, "-c", _REPLAY, what, str(tlog), str(out)],
        capture_output=True, text=True, cwd=tree, env=env,
    )  # fmt: skip
    m = re.search(r"I\s+refs:\s+([\d,]+)", p.stderr)
    if p.returncode != 0 or m is None:
        raise SystemExit(f"replay_instructions: valgrind run failed in {tree}: {p.stderr.strip()[-300:]}")
    steps = re.findall(r"^(\d+)$", p.stderr, flags=re.M)
    return int(m.group(1).replace(",", "")), int(steps[-1]) if steps else 0


def replay_instructions(tree: Path, tlog: Path) -> tuple[int, int]:
    """(instructions of the replay alone, filter steps) in ``tree``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "e.csv"
        base, _ = _count(tree, "imports", tlog, out)
        total, steps = _count(tree, "replay", tlog, out)
    return total - base, steps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tlog", type=Path, required=True, help="the tlog to replay (a short one: see above)")
    ap.add_argument("--tree", type=Path, help="another checkout to count too (before/after)")
    args = ap.parse_args()
    if shutil.which("valgrind") is None:
        print("replay_instructions: needs valgrind (apt install valgrind)", file=sys.stderr)
        return 2
    if not args.tlog.is_file():
        print(f"replay_instructions: no such tlog: {args.tlog}", file=sys.stderr)
        return 2
    here = Path(__file__).resolve().parents[1]
    trees = [here] + ([args.tree.resolve()] if args.tree else [])
    counts = {}
    for tree in trees:
        n, steps = replay_instructions(tree, args.tlog)
        counts[tree] = n
        per_step = n / max(steps, 1) / 1e3
        print(f"{tree}: {n / 1e6:.0f} M instructions, {steps} steps, {per_step:.0f} k per step")
    if args.tree:
        print(f"this tree / {args.tree}: {counts[here] / counts[trees[1]]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
