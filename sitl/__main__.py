"""Entry point: `python -m sitl fly|demo ...` (see sitl/cli.py)."""

from __future__ import annotations

import sys

from sitl.cli import main

if __name__ == "__main__":
    sys.exit(main())
