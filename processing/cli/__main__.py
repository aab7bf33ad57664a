"""``python -m processing.cli ...``: the same as ``carbody ...``."""

import sys

from processing.cli import main

sys.exit(main())
