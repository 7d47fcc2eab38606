"""Fixtures shared by the policy tests: tiny checkpoints built once per session, one torch thread."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before anything imports huggingface_hub

from collections.abc import Iterator
from typing import TYPE_CHECKING

import pytest

from tests.services.policy.constants import CHUNK

if TYPE_CHECKING:  # the fixtures import torch and LeRobot only when a test asks for them
    from tests.services.policy.tiny_models import TinyCheckpoint


@pytest.fixture(scope="module")
def one_torch_thread() -> Iterator[None]:
    """One intra-op thread: on a small shared CPU, oversubscribed OpenMP threads are 10-20x slower."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def smolvla(tmp_path_factory: pytest.TempPathFactory) -> TinyCheckpoint:
    """A tiny SmolVLA saved with ``save_pretrained`` (reference features: 3 cameras, state 7, action 7)."""
    from tests.services.policy.tiny_models import build_tiny_smolvla

    return build_tiny_smolvla(tmp_path_factory.mktemp("smolvla"), chunk_size=CHUNK)


@pytest.fixture(scope="session")
def act(tmp_path_factory: pytest.TempPathFactory) -> TinyCheckpoint:
    """A tiny ACT with the same features."""
    from tests.services.policy.tiny_models import build_tiny_act

    return build_tiny_act(tmp_path_factory.mktemp("act"), chunk_size=CHUNK, fps=15)
