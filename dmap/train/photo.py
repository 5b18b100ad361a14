"""Training of the photo network (``dmap-train task=photo``): garment mask and category, front normals
and 2D keypoints from the synthetic world's shaded RGB renders (issue 21).

The data are the photo view cache (:mod:`dmap.photo.data`: ``views.views_per_drape`` yaws per drape,
each extra view with a fresh appearance), rendered once before the loop, randomised per item
(:class:`~dmap.photo.data.AppearanceAugmentation`). The loop is AdamW with a linear warm-up and a
cosine decay, an EMA of the weights (parameters and BatchNorm statistics), and every ``val_every``
steps a validation of the EMA weights on the val split's own views (``dmap.photo.evaluate``); the
best of them by :func:`dmap.photo.evaluate.score` is kept in ``best/``.

Run folder::

    checkpoint/config.json, model.safetensors, ema.safetensors, optimizer.pt (torch.save, loaded
        with weights_only=True), state.json {"step", "best_score", "seconds"}
    best/config.json, model.safetensors (EMA weights), metrics.json   the best validation so far
    loss.jsonl       one JSON object per logged step (loss terms, lr, seconds per step)
    val.jsonl        one JSON object per validation (metrics of the val split, score)
    run.json         settings, data record, view cache, number of views

Rerunning with the same run folder resumes from ``checkpoint/`` (the network settings must match);
``resume=false`` starts afresh. ``time_limit_min`` stops a run cleanly (checkpoint and validation)
after that many minutes of this invocation.
"""

from __future__ import annotations

import copy
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from dmap._settings import settings_dict
from dmap.errors import ConfigError, InputError
from dmap.train.lr import learning_rate
from dmap.train.photo_settings import PhotoBundleSettings, PhotoTrainSettings, WeightsChoice  # noqa: F401
from dmap.train.photo_settings import validate_photo, validate_photo_bundle  # noqa: F401  (the names scripts import)

RUN_FILE = "run.json"
LOG_FILE = "loss.jsonl"
VAL_FILE = "val.jsonl"


@dataclass
class PhotoTrainResult:
    """What a run ends with: the step, its checkpoint folder, the best folder and its metrics."""

    step: int
    checkpoint_dir: Path
    best_dir: Optional[Path]
    best_metrics: Optional[dict]


def prepare_photo_views(data_root: str, s: PhotoTrainSettings, log: Callable[[str], None] = print) -> Path:
    """Render (or reuse) the photo view cache of every sample under ``data_root`` (all splits)."""
    from dmap.photo.data import build_photo_cache
    from dmap.train.data import select_samples

    samples = select_samples(data_root, split="all")
    return build_photo_cache(samples.paths(), s.cache_root, s.views, samples.sha256(), progress=s.progress, log=log)


def validation_views(cache: str | Path, max_drapes: int | None = None, log: Callable[[str], None] = print) -> Any:
    """The val split's own views of a photo cache (the train split's when it has no val drape: tests)."""
    from dmap.photo.data import PhotoDataset

    try:
        return PhotoDataset(cache, split="val", first_view_only=True, max_drapes=max_drapes)
    except InputError:
        log("no val-split drape in the cache: validating on the train split's own views")
        return PhotoDataset(cache, split="train", first_view_only=True, max_drapes=max_drapes)


def _lr(s: PhotoTrainSettings, step: int) -> float:
    return learning_rate(step, s.lr, warmup_steps=s.warmup_steps, steps=s.steps, decay_from=s.warmup_steps)


def _batch_indices(n: int, batch_size: int, seed: int, step: int) -> np.ndarray:
    """The items of step ``step``: epochs are seeded permutations, so a resumed run sees the same order."""
    start = step * batch_size
    out = []
    while len(out) < batch_size:
        epoch, offset = divmod(start + len(out), n)
        perm = np.random.default_rng([seed, epoch]).permutation(n)
        out.extend(perm[offset: offset + batch_size - len(out)].tolist())
    return np.asarray(out)


