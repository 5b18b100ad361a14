"""Data-parallel training (torch DDP, gloo on the CPU) of ``train_diffusion`` with two processes.

This file is also the worker ``torchrun`` starts (``python -m torch.distributed.run --standalone
--nproc_per_node=2 tests/train/test_ddp.py OUT STEPS``): it trains a tiny conditional DDPM on a
tiny synthetic dataset and writes the digest of each rank's final weights, so the test can see that
the replicas stayed identical. The CLI test runs ``dmap-train task=prior`` the way
``docs/training.md`` documents it. Each launch takes 10-20 s on two busy cores.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve()
REPO = HERE.parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "synth"
NUM_MAPS, BATCH = 6, 4


def tiny_dataset():
    """``NUM_MAPS`` items ``{"x0": (4, 8, 8), "cond": (2, 8, 8), "category": int}``, fixed by a seed."""
    import torch

    gen = torch.Generator().manual_seed(1)
    x0 = torch.randn(NUM_MAPS, 4, 8, 8, generator=gen)
    cond = torch.randn(NUM_MAPS, 2, 8, 8, generator=gen)
    return [{"x0": x0[i], "cond": cond[i], "category": i % 4} for i in range(NUM_MAPS)]


def tiny_configs(steps: int):
    from dmap.diffusion.unet import UNetConfig
    from dmap.train.diffusion import TrainConfig

    unet = UNetConfig(in_channels=4, out_channels=4, cond_channels=2, sample_size=(8, 8),
                      block_out_channels=(8, 16), norm_num_groups=8, attention_head_dim=4)
    train = TrainConfig(steps=steps, batch_size=BATCH, lr=1e-3, warmup_steps=1, checkpoint_every=2,
                        log_every=1, progress=False, device="cpu")
    return unet, train


def digest(model) -> str:
    h = hashlib.sha256()
    for name, value in model.state_dict().items():
        h.update(name.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def worker(out: str, steps: int) -> None:
    """One rank: train (or resume) the tiny model into ``out`` and record its weights' digest."""
    import torch

    from dmap.train.diffusion import train_diffusion

    torch.set_num_threads(1)
    result = train_diffusion(tiny_dataset(), *tiny_configs(steps), out_dir=out)
    rank = int(os.environ["RANK"])
    (Path(out) / f"weights-rank{rank}.sha256").write_text(digest(result.model))


def torchrun(*args: str, timeout: int = 120) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    for key in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", *args]
    return subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def logged(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_two_ranks_train_one_model_and_resume(tmp_path):
    import math

    import torch

    from dmap.train.diffusion import train_diffusion

    out = tmp_path / "ddp"
    run = torchrun(str(HERE), str(out), "3")
    assert run.returncode == 0, run.stderr[-3000:]
    digests = {r: (out / f"weights-rank{r}.sha256").read_text() for r in (0, 1)}
    assert digests[0] == digests[1]  # DDP kept the replicas identical
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint", "loss.jsonl", "weights-rank0.sha256",
                                                     "weights-rank1.sha256"]  # one checkpoint, one log
    assert json.loads((out / "checkpoint" / "state.json").read_text()) == {"step": 3}
    records = logged(out / "loss.jsonl")
    assert [r["step"] for r in records] == [1, 2, 3]
    assert all(r["world_size"] == 2 and math.isfinite(r["loss"]) for r in records)

    # batch_size is the global batch: two ranks see the samples, timesteps and noise of one process
    torch.set_num_threads(1)
    train_diffusion(tiny_dataset(), *tiny_configs(3), out_dir=tmp_path / "one")
    single = logged(tmp_path / "one" / "loss.jsonl")
    assert "world_size" not in single[0]
    # the same global batches and the same updates (up to the order of the gradient sums; the weights
    # themselves are not compared: AdamW turns the float noise of a bias that GroupNorm cancels into
    # steps of the learning rate)
    assert [r["loss"] for r in records] == pytest.approx([r["loss"] for r in single], rel=1e-4)
    assert [r["grad_norm"] for r in records] == pytest.approx([r["grad_norm"] for r in single], rel=1e-3)

    # resuming under DDP continues from the checkpoint's step, on both ranks
    run = torchrun(str(HERE), str(out), "5")
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads((out / "checkpoint" / "state.json").read_text()) == {"step": 5}
    resumed = logged(out / "loss.jsonl")
    assert [r["step"] for r in resumed] == [1, 2, 3, 4, 5]
    assert resumed[:3] == records
    assert (out / "weights-rank0.sha256").read_text() == (out / "weights-rank1.sha256").read_text()
    assert (out / "weights-rank0.sha256").read_text() != digests[0]


