"""``python -m dynadepth_core`` is the ``dynadepth`` CLI."""

import sys

from dynadepth_core.cli.main import main

sys.exit(main())