def _collate(items: list[dict]) -> dict[str, Any]:
    import torch

    return {"image": torch.from_numpy(np.stack([it["image"] for it in items])),
            "labels": torch.from_numpy(np.stack([it["labels"] for it in items])),
            "normals": torch.from_numpy(np.stack([it["normals"] for it in items])),
            "keypoints": torch.from_numpy(np.stack([it["keypoints"] for it in items])),
            "category": torch.as_tensor([it["category"] for it in items], dtype=torch.long)}


def _ema_update(ema: Any, model: Any, decay: float) -> None:
    import torch

    with torch.no_grad():
        for e, m in zip(ema.state_dict().values(), model.state_dict().values()):
            if e.dtype.is_floating_point:
                e.mul_(decay).add_(m.detach(), alpha=1 - decay)
            else:
                e.copy_(m)


def _atomic_folder(final: Path, write: Callable[[Path], None]) -> None:
    """Write a folder beside ``final`` and swap it into place (the old one kept until the swap)."""
    tmp, old = final.with_name(final.name + ".tmp"), final.with_name(final.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    write(tmp)
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)


def photo_metadata(keypoint_names: tuple[str, ...], image_size: int) -> dict[str, Any]:
    """What a photo checkpoint records beside its network: names, labels, input size and frames."""
    from dmap.photo.data import LABELS
    from dmap.types import CATEGORIES

    return {"keypoint_names": list(keypoint_names), "labels": list(LABELS), "categories": list(CATEGORIES),
            "image_size": image_size, "image": "RGB (3, H, W) float in [0, 1], the garment framed as in training",
            "normals": "unit N_F in the camera frame (x right, y up, z towards the camera)",
            "keypoints": "(column, row, confidence) in input pixels, dmap.body keypoint order"}


def _restore(ckpt: Path, model: Any, ema: Any, optimizer: Any, s: PhotoTrainSettings) -> dict:
    import torch
    from safetensors.torch import load_file

    from dmap.photo.network import read_photo_config

    saved, _ = read_photo_config(ckpt)
    if saved != s.network:
        raise ConfigError(f"{ckpt}: the run's network {saved} differs from photo.network {s.network}; resume with "
                          "the run's settings or train into a new out_dir (or resume=false)")
    model.load_state_dict(load_file(str(ckpt / "model.safetensors")))
    ema.load_state_dict(load_file(str(ckpt / "ema.safetensors")))
    optimizer.load_state_dict(torch.load(ckpt / "optimizer.pt", map_location="cpu", weights_only=True))
    return json.loads((ckpt / "state.json").read_text())


