"""The ``random`` runner: uniform random actions, the floor any evaluation must be able to tell apart.

Each chunk is ``chunk_size`` steps of the reference layout drawn uniformly: the six velocities in [-1, 1] and the
gripper in [0, 1] (so it opens and closes at random about the threshold). Deterministic for a seed: the generator
restarts from ``seed`` plus the number of resets, so episode k of a run draws the same actions every time. It reads
nothing of the observation but its time; it needs neither a scene nor a model. Threading: one thread at a time.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field

from vlacell.contracts.reference import REFERENCE_ACTION_NAMES
from vlacell.policy.runners.base import PolicyInput, PolicyOutput, PolicyRunner, RunnerConfig, register_runner


class RandomRunner(PolicyRunner):
    """See the module docstring."""

    def __init__(self, config: RandomConfig) -> None:
        self.config = config
        self._resets = 0
        self._rng = np.random.default_rng(config.seed)

    def load(self) -> None:
        """Nothing to load."""

    def reset(self) -> None:
        """A new episode: restart the generator at ``seed + resets``."""
        self._resets += 1
        self._rng = np.random.default_rng(self.config.seed + self._resets)

    def info(self) -> dict[str, Any]:
        c = self.config
        return {"type": c.type, "chunk_size": c.chunk_size, "step_period_s": c.step_period_s, "seed": c.seed,
                "input_features": [], "output_features": list(REFERENCE_ACTION_NAMES), "device": "cpu",
                "dtype": "float32"}  # fmt: skip

    def infer(self, observation: PolicyInput) -> PolicyOutput:
        """One chunk of uniform random actions (``observation`` is not read)."""
        c = self.config
        actions = np.empty((c.chunk_size, len(REFERENCE_ACTION_NAMES)), dtype=np.float32)
        actions[:, :6] = self._rng.uniform(-1.0, 1.0, size=(c.chunk_size, 6))
        actions[:, 6] = self._rng.uniform(0.0, 1.0, size=c.chunk_size)
        return PolicyOutput(actions, REFERENCE_ACTION_NAMES, c.step_period_s)


@register_runner("random", RandomRunner)
class RandomConfig(RunnerConfig):
    """Configuration of the random runner (``step_period_s`` in seconds)."""

    type: Literal["random"] = "random"
    seed: int = Field(default=0, ge=0, lt=2**63)
    chunk_size: int = Field(default=15, ge=1, le=1000)
    step_period_s: float = Field(default=1 / 30, gt=0.0, le=1.0)
