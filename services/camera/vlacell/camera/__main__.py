"""``python -m vlacell.camera``: the camera service alone (as ``vlacell camera``, without the tools layer)."""

import sys

from vlacell.camera.main import main

sys.exit(main(sys.argv[1:]))
