"""``python -m server`` runs the ``amr-console`` CLI."""

import sys

from server.cli.main import main

sys.exit(main())
