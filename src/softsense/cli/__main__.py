"""``python -m softsense.cli ARGS`` runs ``softsense ARGS``."""

import sys

from . import main

sys.exit(main())
