"""``python -m vlacell.recorder``: the recorder service alone (as ``vlacell recorder``, without the tools layer)."""

import sys

from vlacell.recorder.main import main

sys.exit(main(sys.argv[1:]))
