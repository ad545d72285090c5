"""``python -m mission.cli``: the ``patrol`` command."""

import sys

from mission.cli import main

sys.exit(main())
