"""``python -m berthil`` is the same as the ``berthil`` command."""

import sys

from berthil.cli.main import main

sys.exit(main())
