"""``python -m promplan`` runs the command line."""

import sys

from promplan.clients.cli import main

sys.exit(main())
