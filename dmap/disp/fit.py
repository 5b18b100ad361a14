"""The steps of the DISP fit (paper Sec. 4.3.1-2) as functions of the weights and the settings.

1. **latent fit** -- Eq. (z): the ISP latent ``z*`` whose panels cover ``M~`` tightly; its SDF on the
   UV-map cells gives the complete panel mask ``M`` (``dmap.isp.fit.fit_latent_to_mask``);
2. **rest mesh** -- ``G_rest``: the regular UV grid clipped by the SDF of ``z*`` (or, with
   ``meshing=outline``, its outline re-meshed by ``triangle``), sewn by the label field and lifted
   to 3D by the atlas ``A_Phi`` (``dmap.isp.meshing.rest_garment_from_latent``);
   steps 1-2 are :func:`fit_rest`;
3. **UV completion** -- ``U^``: reverse diffusion of ``epsilon_theta`` steered towards ``U~`` (on
   ``M~``) and ``M`` (:func:`complete`, :func:`dmap.disp.completion.complete_uv_map`); optionally
   (not in the paper) **carving** (:func:`carve`): the cells under faces that ``U^`` puts in free
   space are marked outside the panels, ``z*`` is refitted with them and ``G_rest`` meshed again;
   and the **cut** (:func:`cut`): ``G_rest`` meshed again from the SDF raised to the free-space
   distance of ``U^``, so the outline follows the masks;
4. **posed mesh** -- ``G``: every vertex of ``G_rest`` reads ``U^`` at its pattern point, seams
   averaged (``dmap.geometry.garment.posed_mesh_from_uv_map``).

:func:`fit` runs them all. The functions take the loaded networks (``dmap.disp.bundle``) and the
settings (``dmap.disp.settings``) as arguments and keep no state; the per-fit diagnostics come back
in a :class:`DISPFit`. Error messages name the override paths of the ``disp`` plugin
(``garment_prior.<setting>``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dmap.disp.bundle import DISPWeights, ISPWeights
from dmap.disp.settings import DISPSettings, Start
from dmap.errors import InputError, NumericalError
from dmap.isp.settings import LatentFitConfig

__all__ = ["STEP_NAMES", "DISPFit", "check_inputs", "rest_anchor", "fit_rest", "rest_garment", "rest_from_fit",
           "mesh_options", "mesh_pattern", "unpinch", "complete", "carve", "cut", "fit", "silhouette_distance",
           "outside", "skinned_rest_map"]

STEP_NAMES = ("latent_fit", "rest_mesh", "uv_completion", "posed_mesh")
"""Keys of :attr:`DISPFit.timings`, the four steps of the module docstring (plus ``"skinned_rest"``,
``"carve"`` and ``"cut"`` when those run)."""


@dataclass
class DISPFit:
    """What :func:`fit` returns.

    Attributes:
        result: ``GarmentEstimate``: ``rest = RestGarment(z* (D,), M (2, R, R), G_rest)`` and
            ``posed = PosedGarment(G, U^ (2, 3, R, R), mask (2, R, R))``, its ``diagnostics`` the
            other fields of this fit (``timings``, ``guidance``, ``carved``, ``cut``).
        timings: seconds of each step (keys :data:`STEP_NAMES` and the optional ones).
        guidance: the ``DISPGuidance`` of the completion (its ``history`` is ``L`` per step).
        carved: ``(2, R, R)`` bool cells that carving marked as outside the panels (``None`` when
            carving is off).
        cut: ``(2, R, R)`` bool cells of ``M`` whose centre the cut removed (observed ones never;
            ``None`` when the cut is off).
    """

    result: Any
    timings: dict = field(default_factory=dict)
    guidance: Any = None
    carved: np.ndarray | None = None
    cut: np.ndarray | None = None


def _mask(partial: Any) -> np.ndarray:
    from dmap._checks import to_numpy

    return np.asarray(to_numpy(partial.mask)).astype(bool)


# --------------------------------------------------------------------------- steps 1-2: G_rest
def check_inputs(weights: DISPWeights, partial: Any, category: str) -> None:
    """One-line :class:`InputError` for a partial map of another resolution or an uncovered category."""
    if partial.resolution != weights.resolution:
        raise InputError(f"the partial UV map has resolution R={partial.resolution} but the DISP weights at "
                         f"{weights.root} need R={weights.resolution}; set pipeline.uv_resolution={weights.resolution}")
    if category not in weights.categories:
        raise InputError(f"the DISP weights at {weights.root} do not cover category {category!r}; "
                         f"they cover: {', '.join(weights.categories)}")


def rest_anchor(isp: ISPWeights, category: str, body: Any) -> Any:
    """The rest anchor point ``(3,)`` of an ISP with ``rest_anchor="joint"`` on ``body`` (else ``None``).

    Raises:
        InputError: an anchored ISP and no body (parameters).
    """
    from dmap.isp.anchor import rest_anchor_point

    model, _ = isp.model(category)
    if model.config.rest_anchor != "joint":
        return None
    return rest_anchor_point(getattr(body, "params", None), category)


def mesh_options(settings: DISPSettings) -> dict:
    """The meshing settings of ``settings`` as keyword arguments of :func:`mesh_pattern`."""
    return {"meshing": str(settings.meshing), "edge_length": float(settings.edge_length)}


def mesh_pattern(isp: ISPWeights, z: Any, category: str, grid_resolution: int, anchor: Any, cut: Any = None,
                 meshing: str = "grid", edge_length: float = 0.0) -> Any:
    """G_rest of the latent ``z`` (``GarmentMeshData``), optionally cut (``rest_garment_from_latent``).

    Args:
        meshing, edge_length: ``DISPSettings.meshing`` and ``edge_length`` (0 = one grid cell).

    Raises:
        NumericalError: the pattern cannot be meshed.
    """
    from dmap.isp.meshing import rest_garment_from_latent

    model, isp_category = isp.model(category)
    try:
        return rest_garment_from_latent(model, z, isp_category, int(grid_resolution), anchor=anchor, cut=cut,
                                        meshing=str(meshing),
                                        edge_length=float(edge_length) or None).to_mesh_data(category)
    except ValueError as exc:
        raise NumericalError(f"DISP could not mesh the fitted pattern ({exc}); raise "
                             "garment_prior.grid_resolution or lower garment_prior.latent_fit.lambda_area") from None


def unpinch(mesh: Any) -> Any:
    """``mesh`` (``GarmentMeshData``) with a vertex of its own for each fan of faces around a bow-tie
    vertex (``dmap.isp.meshing.split_pinched_vertices``); the same mesh when it has none."""
    from dmap.isp.meshing import split_pinched_vertices
    from dmap.types import GarmentMeshData

    faces, vop, panel_source, vertex_source = split_pinched_vertices(mesh.faces, mesh.vertex_of_panel)
    if len(vertex_source) == len(mesh.vertices):
        return mesh
    return GarmentMeshData(category=mesh.category, vertices=np.asarray(mesh.vertices)[vertex_source],
                           panel_uv=np.asarray(mesh.panel_uv)[panel_source],
                           panel_side=np.asarray(mesh.panel_side)[panel_source], faces=faces, vertex_of_panel=vop)


def rest_from_fit(isp: ISPWeights, fitted: Any, category: str, grid_resolution: int, anchor: Any,
                  timings: dict | None = None, meshing: str = "grid", edge_length: float = 0.0) -> Any:
    """Checks a latent fit (``LatentFitResult``) and meshes its pattern into ``RestGarment(z*, M, G_rest)``.

    Args:
        timings: if given, receives the seconds of ``rest_mesh``.
        meshing, edge_length: as :func:`mesh_pattern`.

    Raises:
        NumericalError: NaN in the latent, an empty panel, or a pattern that cannot be meshed.
    """
    import torch

    from dmap.types import RestGarment

    z = fitted.latent
    if not bool(torch.isfinite(z).all()):
        raise NumericalError("the DISP latent fit (Eq. z) produced NaN; lower garment_prior.latent_fit.lr")
    panel_mask = np.asarray(fitted.panel_mask.cpu().numpy()).astype(bool)
    empty = [n for p, n in ((0, "front"), (1, "back")) if not panel_mask[p].any()]
    if empty:
        raise NumericalError(f"the DISP latent fit left the {empty[0]} panel empty; lower "
                             "garment_prior.latent_fit.lambda_area or check the partial mask")
    t0 = time.perf_counter()
    rest_mesh = mesh_pattern(isp, z, category, grid_resolution, anchor, meshing=meshing, edge_length=edge_length)
    if timings is not None:
        timings["rest_mesh"] = time.perf_counter() - t0
    latent = z.detach().cpu().numpy().astype(np.float32).reshape(-1)
    return RestGarment(latent, panel_mask, rest_mesh)


def fit_rest(isp: ISPWeights, partial: Any, category: str, latent_fit: LatentFitConfig, grid_resolution: int,
             anchor: Any = None, timings: dict | None = None, meshing: str = "grid", edge_length: float = 0.0) -> Any:
    """Steps 1-2: z* by Eq. (z) from M~, the complete panel mask M and G_rest.

    Args:
        isp: the bundle's ISP.
        partial: ``PartialUVMap`` (only its mask M~ ``(2, R, R)`` is read).
        category: garment category.
        latent_fit: settings of the latent fit.
        grid_resolution: cells per side of the meshing grid.
        anchor: the rest anchor point (:func:`rest_anchor`) of an anchored ISP, else ``None``.
        timings: if given, receives the seconds of ``latent_fit`` and ``rest_mesh``.
        meshing, edge_length: how G_rest is meshed (:func:`mesh_pattern`).

    Returns:
        ``RestGarment(z* (D,), M (2, R, R) bool, G_rest)``.

    Raises:
        InputError: a category the ISP does not cover.
        NumericalError: NaN in the latent fit, an empty fitted panel, or a pattern that cannot be
            meshed.
    """
    import torch

    from dmap.isp.fit import fit_latent_to_mask

    model, isp_category = isp.model(category)
    t0 = time.perf_counter()
    fitted = fit_latent_to_mask(model, torch.as_tensor(_mask(partial)), isp_category, latent_fit)
    if timings is not None:
        timings["latent_fit"] = time.perf_counter() - t0
    return rest_from_fit(isp, fitted, category, grid_resolution, anchor, timings, meshing, edge_length)


def rest_garment(isp: ISPWeights, partial: Any, category: str, body: Any, settings: DISPSettings | None = None,
                 timings: dict | None = None) -> Any:
    """Steps 1-2 for ``body``: :func:`fit_rest` with the rest anchor on ``body`` (:func:`rest_anchor`).

    The rest garment of the DISP fit, for those that need it alone (the ISP and nearest-fill
    baselines, scripts).

    Args:
        settings: the ``latent_fit``, ``grid_resolution``, ``meshing`` and ``edge_length`` to use
            (default: ``DISPSettings()``'s, those of the ``disp`` prior).
        timings: if given, receives the seconds of ``latent_fit`` and ``rest_mesh``.

    Returns:
        ``RestGarment(z* (D,), M (2, R, R) bool, G_rest)``.

    Raises:
        InputError: a category the ISP does not cover; no body (parameters) for an anchored ISP.
        NumericalError: as :func:`fit_rest`.
    """
    settings = DISPSettings() if settings is None else settings
    return fit_rest(isp, partial, category, settings.latent_fit, settings.grid_resolution,
                    rest_anchor(isp, category, body), timings, **mesh_options(settings))


# ------------------------------------------------------------------------------- free space
def outside(silhouette: Any, points: Any) -> Any:
    """Carving's and the cut's free-space distance of ``points`` (torch ``(N, 3)``), metres ``(N,)``.

    Without occluders, the minimum over the views: a view whose body hides the point would count
    it as outside. With them (``free_space_occlusion``) a view that cannot see the point already
    says 0, so the maximum: out as soon as one view that can see it shows free space there.
    """
    return silhouette(points, reduce="max" if silhouette.occluder_depth else "min")


def silhouette_distance(camera: Any, silhouettes: Any, body: Any = None) -> Any:
    """The free-space distance images from the camera and the garment masks of the views.

    Args:
        camera: the camera U~ was back-projected with (``Observations.camera``).
        silhouettes: ``{view: (H, W) bool}`` of the back-projected views (``Observations.silhouettes``).
        body: with it (``free_space_occlusion``), its depth images of the views that have a mask
            mark where the body hides fabric.

    Returns:
        A ``dmap.geometry.silhouette.SilhouetteDistance``.

    Raises:
        InputError: no camera or masks, or they do not fit together.
    """
    from dmap.geometry.silhouette import SilhouetteDistance

    if camera is None or not silhouettes:
        raise InputError("garment_prior.guidance.silhouette_weight > 0 needs the camera and garment masks of the "
                         "observations (the pipeline passes them); set it to 0")
    occluders = None
    if body is not None:
        occluders = {view: getattr(body, f"depth_{view}") for view in silhouettes}
    try:
        return SilhouetteDistance(camera, silhouettes, occluders)
    except ValueError as exc:
        raise InputError(f"garment_prior.guidance.silhouette_weight: {exc}") from None


def skinned_rest_map(rest_mesh: Any, body: Any, region: np.ndarray, resolution: int, k: int, smoothing: int,
                     local: bool = False) -> np.ndarray:
    """G_rest skinned to ``body`` as a UV map ``(2, 3, R, R)`` valid on every cell of ``region``.

    In the world frame, or with ``local`` in the body's own frame (that of ``body_frame(body)``).

    Raises:
        NumericalError: the skinned garment does not cover ``region``.
    """
    from dmap.geometry.skinning import skin_rest_garment, skin_rest_garment_local
    from dmap.geometry.uvmap import rasterize_garment

    if local:
        posed = skin_rest_garment_local(rest_mesh, getattr(body, "params", None), k=k, smoothing=smoothing)
    else:
        posed = skin_rest_garment(rest_mesh, body, k=k, smoothing=smoothing)
    try:
        return rasterize_garment(rest_mesh, posed, int(resolution), region)
    except ValueError as exc:
        raise NumericalError(f"DISP: {exc}; raise garment_prior.grid_resolution") from None


# ------------------------------------------------------------------------------ step 3: U^
def complete(weights: DISPWeights, settings: DISPSettings, partial: Any, category: str, rest: Any, body: Any,
             frame: Any, silhouette: Any, timings: dict) -> tuple[np.ndarray, np.ndarray, Any]:
    """Step 3: ``U^`` by guided reverse diffusion from U~, M~ and M, in the prior's frame.

    A body-frame prior (``frame``, ``dmap.geometry.frames.body_frame`` of the body) completes U~ in
    the body's frame; a residual prior completes U~ minus G_rest skinned to ``body`` with the
    bundle's skinning settings and adds that garment back. The result is in the world frame.

    Args:
        rest: the ``RestGarment`` of steps 1-2.
        frame: the body frame of a body-frame prior, else ``None``.
        silhouette: the free-space distance (:func:`silhouette_distance`) when the guidance uses
            it, else ``None``.
        timings: receives ``uv_completion`` (and ``skinned_rest`` when G_rest is skinned).

    Returns:
        ``(uv_map (2, 3, R, R) float32 metres, uv_mask (2, R, R) bool, guidance)``.

    Raises:
        NumericalError: NaN from the sampler or an empty map.
    """
    from dmap._checks import to_numpy
    from dmap.disp.completion import complete_uv_map

    w, start = weights, settings.start
    t0 = time.perf_counter()
    panel_mask, partial_mask = rest.panel_mask, _mask(partial)
    partial_uv = np.asarray(to_numpy(partial.positions), dtype=np.float32)
    region = panel_mask | partial_mask
    initial_uv = base = None
    # the skinned G_rest, built directly in the prior's frame (the body's own one, or the world)
    if w.target == "residual":  # the prior models U minus G_rest skinned with its own weights
        base = skinned_rest_map(rest.mesh, body, region, partial.resolution, int(w.skinning["k"]),
                                int(w.skinning["smoothing"]), local=frame is not None)
    elif start.kind == Start.skinned_rest:
        initial_uv = skinned_rest_map(rest.mesh, body, region, partial.resolution, start.skin_k,
                                      start.skin_smoothing, local=frame is not None)
    if base is not None or initial_uv is not None:
        timings["skinned_rest"] = time.perf_counter() - t0
        t0 = time.perf_counter()
    if frame is not None:
        partial_uv = frame.uv_to_local(partial_uv, partial_mask)
    if base is not None:
        partial_uv = np.where(partial_mask[:, None], partial_uv - base, partial_uv)
        if start.kind == Start.skinned_rest:  # the skinned rest garment itself: a zero residual
            initial_uv = np.where(region[:, None], np.zeros_like(base), -1.0).astype(np.float32)
    uv_map, uv_mask, guidance = complete_uv_map(
        w.prior, partial_uv, partial_mask, panel_mask, category, w.normaliser, settings, schedule=w.schedule,
        initial_uv=initial_uv, silhouette=silhouette, base=base,
        to_world=None if frame is None else (frame.rotation, np.asarray(frame.translation)))
    uv_map = uv_map.numpy().astype(np.float32)
    uv_mask = uv_mask.numpy().astype(bool)
    if base is not None:  # back to positions; the skinned rest garment exists inside M and M~ only
        uv_mask = uv_mask & region
        uv_map = np.where(uv_mask[:, None], uv_map + base, -1.0).astype(np.float32)
    if frame is not None:
        uv_map = frame.uv_to_world(uv_map, uv_mask & np.isfinite(uv_map).all(axis=1))
    if not np.isfinite(uv_map).all():
        raise NumericalError("the DISP sampler produced NaN or infinite UV positions; lower "
                             "garment_prior.guidance.rho or use more garment_prior.sampler.num_steps")
    if not uv_mask.any():
        raise NumericalError("the DISP sampler produced an empty UV map; use "
                             "garment_prior.output_mask=panel")
    timings["uv_completion"] = time.perf_counter() - t0
    return uv_map, uv_mask, guidance


def carve(isp: ISPWeights, settings: DISPSettings, partial: Any, category: str, anchor: Any, rest: Any,
          uv_map: np.ndarray, uv_mask: np.ndarray, silhouette: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
    """Step 3b, silhouette carving (``carving.distance``): refits z* with the UV cells under the faces
    of G that lie in free space marked as outside the panels, and re-meshes G_rest.

    Args:
        rest: the ``RestGarment`` to carve.
        uv_map, uv_mask: ``U^`` ``(2, 3, R, R)`` and its mask ``(2, R, R)``.
        silhouette: the free-space distance (:func:`silhouette_distance`).

    Returns:
        ``(rest, uv_map, uv_mask, carved)`` with the new pattern; ``U^`` is kept on the cells of the
        new ``M``, its other cells are emptied, and cells that the refit added are filled from the
        kept ones (``panel_positions_from_uv_map`` at their centres), so the mask is ``M``;
        ``carved`` ``(2, R, R)`` bool are the cells marked outside.

    Raises:
        NumericalError: carving removed a whole panel of the completed map.
    """
    import torch

    from dmap.geometry.garment import panel_positions_from_uv_map
    from dmap.geometry.uvmap import cell_centers, side_to_panel, uv_to_cell
    from dmap.isp.fit import fit_latent_to_mask

    c = settings.carving
    model, isp_category = isp.model(category)
    partial_mask = _mask(partial)
    r = partial_mask.shape[-1]
    threshold, trade = float(c.distance), float(c.trade)
    carved = np.zeros_like(partial_mask)
    for _ in range(int(c.rounds)):
        mesh = rest.mesh
        puv, pside = np.asarray(mesh.panel_uv, np.float64), np.asarray(mesh.panel_side)
        faces = np.asarray(mesh.faces, np.int64)
        pos = panel_positions_from_uv_map(puv, pside, uv_map, uv_mask & rest.panel_mask)
        centroids = torch.from_numpy(pos[faces].mean(axis=1).astype(np.float32))
        with torch.no_grad():
            free = outside(silhouette, centroids).numpy() > threshold
        # the UV cell under each free face's centroid, unless observed or already outside
        row, col = uv_to_cell(puv[faces[free]].mean(axis=1), r)
        i = np.clip(np.floor(row + 0.5).astype(np.int64), 0, r - 1)
        j = np.clip(np.floor(col + 0.5).astype(np.int64), 0, r - 1)
        k = side_to_panel(pside[faces[free, 0]])
        new = np.zeros_like(carved)
        new[k, i, j] = True
        new &= ~partial_mask & ~carved
        if not new.any():
            break
        carved |= new
        # a refit may give up at most carving.trade observed cells per carved cell it removes;
        # one that gives up more is repeated with half the weight, and carving stops if none passes
        covered = int((rest.panel_mask & partial_mask).sum())
        carved_in = rest.panel_mask & carved
        weight, fitted = float(c.weight), None
        for _try in range(4):
            trial = fit_latent_to_mask(model, torch.as_tensor(partial_mask), isp_category, settings.latent_fit,
                                       outside_mask=torch.as_tensor(carved),
                                       init_latent=torch.as_tensor(rest.latent), outside_weight=weight)
            trial_mask = trial.panel_mask.numpy()
            lost = covered - int((trial_mask & partial_mask).sum())
            removed = int((carved_in & ~trial_mask).sum())
            if removed == 0:  # a weaker weight would not remove more
                break
            if lost <= trade * removed:
                fitted = trial
                break
            weight /= 2.0
        if fitted is None:
            break
        rest = rest_from_fit(isp, fitted, category, settings.grid_resolution, anchor,  # timed as part of "carve"
                             **mesh_options(settings))
    kept = uv_mask & rest.panel_mask
    if not kept[0].any() or not kept[1].any():
        raise NumericalError("DISP silhouette carving removed a whole panel of the completed map; raise "
                             "garment_prior.carving.distance or set it to 0")
    out = np.where(kept[:, None], uv_map, -1.0).astype(np.float32)
    grown = rest.panel_mask & ~kept  # cells the refit added: extrapolated from the kept ones
    if grown.any():
        k, i, j = np.nonzero(grown)
        u, v = cell_centers(r)
        pos = panel_positions_from_uv_map(np.stack([u[j], v[i]], 1), np.where(k == 0, 1, -1), out, kept)
        out[k, :, i, j] = pos
    return rest, out, rest.panel_mask.copy(), carved


def cut(isp: ISPWeights, settings: DISPSettings, partial: Any, category: str, anchor: Any, rest: Any,
        uv_map: np.ndarray, uv_mask: np.ndarray, silhouette: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
    """Step 3c, the silhouette cut (``carving.cut``): re-meshes G_rest from the panel SDF raised to
    the free-space distance of ``U^`` at the meshing grid's nodes.

    Args:
        as :func:`carve`.

    Returns:
        ``(rest, uv_map, uv_mask, removed)``: ``rest`` with the cut mesh and ``M`` (cells whose centre
        is cut leave it), ``U^`` and its mask restricted to the new ``M``, and ``removed`` ``(2, R, R)``
        bool, the cells of ``M`` whose centre the cut removed (observed ones never).

    Raises:
        NumericalError: the cut removed a whole panel.
    """
    import torch

    from dmap.geometry.garment import keep_faces, panel_positions_from_uv_map, posed_mesh_from_uv_map
    from dmap.geometry.uvmap import cell_centers, uv_to_cell
    from dmap.isp.sdf import grid_nodes
    from dmap.types import RestGarment

    level = float(settings.carving.cut)
    partial_mask = _mask(partial)
    r = partial_mask.shape[-1]
    valid = uv_mask & rest.panel_mask
    # metres per UV unit of this garment (median edge ratio of G_rest), to put the free-space
    # distance in the SDF's units
    mesh = rest.mesh
    puv, faces = np.asarray(mesh.panel_uv, np.float64), np.asarray(mesh.faces, np.int64)
    vert = np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.vertex_of_panel)]
    e_uv = np.linalg.norm(puv[faces] - puv[np.roll(faces, 1, axis=1)], axis=-1).ravel()
    e_3d = np.linalg.norm(vert[faces] - vert[np.roll(faces, 1, axis=1)], axis=-1).ravel()
    scale = float(np.median(e_3d[e_uv > 0] / e_uv[e_uv > 0]))

    def field(uv: np.ndarray, p: int) -> np.ndarray:
        """Cut values (UV units, > 0 cut) at points ``uv (N, 2)`` of panel ``p``."""
        side = np.full(len(uv), 1 if p == 0 else -1)
        if not valid[p].any():
            return np.full(len(uv), -1.0)
        pos = panel_positions_from_uv_map(uv, side, uv_map, valid)
        with torch.no_grad():
            dist = outside(silhouette, torch.from_numpy(pos.astype(np.float32))).numpy()
        out = (dist.astype(np.float64) - level) / scale
        # the centres of observed cells (where U~ was seen) are kept; the rest of an observed
        # cell's square is extrapolated fabric and may be cut like any other
        row, col = uv_to_cell(uv, r)
        i, j = np.floor(row + 0.5).astype(np.int64), np.floor(col + 0.5).astype(np.int64)
        near = (np.abs(row - i) < 0.25) & (np.abs(col - j) < 0.25) & (i >= 0) & (i < r) & (j >= 0) & (j < r)
        seen = near.copy()
        seen[near] = partial_mask[p, i[near], j[near]]
        return np.where(seen, np.minimum(out, -1.0 / r), out)

    g = int(settings.grid_resolution)
    nodes = grid_nodes(g).reshape(-1, 2)
    cut_field = np.stack([field(nodes, p).reshape(g + 1, g + 1) for p in (0, 1)])
    u, v = cell_centers(r)
    centres = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)
    keep = np.stack([field(centres, p).reshape(r, r) <= 0 for p in (0, 1)])
    panel_mask = rest.panel_mask & keep
    removed = rest.panel_mask & ~keep
    if not panel_mask[0].any() or not panel_mask[1].any():
        raise NumericalError("the DISP silhouette cut removed a whole panel; raise garment_prior.carving.cut "
                             "or set it to 0")
    mesh = mesh_pattern(isp, rest.latent, category, g, anchor, cut=cut_field, **mesh_options(settings))
    uv_mask = uv_mask & panel_mask
    uv_map = np.where(uv_mask[:, None], uv_map, -1.0).astype(np.float32)
    # faces whose centroid on U^ is still out (their corners lie on two parts that are each on
    # the masks, a sleeve and the torso, two legs: they span the gap) are dropped
    posed = posed_mesh_from_uv_map(mesh, uv_map, uv_mask)
    centroids = np.asarray(posed.vertices, np.float32)[np.asarray(posed.mesh_faces)].mean(axis=1)
    with torch.no_grad():
        spanning = outside(silhouette, torch.from_numpy(centroids)).numpy() > level
    if spanning.any() and not spanning.all():
        mesh = keep_faces(mesh, ~spanning)
        if str(settings.meshing) == "outline":  # where a dropped strip ends in a point: no bow tie
            mesh = unpinch(mesh)
    return RestGarment(rest.latent, panel_mask, mesh), uv_map, uv_mask, removed


# ------------------------------------------------------------------------------ the whole fit
def fit(weights: DISPWeights, settings: DISPSettings, partial: Any, category: str, body: Any,
        camera: Any = None, silhouettes: Any = None) -> DISPFit:
    """Recover z*, M, G_rest from M~ and complete U~ into U^ and G (paper Sec. 4.3.1-2).

    Args:
        weights: the loaded bundle.
        settings: the DISP settings.
        partial: ``PartialUVMap``: U~ ``(2, 3, R, R)`` metres and M~ ``(2, R, R)`` bool.
        category: garment category.
        body: the body estimate: a prior trained in the body frame (``DISPWeights.frame``)
            completes ``U~`` in the frame of this body (``dmap.geometry.frames.body_frame``); a
            residual prior (``DISPWeights.target``) completes ``U~`` minus G_rest skinned to this
            body with the bundle's skinning settings, and adds that garment back; an anchored ISP
            places G_rest on it; its depth images mark where it hides fabric
            (``free_space_occlusion``).
        camera, silhouettes: the camera and the garment masks of the back-projected views
            (``Observations.camera``, ``Observations.silhouettes``), for the free-space term,
            carving and the cut.

    Returns:
        The :class:`DISPFit`.

    Raises:
        InputError: wrong resolution or unknown category; no body for a body-frame prior or an
            anchored ISP; no masks for a setting that needs them.
        NumericalError: NaN in the latent fit or the sampler, or an empty fitted panel.
    """
    from dmap.geometry.garment import posed_mesh_from_uv_map
    from dmap.types import GarmentEstimate, PosedGarment

    w = weights
    frame = None  # the prior's frame (a body-frame prior), estimated before any work is done
    if w.frame == "body":
        from dmap.geometry.frames import body_frame

        frame = body_frame(body)
    timings: dict[str, float] = {}
    check_inputs(w, partial, category)
    anchor = rest_anchor(w.isp, category, body)
    rest = fit_rest(w.isp, partial, category, settings.latent_fit, settings.grid_resolution, anchor, timings,
                    **mesh_options(settings))

    occluders = body if settings.free_space_occlusion else None
    silhouette = None
    if settings.guidance.silhouette_weight > 0:
        silhouette = silhouette_distance(camera, silhouettes, occluders)
    uv_map, uv_mask, guidance = complete(w, settings, partial, category, rest, body, frame, silhouette, timings)

    # 3b, 3c. (not in the paper) silhouette carving and cut of the pattern.
    carved = removed = None
    c = settings.carving
    if (c.distance > 0 or c.cut > 0) and silhouette is None:
        silhouette = silhouette_distance(camera, silhouettes, occluders)
    if c.distance > 0:
        t0 = time.perf_counter()
        rest, uv_map, uv_mask, carved = carve(w.isp, settings, partial, category, anchor, rest, uv_map, uv_mask,
                                              silhouette)
        timings["carve"] = time.perf_counter() - t0
    if c.cut > 0:
        t0 = time.perf_counter()
        rest, uv_map, uv_mask, removed = cut(w.isp, settings, partial, category, anchor, rest, uv_map, uv_mask,
                                             silhouette)
        timings["cut"] = time.perf_counter() - t0

    # 4. G: the vertices of G_rest moved onto U^.
    t0 = time.perf_counter()
    posed_mesh = posed_mesh_from_uv_map(rest.mesh, uv_map, uv_mask)
    timings["posed_mesh"] = time.perf_counter() - t0
    diagnostics = {"timings": timings, "guidance": guidance, "carved": carved, "cut": removed}
    result = GarmentEstimate(rest, PosedGarment(posed_mesh, uv_map, uv_mask), diagnostics)
    return DISPFit(result, timings, guidance, carved, removed)
