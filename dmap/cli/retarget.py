"""``dmap-retarget``: move a reconstructed garment onto new anny poses and shapes.

Usage::

    dmap-retarget run=out/skirt output_dir=out/skirt_walk motion.kind=walk motion.start=20 motion.stop=80
    dmap-retarget run=out/skirt output_dir=out/skirt_pose pose=my_pose.json shape.weight=0.8
    dmap-retarget run=out/skirt output_dir=out/skirt_leg "bones={upperleg01.L:[-0.4,0,0]}"
    dmap-retarget run=out/skirt output_dir=out/skirt_sim pose=my_pose.json method=simulate

``run`` is the output folder of a ``dmap-reconstruct`` run; the target is a pose (``pose``: a JSON
file of bone name -> rotation vector; ``bones``: the same on the command line; the bones left out
keep the run's pose), a shape (``shape.<name>=<value>`` for anny's gender, age, muscle, weight,
height, proportions in [0, 1]; the others keep the run's) or frames of one of the synthetic world's
motions (``motion.kind``, ``motion.frames`` or ``motion.start``/``stop``/``step``). ``method`` is
``relax`` (default), ``simulate`` or ``skin``; their settings are ``skinning.*``, ``relax.*``,
``simulate.*`` (``dmap.apps.retarget``). ``docs/retargeting.md`` describes the method and the files.

Bad input (a run folder of an earlier dmap, a missing file, a pose file naming unknown bones) is
reported on one line before anything is written, with a non-zero exit code.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from dmap.apps.retarget import RetargetSettings
from dmap.cli.common import fail, run_hydra_job

CONFIG_NAME = "retarget"


@dataclass
class ShapeChange:
    """anny phenotype values of the target body (each in [0, 1]); ``null`` keeps the run's."""

    gender: Optional[float] = None
    age: Optional[float] = None
    muscle: Optional[float] = None
    weight: Optional[float] = None
    height: Optional[float] = None
    proportions: Optional[float] = None


@dataclass
class MotionChoice:
    """One of the synthetic world's motions (``dmap.synth.motion.make_motion``) and the frames to take.

    Attributes:
        kind: ``a_pose``, ``walk``, ``turn`` or ``dance``; ``null``: no motion.
        num_frames: the motion's length (frames at 60 fps, frame 0 is the A-pose).
        blend_frames: frames of its ramp from the A-pose.
        params: the kind's parameters (the others take their defaults), e.g. ``{cadence: 1.0}``;
            ``null``: all defaults.
        frames: the frames to retarget to, in order; ``null``: ``range(start, stop, step)``.
        start, stop, step: the frame range (``stop`` null: the motion's end).
    """

    kind: Optional[str] = None
    num_frames: int = 90
    blend_frames: int = 40
    params: Any = None
    frames: Optional[List[int]] = None
    start: int = 0
    stop: Optional[int] = None
    step: int = 1


@dataclass
class RetargetJob(RetargetSettings):
    """The ``dmap-retarget`` config: the settings of the retarget (:class:`RetargetSettings`) and its
    input, targets and output."""

    run: str = "???"
    output_dir: str = "???"
    overwrite: bool = False
    pose: Optional[str] = None
    bones: Any = None
    shape: ShapeChange = field(default_factory=ShapeChange)
    motion: MotionChoice = field(default_factory=MotionChoice)
    paths: Dict[str, Any] = field(default_factory=dict)


def _store_schema() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="retarget_schema", node=RetargetJob, provider="dmap")


