"""``python -m shbmm.cli``: the ``shbmm`` command of this checkout (without installing it)."""

import sys

from shbmm.cli import main

sys.exit(main())
