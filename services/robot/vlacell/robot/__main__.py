"""``python -m vlacell.robot``: the robot service alone (as ``vlacell robot``, without the tools layer)."""

import sys

from vlacell.robot.main import main

sys.exit(main(sys.argv[1:]))
