#!/usr/bin/env python3
"""One-command entry for a fresh machine: `python3 run.py demo` or `python3 run.py test`.

It needs nothing but python3. On first use it creates `.venv/` beside this file and installs
windgpc with every extra into it (editable), then runs the command inside that environment.

  python3 run.py demo [ARGS...]   end-to-end demo (see README)
  python3 run.py test [PYTEST ARGS...]   the test suite (what CI runs)
  python3 run.py lint             ruff + mypy
  python3 run.py shell CMD...     run any command inside the venv
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
STAMP = VENV / ".windgpc-installed"


def _spec_hash() -> str:
    return hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()


def ensure_env() -> None:
    if not PY.exists():
        print(f"run.py: creating {VENV} ...", flush=True)
        venv.EnvBuilder(with_pip=True, clear=False).create(VENV)
    if not STAMP.exists() or STAMP.read_text().strip() != _spec_hash():
        print("run.py: installing windgpc[dev] into .venv (first run only) ...", flush=True)
        subprocess.check_call(
            [
                str(PY),
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "-e",
                f"{ROOT}[dev]",
            ]
        )
        STAMP.write_text(_spec_hash())


def main(argv: list[str]) -> int:
    if not argv or argv[0] in {"-h", "--help", "help"}:
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    ensure_env()
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    # One BLAS thread per process unless the user says otherwise: the synthesis and the Monte
    # Carlo run their own processes, and OpenBLAS threads spinning against each other on a
    # 2-core machine made a 1 s synthesis take 26 s.
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    if cmd == "demo":
        args = [str(PY), "-m", "sitl", "demo", *rest]
    elif cmd == "test":
        args = [str(PY), "-m", "pytest", *rest]
    elif cmd == "lint":
        rc = subprocess.call([str(BIN / "ruff"), "check", "."], cwd=ROOT, env=env)
        return rc or subprocess.call([str(BIN / "mypy")], cwd=ROOT, env=env)
    elif cmd == "shell":
        args = [str(BIN / rest[0]) if (BIN / rest[0]).exists() else rest[0], *rest[1:]]
    else:
        print(f"run.py: unknown command {cmd!r} (demo, test, lint, shell)", file=sys.stderr)
        return 2
    return subprocess.call(args, cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
