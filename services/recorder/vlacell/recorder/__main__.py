"""``python -m vlacell.recorder``: the recorder service on its own (the same as ``vlacell recorder``, without the tools layer)."""

import sys

from vlacell.recorder.main import main

sys.exit(main(sys.argv[1:]))
