"""Facts of the UR10e every layer agrees on (the safety layer, the twin and scenario validation).

Joint order (UR's): shoulder pan (base), shoulder lift, elbow, wrist 1, wrist 2, wrist 3. Radians.
"""

from __future__ import annotations

from math import pi
from typing import Final

#: upper joint limit of each joint (rad); the lower limit is its negative: +-2 pi on all but the elbow (+-pi)
JOINT_UPPER_RAD: Final[tuple[float, ...]] = (2 * pi, 2 * pi, pi, 2 * pi, 2 * pi, 2 * pi)
#: (lower, upper) range of each joint (rad)
JOINT_RANGES_RAD: Final[tuple[tuple[float, float], ...]] = tuple((-hi, hi) for hi in JOINT_UPPER_RAD)
