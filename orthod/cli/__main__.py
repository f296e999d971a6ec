"""``python -m orthod.cli``: the same command line as the ``orthod`` script."""

import sys

from orthod.cli.main import main

sys.exit(main())
