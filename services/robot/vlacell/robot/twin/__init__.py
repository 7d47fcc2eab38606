"""The MuJoCo digital twin of the cell: scenarios (:mod:`.scenario`), the model built in code (:mod:`.model`)
and the simulation with twist control, task checks and cameras (:mod:`.sim`).

Offscreen rendering: MuJoCo picks its OpenGL platform from ``MUJOCO_GL`` when ``mujoco`` is *first imported*.
Importing this package sets ``MUJOCO_GL=egl`` unless the environment already chose (``osmesa`` works too). If
something imported ``mujoco`` earlier, MuJoCo has picked GLFW (which needs a display); the twin then switches
its renderers to the platform ``MUJOCO_GL`` names and logs a warning (see ``sim.render``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