def targets_of(cfg: Any) -> tuple[Any, dict[str, Any]]:
    """The source garment and the :func:`dmap.apps.retarget.retarget` target arguments of a config,
    all checked (the run folder's files, the pose file's bones, the shape, the motion's frames).

    Raises:
        InputError: bad input (a one-line message).
        ConfigError: a missing ``run`` or ``output_dir``, an unknown motion kind.
    """
    from omegaconf import OmegaConf

    from dmap.apps.retarget import SourceGarment, body_targets, read_pose_file
    from dmap.cli.config import require_values
    from dmap.errors import ConfigError, InputError
    from dmap.synth.motion import MOTION_KINDS, make_motion

    require_values(cfg, ["run", "output_dir"])
    pose: dict[str, Any] | None = None
    if cfg.pose is not None:
        pose = dict(read_pose_file(str(cfg.pose)))
    if cfg.bones is not None:
        if not OmegaConf.is_dict(cfg.bones):
            raise ConfigError(f"bones={cfg.bones!r} must map bone names to rotation vectors, e.g. "
                              "bones={upperleg01.L:[-0.4,0,0]}")
        pose = {**(pose or {}), **{str(k): v for k, v in OmegaConf.to_container(cfg.bones).items()}}
    if cfg.motion.params is not None and not OmegaConf.is_dict(cfg.motion.params):
        raise ConfigError(f"motion.params={cfg.motion.params!r} must map parameter names to numbers, e.g. "
                          "motion.params={cadence:1.0}")
    source = SourceGarment.load(str(cfg.run))
    shape = {k: v for k, v in OmegaConf.to_container(cfg.shape).items() if v is not None} or None
    motion, frames = None, None
    m = cfg.motion
    if m.kind is not None:
        if m.kind not in MOTION_KINDS:
            raise ConfigError(f"motion.kind={m.kind!r} is not one of {', '.join(MOTION_KINDS)}")
        if pose is not None:
            raise InputError("give either a pose (pose=, bones=) or a motion (motion.kind=), not both")
        motion = make_motion(str(m.kind), int(m.num_frames), blend_frames=int(m.blend_frames),
                             **(OmegaConf.to_container(m.params) if m.params is not None else {}))
        if m.frames is not None:
            frames = [int(f) for f in m.frames]
        else:
            if int(m.step) == 0:
                raise ConfigError("motion.step must not be 0")
            frames = list(range(int(m.start), motion.num_frames if m.stop is None else int(m.stop), int(m.step)))
    arguments = {"pose": pose, "shape": shape, "motion": motion, "frames": frames}
    body_targets(source, **arguments)  # checks the bones, the shape values and the frames
    return source, arguments


def settings_of(cfg: Any) -> RetargetSettings:
    """The :class:`RetargetSettings` of a composed config."""
    from omegaconf import OmegaConf

    nested = {key: OmegaConf.to_container(cfg[key], resolve=True) for key in ("skinning", "relax", "simulate")}
    return RetargetSettings(method=cfg.method, threads=int(cfg.threads), **nested)


def _check(cfg: Any) -> None:
    """The pre-flight check: settings, input and targets, and a free output folder."""
    settings_of(cfg)
    targets_of(cfg)
    _check_output(cfg)


def _check_output(cfg: Any) -> None:
    out_dir = Path(str(cfg.output_dir))
    # Hydra's own files in its run directory (the job log) do not count as results
    if out_dir.exists() and any(p for p in out_dir.iterdir() if not p.name.startswith(".") and p.suffix != ".log") \
            and not cfg.overwrite:
        fail(f"output directory {out_dir} is not empty; choose another output_dir or pass overwrite=true", 2)


def run(cfg: Any) -> Path:
    """Run the retarget of a composed config; returns the output folder."""
    from omegaconf import OmegaConf

    from dmap.apps.retarget import retarget, write_retarget

    settings = settings_of(cfg)
    _check_output(cfg)
    source, arguments = targets_of(cfg)
    result = retarget(source, settings=settings, log=lambda line: print(line, file=sys.stderr), **arguments)
    out = write_retarget(result, str(cfg.output_dir), config_yaml=OmegaConf.to_yaml(cfg, resolve=False))
    print(f"wrote {out}")
    return out


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    from dmap.cli.reconstruct import with_run_dir_in_output_dir

    _store_schema()
    run_hydra_job(CONFIG_NAME, with_run_dir_in_output_dir(sys.argv[1:] if argv is None else argv), run, check=_check)


if __name__ == "__main__":
    main()
