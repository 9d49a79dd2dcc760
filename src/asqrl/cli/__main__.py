"""``python -m asqrl.cli``: the ``asq`` command."""

import sys

from . import main

sys.exit(main())
