"""Fixtures of the refinement tests: one torch thread per module, the built-in registry."""

from __future__ import annotations

import pytest
import torch

from dmap.registry import build_registry


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def registry():
    return build_registry(autoload=False)
