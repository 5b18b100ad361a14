"""Retarget a reconstruction to a new pose and shape and along a walk, and draw the before/after picture.

Run::

    python examples/retarget.py --out out/retarget_example            # the shipped example
    python examples/retarget.py --run out/my_run --out out/my_retarget  # your own dmap-reconstruct run
    python examples/retarget.py --picture docs/images/retarget_example.png

Without ``--run`` the run folder is made from the shipped synthetic example with the oracle pipeline
(``dmap.testing.oracle_pipeline``: the true garment and body, a few seconds); a ``dmap-reconstruct``
output folder works the same way. The script then calls the library as a notebook would
(``dmap.apps.retarget``):

1. ``retarget(run, pose=..., shape=...)``: the left leg forward, the right arm raised, a heavier
   body (``shape={"weight": 0.8}``), written to ``<out>/pose``;
2. ``retarget(run, motion=make_motion("walk", 60), frames=range(20, 60, 10))``: four frames of a
   walk, each starting from the previous one, written to ``<out>/walk`` (OBJ sequence, animated GLB).

The picture (``--picture``) shows, from the front, the run's garment on its body, the skinned garment
on the new body (before the relaxation; red: vertices inside the body), the relaxed one, and two
frames of the walk. The garment is coloured by panel (front blue, back orange, as in
``garment.glb``) and shaded by its normals; the body is grey.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

POSE = {"upperleg01.L": [-0.45, 0.0, 0.0], "lowerleg01.L": [0.3, 0.0, 0.0], "upperarm01.R": [0.0, 0.0, -0.6],
        "spine03": [0.1, 0.25, 0.0]}
"""Left thigh forward (rotation about the person's left-right axis), knee bent, right arm raised, torso turned."""


def make_run(folder: Path) -> Path:
    """A run folder of the oracle pipeline on the shipped example."""
    from dmap.io import write_reconstruction
    from dmap.testing import oracle_pipeline, shipped_sample

    return write_reconstruction(oracle_pipeline().run(shipped_sample().to_context()), folder)


def render(garment, body_vertices, body_faces, camera, highlight=None) -> np.ndarray:
    """``(H, W, 3)`` float image of a garment on a body seen from the front."""
    from dmap.render import render_observations

    faces = np.asarray(garment.faces, np.int64)
    obs = render_observations(camera, garment.vertices, garment.mesh_faces, np.asarray(garment.panel_uv)[faces],
                              np.asarray(garment.panel_side)[faces[:, 0]], body_vertices, body_faces, shade=False)
    g, b = obs.garment_mask[0], obs.body_mask[0] & ~obs.garment_mask[0]
    light_g = 0.35 + 0.65 * np.clip(obs.garment_normals[0][2], 0, 1)
    light_b = 0.35 + 0.65 * np.clip(obs.body_normals[0][2], 0, 1)
    front = obs.garment_coords[0][2] > 0
    colour = np.where(front[..., None], np.array([0.38, 0.55, 0.82]), np.array([0.9, 0.59, 0.31]))
    rgb = np.where(g[..., None], colour * light_g[..., None], 1.0)
    rgb = np.where(b[..., None], 0.75 * light_b[..., None] * np.ones(3), rgb)
    if highlight is not None and len(highlight):
        pix = np.floor(np.asarray(camera.project(highlight, "front")[0])).astype(int)
        ok = (pix[:, 0] >= 0) & (pix[:, 0] < rgb.shape[1]) & (pix[:, 1] >= 0) & (pix[:, 1] < rgb.shape[0])
        for x, y in pix[ok]:
            rgb[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2] = (0.85, 0.1, 0.1)
    return rgb


def picture(run: Path, posed, walk, path: Path) -> None:
    """The before/after picture: source, skinned, relaxed, and two walk frames."""
    import cv2

    from dmap.apps._runfolder import open_run_folder
    from dmap.geometry.camera import frame_garment

    source = open_run_folder(run)
    body_v, body_f = source.body_mesh
    p = posed.frames[0]
    everything = np.concatenate([body_v, p.body_vertices] + [f.body_vertices for f in walk.frames])
    camera = frame_garment(everything, 320, 240, margin=0.04)
    inside = posed_skinned_inside(posed)
    skinned = type(p.garment)(p.garment.category, p.skinned, p.garment.panel_uv, p.garment.panel_side,
                              p.garment.faces, p.garment.vertex_of_panel)
    tiles = [(render(source.garment, body_v, body_f, camera), "reconstruction"),
             (render(skinned, p.body_vertices, p.body_faces, camera, inside), f"skinned ({len(inside)} inside, red)"),
             (render(p.garment, p.body_vertices, p.body_faces, camera), "relaxed"),
             *[(render(f.garment, f.body_vertices, f.body_faces, camera), f"walk, frame {f.target.frame}")
               for f in (walk.frames[0], walk.frames[-1])]]
    images = []
    for rgb, title in tiles:
        tile = np.ascontiguousarray((np.clip(rgb, 0, 1) * 255).astype(np.uint8)[..., ::-1])
        cv2.putText(tile, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (40, 40, 40), 1, cv2.LINE_AA)
        images.append(tile)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate(images, axis=1), [cv2.IMWRITE_PNG_COMPRESSION, 9])


def posed_skinned_inside(posed) -> np.ndarray:
    """World positions of the skinned garment's vertices inside the new body."""
    from dmap.apps.retarget import BodyMesh

    frame = posed.frames[0]
    body = BodyMesh(frame.body_vertices, frame.body_faces)
    return frame.skinned[body.inside(frame.skinned)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default=None, help="a dmap-reconstruct output folder (default: the shipped example)")
    parser.add_argument("--out", default=None, help="folder for the retargeted results (default: not written)")
    parser.add_argument("--picture", default=None, help="PNG of the before/after picture")
    args = parser.parse_args(argv)

    from dmap.apps.retarget import retarget, write_retarget
    from dmap.synth.motion import make_motion

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(args.run) if args.run else make_run(Path(tmp) / "run")
        log = lambda line: print(line, file=sys.stderr)  # noqa: E731
        posed = retarget(run, pose=POSE, shape={"weight": 0.8}, log=log)
        walk = retarget(run, motion=make_motion("walk", 60), frames=range(20, 60, 10), log=log)
        skinned = posed.frames[0]
        print(f"pose and shape: penetration {100 * skinned.stats['penetration_fraction']:.2f}% of vertices, "
              f"mean |strain| {100 * skinned.stats['stretch_abs_mean']:.2f}%, {skinned.seconds['total']:.1f} s")
        if args.out:
            print("wrote", write_retarget(posed, Path(args.out) / "pose"), write_retarget(walk, Path(args.out) / "walk"))
        if args.picture:
            picture(run, posed, walk, Path(args.picture))
            print("wrote", args.picture)


if __name__ == "__main__":
    main()
