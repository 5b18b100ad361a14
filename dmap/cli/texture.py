"""``dmap-texture``: paint a reconstructed garment on its sewing-pattern panels (paper Sec. 5.4).

Usage::

    dmap-texture layout run=out/skirt                          # out/skirt/texture_layout.png (+ .json)
    dmap-texture layout run=out/skirt out=paint/skirt.png canvas.px_per_cm=20
    dmap-texture apply run=out/skirt image=paint/skirt.png     # into out/skirt/textured/
    dmap-texture apply run=out/skirt tile=denim.png tile_cm=10 out_dir=out/skirt_denim

``run`` is an output folder of ``dmap-reconstruct``. ``layout`` writes the empty panel canvas at
true size to paint on, and its geometry beside it (``.json``); ``apply`` maps a painting on that
canvas (any resolution with its aspect), or a tile repeated every ``tile_cm`` centimetres of fabric,
onto the garment through its panel UVs and writes ``garment.obj`` + ``texture.mtl`` +
``texture.png``, ``garment_rest.obj``, ``garment.glb`` (texture embedded, with the body) and
``texture.json``, atomically. Library: ``dmap.apps.texture``; see ``docs/texture.md``.
A bad setting is one line with exit code 2, bad input (a missing run folder, an unreadable image,
an image of another aspect than the layout) one line with exit code 1; either way nothing is written.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from omegaconf import MISSING

from dmap._settings import Choice
from dmap.apps.texture import CanvasSettings
from dmap.cli.common import fail, run_hydra_job

CONFIG_NAME = "texture"
COMMANDS = ("layout", "apply")


class TextureCommand(Choice):
    """What ``dmap-texture`` does."""

    layout = "layout"
    apply = "apply"


@dataclass
class TextureJob:
    """The settings of ``dmap-texture`` (``conf/texture.yaml``; ``docs/texture.md``).

    Attributes:
        command: ``layout`` or ``apply`` (also given as the first word of the command line).
        run: the ``dmap-reconstruct`` output folder.
        out: ``layout``: the PNG to write (its geometry goes beside it as ``.json``); ``null``:
            ``<run>/texture_layout.png``.
        image: ``apply``: the painted canvas.
        tile: ``apply``: a tile to repeat over the panels instead.
        tile_cm: ``apply`` with ``tile``: centimetres of fabric one tile covers across.
        layout: ``apply``: the ``.json`` of the layout painted on (its canvas is used and checked
            against the run); ``null``: the ``canvas`` settings.
        out_dir: ``apply``: the output folder; ``null``: ``<run>/textured``.
        body: ``apply``: put the run's body into the GLB.
        pad: ``apply`` with ``image``: give texels outside the panels the nearest panel colour.
        overwrite: replace existing outputs.
        canvas: the panel canvas (resolution, spacing, how the back is drawn).
    """

    command: TextureCommand = MISSING
    run: str = MISSING
    out: Optional[str] = None
    image: Optional[str] = None
    tile: Optional[str] = None
    tile_cm: float = 10.0
    layout: Optional[str] = None
    out_dir: Optional[str] = None
    body: bool = True
    pad: bool = True
    overwrite: bool = False
    canvas: CanvasSettings = field(default_factory=CanvasSettings)


def _store_schema() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="texture_schema", node=TextureJob, provider="dmap")


def _job(cfg: Any) -> TextureJob:
    """The composed config as a :class:`TextureJob`, checked (one-line :class:`ConfigError`)."""
    from omegaconf import OmegaConf

    from dmap.cli.config import one_line_config_error, require_values
    from dmap.errors import ConfigError

    require_values(cfg, ["command", "run"])
    try:
        data = OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]), resolve=True)
    except Exception as exc:  # an interpolation that does not resolve
        raise ConfigError(one_line_config_error(exc)) from None
    job = TextureJob(**{**data, "command": TextureCommand(data["command"]),
                        "canvas": CanvasSettings(**data["canvas"])})
    if job.command == TextureCommand.layout:
        given = [k for k in ("image", "tile", "layout", "out_dir") if getattr(job, k) is not None]
        if given:
            raise ConfigError(f"{given[0]}= belongs to dmap-texture apply; layout takes run=, out= and canvas.*")
    else:
        if job.out is not None:
            raise ConfigError("out= belongs to dmap-texture layout; apply writes into out_dir=")
        if (job.image is None) == (job.tile is None):
            raise ConfigError("give image=<a painted layout> or tile=<a tile image> (one of them)")
        if not job.tile_cm > 0:
            raise ConfigError(f"tile_cm={job.tile_cm:g} must be > 0: the centimetres of fabric one tile covers")
    return job


def run(cfg: Any) -> list[Path]:
    """Run the command of a composed config; returns the paths written."""
    from dmap.apps import texture

    job = _job(cfg)
    folder = texture.load_run(job.run)
    if job.command == TextureCommand.layout:
        out = Path(job.out) if job.out is not None else folder.folder / "texture_layout.png"
        written = list(texture.write_layout(texture.layout(folder, job.canvas), out, overwrite=job.overwrite))
    else:
        out_dir = Path(job.out_dir) if job.out_dir is not None else folder.folder / "textured"
        textured = texture.apply(folder, image=job.image, tile=job.tile, tile_cm=job.tile_cm, settings=job.canvas,
                                 layout=job.layout, pad=job.pad)
        written = [texture.write_textured(textured, out_dir, body=job.body, overwrite=job.overwrite)]
        if job.body and folder.body_vertices is None:
            print(f"dmap-texture: {folder.folder} has no body.ply; the GLB holds the garment alone", file=sys.stderr)
    for path in written:
        print(f"wrote {path}")
    return written


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: ``dmap-texture <layout|apply> key=value ...``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and "=" not in argv[0] and not argv[0].startswith("-"):
        if argv[0] not in COMMANDS:
            fail(f"unknown command {argv[0]!r}; use dmap-texture layout run=... or dmap-texture apply run=... "
                 "image=...", 2)
        argv = [f"command={argv[0]}", *argv[1:]]
    if not any(a.startswith(("command=", "-")) for a in argv):
        fail("give a command: dmap-texture layout run=<folder> or dmap-texture apply run=<folder> image=<png>", 2)
    _store_schema()
    run_hydra_job(CONFIG_NAME, argv, run, check=_job)


if __name__ == "__main__":
    main()
