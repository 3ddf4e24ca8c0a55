"""``python -m harvestd.cli``: the same as the ``harvestd`` command."""

import sys

from harvestd.cli import main

sys.exit(main())
