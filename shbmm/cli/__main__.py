"""``python -m shbmm.cli``: the ``shbmm`` command of this checkout (without installing it)."""

import sys

from shbmm.cli import main

if __name__ == "__main__":
    sys.exit(main())
