"""``python -m atmos`` runs the command line."""

import sys

from ._app._cli import main

sys.exit(main())
