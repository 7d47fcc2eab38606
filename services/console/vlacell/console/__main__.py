"""``python -m vlacell.console``: the console service alone (as ``vlacell console``, without the tools layer)."""

import sys

from vlacell.console.main import main

sys.exit(main(sys.argv[1:]))
