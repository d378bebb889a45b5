"""``python -m server`` runs the ``amr-console`` CLI."""

import sys

from server.cli import main

sys.exit(main())
