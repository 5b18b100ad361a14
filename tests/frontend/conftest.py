"""Fixtures of the photo front end's tests: one torch thread, the built-in registry, the fixture samples."""

from __future__ import annotations

from pathlib import Path

import pytest

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def registry():
    from dmap.registry import build_registry

    return build_registry(autoload=False)


def fixture_sample(category: str):
    from dmap.synth.dataset import load_sample

    return load_sample(FIXTURE / category / "000000.npz")
