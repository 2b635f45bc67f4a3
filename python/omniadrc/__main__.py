"""``python -m omniadrc``: the same program as the ``omniadrc`` console script."""

import sys

from omniadrc.cli import main

sys.exit(main())
