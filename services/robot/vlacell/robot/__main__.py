"""``python -m vlacell.robot``: the robot service on its own (the same as ``vlacell robot``, without the tools layer)."""

import sys

from vlacell.robot.main import main

sys.exit(main(sys.argv[1:]))
