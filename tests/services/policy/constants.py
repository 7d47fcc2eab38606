"""Constants of the policy tests that need neither torch nor LeRobot."""

from __future__ import annotations

#: the task prompt the tiny test models are built and served with
TASK = "Pick up the green cube and put it in the blue box."
#: chunk size of the tiny test models
CHUNK = 10
