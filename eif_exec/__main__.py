"""``python -m eif_exec``: the ``eif-exec`` command."""

import sys

from eif_exec.app.cli import main

sys.exit(main())
