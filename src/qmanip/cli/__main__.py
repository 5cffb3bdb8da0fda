"""``python -m qmanip.cli``."""

import sys

from qmanip.cli.app import main

sys.exit(main())
