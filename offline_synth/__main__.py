"""`python -m offline_synth` entry point."""

import sys

from offline_synth.cli import main

sys.exit(main())
