"""``python -m rig.cli`` is the ``rig`` command."""

import sys

from rig.cli.program import main

sys.exit(main())