def train_photo(data_root: str, out_dir: str | Path, s: PhotoTrainSettings, resume: bool = True,
                log: Callable[[str], None] = print, max_drapes: int | None = None) -> PhotoTrainResult:
    """Train (or resume) the photo network on the train split of ``data_root``.

    Args:
        data_root: a ``dmap-synth`` dataset folder.
        out_dir: the run folder (see the module docstring).
        s: settings.
        resume: continue from ``out_dir/checkpoint``; ``False`` removes the run's files first.
        log: receives progress lines.
        max_drapes: train and validate on only this many drapes (tests).

    Returns:
        :class:`PhotoTrainResult`.
    """
    import torch
    from safetensors.torch import save_file
    from tqdm.auto import tqdm

    from dmap.photo.data import PhotoDataset
    from dmap.photo.evaluate import evaluate, score
    from dmap.photo.losses import photo_losses
    from dmap.photo.network import PhotoNet, save_photo_net
    from dmap.photo.predict import PhotoPredictor
    from dmap.train.data import data_record, select_samples

    validate_photo(s)
    out = Path(out_dir)
    if not resume:
        for name in ("checkpoint", "checkpoint.tmp", "checkpoint.old", "best", "best.tmp", "best.old"):
            shutil.rmtree(out / name, ignore_errors=True)
        for name in (LOG_FILE, VAL_FILE, RUN_FILE):
            (out / name).unlink(missing_ok=True)
    cache = prepare_photo_views(data_root, s, log)
    train = PhotoDataset(cache, split="train", augmentation=s.augmentation, seed=s.seed, max_drapes=max_drapes)
    val = validation_views(cache, max_drapes, log)
    log(f"photo: {len(train)} training views, {len(val)} validation views from {cache}")
    out.mkdir(parents=True, exist_ok=True)
    record = {"task": "photo", "settings": settings_dict(s), "data_root": str(data_root), "view_cache": str(cache),
              "num_views": len(train), "data": data_record(select_samples(data_root, split="train"))}
    (out / RUN_FILE).write_text(json.dumps(record, indent=2, default=str))
    meta = photo_metadata(train.keypoint_names, s.views.resolution)

    torch.manual_seed(s.seed)
    model = PhotoNet(s.network)
    ema = copy.deepcopy(model).eval()
    optimizer = torch.optim.AdamW(model.parameters(), lr=s.lr, weight_decay=s.weight_decay)
    ckpt = out / "checkpoint"
    state = {"step": 0, "best_score": -1.0, "seconds": 0.0}
    if resume and (ckpt / "state.json").is_file():
        state = _restore(ckpt, model, ema, optimizer, s)
        log(f"photo: resuming {out} at step {state['step']}")
    step, best = int(state["step"]), float(state["best_score"])
    t_start, seconds0 = time.perf_counter(), float(state.get("seconds", 0.0))

    def save() -> None:
        def write(tmp: Path) -> None:
            save_photo_net(model, tmp, meta)
            save_file({k: v.detach().contiguous() for k, v in ema.state_dict().items()}, str(tmp / "ema.safetensors"))
            torch.save(optimizer.state_dict(), tmp / "optimizer.pt")
            (tmp / "state.json").write_text(json.dumps(
                {"step": step, "best_score": best, "seconds": round(seconds0 + time.perf_counter() - t_start, 1)}))
        _atomic_folder(ckpt, write)

    def validate_now() -> None:
        nonlocal best
        results = evaluate(PhotoPredictor(ema), val, limit=s.val_images or None)
        sc = score(results["all"])
        with open(out / VAL_FILE, "a") as fh:
            fh.write(json.dumps({"step": step, "score": round(sc, 4), **results}) + "\n")
        log(f"photo: step {step} val {results['all']} score {sc:.4f}")
        if sc > best:
            best = sc

            def write(tmp: Path) -> None:
                save_photo_net(ema, tmp, meta)
                (tmp / "metrics.json").write_text(json.dumps({"step": step, "score": sc, "val": results}, indent=2))
            _atomic_folder(out / "best", write)

    from dmap.train.data import truncate_log

    truncate_log(out / LOG_FILE, step)
    bar = tqdm(total=s.steps, initial=step, disable=not s.progress, desc="photo")
    running: dict[str, float] = {}
    t_log = time.perf_counter()
    stopped = False
    model.train()
    while step < s.steps:
        if s.time_limit_min and time.perf_counter() - t_start > 60 * s.time_limit_min:
            stopped = True
            log(f"photo: time limit of {s.time_limit_min} min reached at step {step}")
            break
        lr = _lr(s, step)
        for group in optimizer.param_groups:
            group["lr"] = lr
        batch = _collate([train[int(i)] for i in _batch_indices(len(train), s.batch_size, s.seed, step)])
        terms = photo_losses(model(batch["image"]), batch, s.loss)
        if not torch.isfinite(terms["total"]):
            from dmap.errors import NumericalError

            raise NumericalError(f"photo: the loss is {terms['total'].item()} at step {step}; lower photo.lr")
        optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        optimizer.step()
        _ema_update(ema, model, s.ema_decay if step >= s.warmup_steps else 0.0)
        step += 1
        bar.update(1)
        for k, v in terms.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        if step % s.log_every == 0:
            now = time.perf_counter()
            line = {"step": step, **{k: round(v / s.log_every, 5) for k, v in running.items()}, "lr": lr,
                    "s_per_step": round((now - t_log) / s.log_every, 3),
                    "elapsed_s": round(seconds0 + now - t_start, 1)}
            with open(out / LOG_FILE, "a") as fh:
                fh.write(json.dumps(line) + "\n")
            bar.set_postfix(loss=line["total"])
            running, t_log = {}, now
        if step % s.val_every == 0:
            validate_now()
        if step % s.checkpoint_every == 0:
            save()
    bar.close()
    if step % s.val_every or stopped or not (out / "best").is_dir():
        validate_now()
    save()
    best_dir = out / "best" if (out / "best").is_dir() else None
    best_metrics = json.loads((best_dir / "metrics.json").read_text()) if best_dir else None
    return PhotoTrainResult(step, ckpt, best_dir, best_metrics)


