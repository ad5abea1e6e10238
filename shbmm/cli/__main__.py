"""``python -m shbmm.cli``: the same as the ``shbmm`` command."""

import sys

from shbmm.cli import main

sys.exit(main())
