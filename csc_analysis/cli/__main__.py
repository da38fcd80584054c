"""``python -m csc_analysis.cli``: the same as the ``csc`` command."""

import sys

from . import main

sys.exit(main())