# ----------------------------------------------------------------------------- dmap-train task=photo
def run_photo(s: Any, out: Path, cfg_yaml: str = "", log: Callable[[str], None] | None = None) -> Any:
    """``task=photo`` (``dmap.train.tasks.TASKS``): train the photo network into ``out``."""
    from dmap.train import runs

    log = log or runs.log
    result = train_photo(s.data.root, out, s.photo, resume=s.resume, log=log)
    if cfg_yaml:
        (out / runs.CONFIG_FILE).write_text(cfg_yaml)
    metrics = {"step": result.step, "checkpoint": str(result.checkpoint_dir),
               "best": result.best_metrics and {"step": result.best_metrics["step"],
                                                "score": result.best_metrics["score"],
                                                "val": result.best_metrics["val"]["all"]}}
    runs.write_metrics(out, metrics)
    log(f"dmap-train: photo step {result.step}, best {metrics['best']}")
    return metrics


def run_photo_bundle(s: Any, out: Path, cfg_yaml: str = "", log: Callable[[str], None] | None = None) -> Path:
    """``task=photo_bundle``: a photo run's weights into a bundle with a manifest."""
    from dmap.train import runs

    return bundle_photo(s.photo_bundle, s.data.root, out, log=log or runs.log)


def bundle_photo(b: PhotoBundleSettings, data_root: str, out_dir: str | Path,
                 log: Callable[[str], None] = print) -> Path:
    """Copy a photo run's weights into a bundle: ``<out>/photo_net/{config.json, model.safetensors}``
    and ``manifest.json`` (data record, run settings, val metrics of the stored weights, sha256).

    The stored weights are measured again after the cast (``float16``) on the val split, so the
    manifest's metrics are those of the shipped file.
    """
    import torch

    from dmap.disp.bundle import sha256_of
    from dmap.photo.evaluate import evaluate
    from dmap.photo.network import load_photo_net, save_photo_net
    from dmap.photo.predict import PhotoPredictor
    from dmap.train.data import data_record, select_samples

    run = Path(b.run)
    src = run / "best" if b.weights == WeightsChoice.best else run / "checkpoint"
    if not (src / "config.json").is_file():
        raise InputError(f"{run} has no {b.weights.value} weights ({src}); train it with dmap-train task=photo out_dir={run}")
    net = load_photo_net(src, "model.safetensors" if b.weights == WeightsChoice.best else "ema.safetensors")
    record = json.loads((run / RUN_FILE).read_text())
    step = json.loads((src / "metrics.json").read_text())["step"] if b.weights == WeightsChoice.best else \
        json.loads((src / "state.json").read_text())["step"]
    out = Path(out_dir)
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    dtype = torch.float16 if b.dtype == "float16" else None
    try:
        save_photo_net(net, tmp / "photo_net", net.metadata, dtype=dtype)
        stored = load_photo_net(tmp / "photo_net")
        val = validation_views(record["view_cache"], log=log)
        results = evaluate(PhotoPredictor(stored), val, limit=b.val_images or None)
        files = {f"photo_net/{f}": sha256_of(tmp / "photo_net" / f) for f in ("config.json", "model.safetensors")}
        manifest = {"format": "dmap.photo-bundle", "models": {"photo_net": {
            "step": step, "weights": b.weights.value, "dtype": b.dtype, "run": str(run.resolve()),
            "settings": record["settings"], "num_views": record["num_views"],
            "data": data_record(select_samples(data_root, split="train")),
            "val": results}}, "sha256": files}
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(out, ignore_errors=True)
    tmp.replace(out)
    log(f"dmap-train: wrote {out} (photo_net step {step}, {b.dtype}; val {results['all']})")
    return out
