"""Run folders of ``dmap-train``: what a run records, how it resumes, where it is.

A run folder holds ``run.json`` (the task, the frozen sample list and its data record, the configs
and the settings), ``train_config.yaml`` (the composed config), the checkpoints and the JSONL loss
log of its task, and ``metrics.json`` at the end of each invocation (``docs/training.md``).
Rerunning the same command resumes from the checkpoint with the recorded samples.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

from dmap.errors import ConfigError, InputError
from dmap.train.settings import Task, TrainSettings

__all__ = ["RUN_FILE", "METRICS_FILE", "CONFIG_FILE", "RUN_FILES", "log", "default_out_dir", "default_weights_dir",
           "read_run", "prepare_run", "start_run", "frozen_samples", "clear_run", "write_run", "jsonable", "read_jsonl",
           "seconds_per_step", "write_metrics", "isp_step", "prior_step", "run_metrics", "bundle_run"]

RUN_FILE = "run.json"
METRICS_FILE = "metrics.json"
CONFIG_FILE = "train_config.yaml"

RUN_FILES = {
    Task.isp: ("checkpoint.safetensors", "checkpoint.json", "checkpoint_optimizer.pt",
               "checkpoint_state.json", "isp.safetensors", "isp.json", "losses.jsonl"),
    Task.prior: ("checkpoint", "checkpoint.tmp", "checkpoint.old", "loss.jsonl"),
}
"""The files a task writes into its run folder (removed, with the run records, by ``resume=false``)."""


def log(line: str) -> None:
    """One progress line on stderr."""
    print(line, file=sys.stderr, flush=True)


def default_weights_dir() -> Path:
    """``dmap_plugins/assets/weights`` (where ``builtin://weights/<name>`` resolves)."""
    import importlib.util

    spec = importlib.util.find_spec("dmap_plugins")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError("dmap_plugins is not installed; give the bundle folder with out_dir=...")
    return Path(list(spec.submodule_search_locations)[0]) / "assets" / "weights"


def default_out_dir(s: TrainSettings) -> Path:
    """``out_dir``, else ``runs/<task>``, else (``task=bundle``) the bundle's folder under the plugins' weights."""
    if s.out_dir:
        return Path(s.out_dir)
    if s.task == Task.bundle:
        return default_weights_dir() / s.bundle.name
    if s.task == Task.image_bundle:
        return default_weights_dir() / s.image_bundle.name
    if s.task == Task.photo_bundle:
        return default_weights_dir() / s.photo_bundle.name
    return Path("runs") / s.task.value


def read_run(out: Path) -> dict | None:
    """The ``run.json`` of a run folder (``None`` when there is none).

    Raises:
        InputError: a damaged ``run.json``.
    """
    path = out / RUN_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        raise InputError(f"{path} is damaged (not JSON); restore it or train into a new out_dir") from None


def _select(s: TrainSettings) -> Any:
    from dmap.train.data import select_samples

    return select_samples(s.data.root, s.data.categories, s.data.split.value)


def prepare_run(s: TrainSettings, out: Path) -> Any:
    """Checks the run folder and returns the sample list to train on (frozen in ``run.json``).

    Raises:
        ConfigError: ``out`` holds something else, or a run of another task.
    """
    from dmap.train.data import SampleList

    run = read_run(out) if out.is_dir() else None
    if out.is_dir() and run is None and any(out.iterdir()):
        raise ConfigError(f"out_dir {out} is not empty and is no dmap-train run folder (no {RUN_FILE}); "
                          "choose a new or empty folder")
    if run is not None and run.get("task") != s.task.value:
        raise ConfigError(f"out_dir {out} is a task={run.get('task')} run; choose another out_dir for "
                          f"task={s.task.value}")
    if run is not None and s.resume:
        samples = SampleList.from_dict(run["samples"])
        try:
            asked = _select(s)
        except InputError:
            asked = None
        if asked is not None and asked.sha256() != samples.sha256():
            log(f"dmap-train: resuming with the {len(samples)} samples recorded in {out / RUN_FILE} "
                f"(the data folder now has {len(asked)}; train into a new out_dir to use them)")
        return samples
    if s.data.sample_list is not None:
        return frozen_samples(s)
    return _select(s)


def start_run(s: TrainSettings, out: Path) -> Any:
    """:func:`prepare_run`, then (``resume=false``) :func:`clear_run`; warns about samples that lack
    data. Returns the sample list to train on."""
    from dmap.train.data import warn_missing

    samples = prepare_run(s, out)
    if not s.resume:
        clear_run(s, out)
    warn_missing(samples, log)
    return samples


def frozen_samples(s: TrainSettings) -> Any:
    """The sample list frozen in ``data.sample_list`` (a run.json), read from ``data.root``.

    Raises:
        InputError: an unreadable run.json, or samples missing from ``data.root``.
    """
    from dmap.train.data import SampleList

    path = Path(s.data.sample_list)
    try:
        frozen = SampleList.from_dict(json.loads(path.read_text())["samples"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"data.sample_list={path}: not a readable dmap-train run.json ({exc})") from None
    samples = SampleList.from_dict(dict(frozen.to_dict(), root=str(s.data.root)))
    missing = [p for p in samples.paths() if not p.is_file()]
    if missing:
        raise InputError(f"data.sample_list={path}: {len(missing)} of its samples are not in data.root="
                         f"{s.data.root}, e.g. {missing[0]}")
    return samples


def clear_run(s: TrainSettings, out: Path) -> None:
    """Removes the task's files and the run records from ``out`` (``resume=false``)."""
    for name in (*RUN_FILES[s.task], RUN_FILE, METRICS_FILE, CONFIG_FILE):
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON values (choices as their values, anything else unknown as a string)."""
    from enum import Enum

    return json.loads(json.dumps(obj, default=lambda o: o.value if isinstance(o, Enum) else str(o)))


def write_run(s: TrainSettings, out: Path, samples: Any, config: dict, cfg_yaml: str) -> None:
    """Writes ``run.json`` (task, samples, data record, ``config``, settings) and ``train_config.yaml``."""
    from dmap._settings import settings_dict
    from dmap.train.data import data_record

    out.mkdir(parents=True, exist_ok=True)
    record = {"task": s.task.value, "samples": samples.to_dict(), "data": data_record(samples),
              "config": jsonable(config), "settings": settings_dict(s)}
    tmp = out / (RUN_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(out / RUN_FILE)
    (out / CONFIG_FILE).write_text(cfg_yaml)


def read_jsonl(path: Path, max_step: int | None = None) -> list[dict]:
    """The records of a JSONL log up to ``max_step`` (unreadable lines skipped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if max_step is None or rec.get("step", 0) <= max_step:
            out.append(rec)
    return out


def seconds_per_step(logs: Sequence[dict], start: int, time_key: str) -> float | None:
    """Seconds per step of this invocation from its log lines (first logged step excluded: it holds
    the start-up cost)."""
    recs = [r for r in logs if r.get("step", 0) > start and time_key in r]
    if len(recs) < 2 or recs[-1]["step"] == recs[0]["step"]:
        return None
    return round((recs[-1][time_key] - recs[0][time_key]) / (recs[-1]["step"] - recs[0]["step"]), 4)


def write_metrics(out: Path, metrics: dict) -> None:
    """Writes ``metrics.json``."""
    (out / METRICS_FILE).write_text(json.dumps(jsonable(metrics), indent=1))


def isp_step(out: Path) -> int:
    """The step of an ISP run's checkpoint (0: none)."""
    p = out / "checkpoint_state.json"
    return int(json.loads(p.read_text())["step"]) if p.is_file() else 0


def prior_step(out: Path) -> int:
    """The step of a prior run's checkpoint (0: none)."""
    p = out / "checkpoint" / "state.json"
    return int(json.loads(p.read_text())["step"]) if p.is_file() else 0


def run_metrics(run: Path, step: int, log_name: str) -> dict:
    """Metrics of a run folder at checkpoint ``step`` (``metrics.json`` when it is that recent).

    ``loss_mean_last_10_logs`` (the mean ``loss`` of the last 10 log lines up to ``step``) is added
    either way: one log line of a diffusion loss is too noisy to compare runs by.
    """
    logs = read_jsonl(run / log_name, step)
    losses = [float(r["loss"]) for r in logs[-10:] if isinstance(r.get("loss"), (int, float))]
    mean_loss = sum(losses) / len(losses) if losses else None
    path = run / METRICS_FILE
    if path.is_file():
        m = json.loads(path.read_text())
        if m.get("step") == step:
            return dict(m, loss_mean_last_10_logs=mean_loss)
    return {"step": step, "final": logs[-1] if logs else None, "loss_mean_last_10_logs": mean_loss}


def bundle_run(run: Path, task: Task) -> dict:
    """The ``run.json`` of a run folder that goes into a bundle.

    Raises:
        InputError: no run folder, no dmap-train run, or a run of another task.
    """
    if not run.is_dir():
        raise InputError(f"run folder {run} does not exist; train it with dmap-train task={task.value} out_dir={run}")
    info = read_run(run)
    if info is None:
        raise InputError(f"{run} is no dmap-train run folder (no {RUN_FILE})")
    if info.get("task") != task.value:
        raise InputError(f"{run} is a task={info.get('task')} run, not task={task.value}")
    return info
