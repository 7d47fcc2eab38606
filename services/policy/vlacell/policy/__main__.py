"""``python -m vlacell.policy``: the policy service alone (as ``vlacell policy``, without the tools layer)."""

import sys

from vlacell.policy.main import main

sys.exit(main(sys.argv[1:]))
