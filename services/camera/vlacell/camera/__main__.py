"""``python -m vlacell.camera``: the camera service on its own (the same as ``vlacell camera``, without the tools layer)."""

import sys

from vlacell.camera.main import main

sys.exit(main(sys.argv[1:]))
