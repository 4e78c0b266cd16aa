"""``python -m onboard``: see :mod:`onboard.cli`."""

import os
import sys

# The runtime is single-threaded by design: the filter step is one small matrix-vector product
# (150 states), which BLAS threads do not speed up, while starting them costs CPU at import
# (~0.25 s measured on the 2-core CI machine) and adds jitter beside the autopilot link on a
# companion computer. Set before numpy is imported; a value the user set wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from onboard.cli import main  # noqa: E402  (after the thread settings)

if __name__ == "__main__":
    sys.exit(main())
