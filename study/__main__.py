"""`python -m study` entry point."""

import os
import sys

# The dense Riccati/Schur work of a 150-state synthesis is 3-30x slower with OpenBLAS's threads
# fighting over two cores than on one thread (measured on the CI machine class); users can
# still set OPENBLAS_NUM_THREADS themselves for the big cases.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from study.cli import main

sys.exit(main())
