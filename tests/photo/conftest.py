"""Shared fixtures of the photo-network tests: a photo view cache of the four fixture drapes and a tiny
untrained network folder (the tests check behaviour, not accuracy)."""

from __future__ import annotations

from pathlib import Path

import pytest

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"
SIZE = 64
TINY = [4, 8, 8, 8, 8]


VIEWS = {"views_per_drape": 2, "resolution": SIZE}


@pytest.fixture(scope="session")
def photo_cache(tmp_path_factory):
    """The cache ``dmap-train task=photo`` makes of the fixture data with ``photo.views`` = :data:`VIEWS`."""
    from dmap.mapping.views import ViewCacheSettings
    from dmap.photo.data import build_photo_cache
    from dmap.train.data import select_samples

    samples = select_samples(FIXTURE, split="all")
    return build_photo_cache(samples.paths(), tmp_path_factory.mktemp("views"), ViewCacheSettings(**VIEWS),
                             samples.sha256(), progress=False)


@pytest.fixture(scope="session", autouse=True)
def _one_thread():
    """One torch thread: on a shared machine two threads per op are many times slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(autouse=True)
def _onnx_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DMAP_CACHE_DIR", str(tmp_path / "dmap-cache"))


@pytest.fixture(scope="session")
def tiny_net_folder(tmp_path_factory):
    import torch

    from dmap.photo.network import PhotoNet, PhotoNetConfig, save_photo_net
    from dmap.train.photo import photo_metadata

    torch.manual_seed(0)
    net = PhotoNet(PhotoNetConfig(channels=TINY)).eval()
    names = tuple(f"kp{i}" for i in range(23))
    return save_photo_net(net, tmp_path_factory.mktemp("net") / "photo_net", photo_metadata(names, SIZE))