def test_dmap_train_under_torchrun(tmp_path):
    """The documented command: ``torchrun ... -m dmap.cli.train task=prior ...`` on the fixture."""
    out = tmp_path / "prior"
    run = torchrun("-m", "dmap.cli.train", "task=prior", f"data.root={FIXTURE}", f"out_dir={out}",
                   "prior.steps=2", "prior.unet.block_out_channels=[8,16]", "prior.unet.norm_num_groups=8",
                   "prior.unet.attention_head_dim=4", "prior.batch_size=2", "prior.log_every=1",
                   "data.uv_resolution=16", "data.split=all", "prior.progress=false", "threads=1")
    assert run.returncode == 0, run.stderr[-3000:]
    assert "data-parallel over 2 processes (gloo, cpu)" in run.stderr
    assert run.stderr.count("dmap-train: prior step 2") == 1  # rank 0 reports
    assert json.loads((out / "checkpoint" / "state.json").read_text()) == {"step": 2}
    assert json.loads((out / "metrics.json").read_text())["step"] == 2
    assert [r["world_size"] for r in logged(out / "loss.jsonl")] == [2, 2]
    assert json.loads((out / "run.json").read_text())["task"] == "prior"


def test_shards_are_disjoint_and_cover_the_batches_of_one_process():
    from dmap.errors import ConfigError
    from dmap.train.diffusion import _batches
    from dmap.train.distributed import World, shard

    for total, size in ((8, 2), (7, 2), (5, 3), (2, 2)):
        bounds = [shard(total, r, size) for r in range(size)]
        assert bounds[0][0] == 0 and bounds[-1][1] == total
        assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))
        assert max(hi - lo for lo, hi in bounds) - min(hi - lo for lo, hi in bounds) <= 1
    with pytest.raises(ConfigError, match="cannot be split over 2 processes"):
        shard(1, 0, 2)
    data = [{"i": i} for i in range(10)]
    _, cfg = tiny_configs(1)

    def first(world: World, n: int = 5) -> list[list[int]]:  # 5 batches: two epochs of 2 and one more
        batches = _batches(data, cfg, start_epoch=1, world=world)
        return [next(batches)["i"].tolist() for _ in range(n)]

    one = first(World())
    assert [a + b for a, b in zip(first(World(0, 2)), first(World(1, 2)))] == one
    assert all(len(b) == BATCH for b in one) and sorted(one[0] + one[1]) == sorted(set(one[0] + one[1]))


def test_ddp_settings_fail_in_one_line(monkeypatch):
    import torch

    from dmap.errors import ConfigError
    from dmap.train.distributed import resolve_backend
    from dmap.train.settings import DataSettings, Task, TrainSettings
    from dmap.train.tasks import run_task

    assert resolve_backend("auto", torch.device("cpu")) == "gloo"
    with pytest.raises(ConfigError, match="ddp_backend=nccl needs the model on a CUDA device"):
        resolve_backend("nccl", torch.device("cpu"))
    with pytest.raises(ConfigError, match="not one of auto, gloo, nccl"):
        resolve_backend("mpi", torch.device("cpu"))
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    with pytest.raises(ConfigError, match="task=isp runs in one process; start it without torchrun"):
        run_task(TrainSettings(task=Task.isp, data=DataSettings(root=str(FIXTURE))))


if __name__ == "__main__":
    worker(sys.argv[1], int(sys.argv[2]))
