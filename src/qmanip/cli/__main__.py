"""``python -m qmanip.cli``."""

import sys

from qmanip.cli.commands import main

sys.exit(main())
