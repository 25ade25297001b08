"""``python -m metacut`` runs the command-line interface."""

import sys

from metacut.cli import main

sys.exit(main())
