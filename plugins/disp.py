"""The ``disp`` garment prior: ISP + a UV-map diffusion prior, fitted by manifold guidance.

DISP (paper Sec. 3) is the Implicit Sewing Pattern model (rest garment) together with a diffusion
model ``epsilon_theta`` over UV position maps (posed garment). Fitting it to the partial UV map
``U~`` and mask ``M~`` back-projected from the image (Sec. 4.3.1-2) takes four steps:

1. **latent fit** -- Eq. (z): the ISP latent ``z*`` whose panels cover ``M~`` tightly; its SDF on the
   UV-map cells gives the complete panel mask ``M`` (``dmap.isp.fit.fit_latent_to_mask``);
2. **rest mesh** -- ``G_rest``: the regular UV grid clipped by the SDF of ``z*``, sewn by the label
   field and lifted to 3D by the atlas ``A_Phi`` (``dmap.isp.meshing.rest_garment_from_latent``);
3. **UV completion** -- ``U^``: reverse diffusion of ``epsilon_theta`` steered towards ``U~`` (on
   ``M~``) and ``M`` by the guidance of Eqs. (guided_loss, guidance)
   (``dmap.diffusion.guidance.complete_uv_map``);
   optionally (not in the paper, ``carve_distance > 0``) **carving**: the cells under faces that
   ``U^`` puts in free space (outside the garment masks of the views that can see it) are marked
   outside the panels, ``z*`` is refitted with them and ``G_rest`` meshed again (timing key ``"carve"``); and (not in
   the paper, ``carve_cut > 0``) the **cut**: ``G_rest`` meshed again from the SDF raised to the
   free-space distance of ``U^``, so the outline follows the masks (timing key ``"cut"``);
4. **posed mesh** -- ``G``: every vertex of ``G_rest`` reads ``U^`` at its pattern point, seams averaged
   (``dmap.geometry.garment.posed_mesh_from_uv_map``).

Weights come as one bundle folder (``dmap.weights``; sha256-checked before anything is read)::

    manifest.json
    isp.safetensors, isp.json          ISP (dmap.isp.networks.save_isp), covering >= 1 category;
                                       or isp/<category>.safetensors + .json, one per category
    prior/model.safetensors            the UV prior (dmap.diffusion.unet.save_denoiser)
    prior/config.json                  its UNetConfig + metadata ("schedule", "normaliser",
                                       "frame": "world" (default) or "body", ...)
    prior/normaliser.json              optional; read before the metadata: either the
                                       UVNormaliser dict or {"normaliser": ..., "uv_resolution": R,
                                       "schedule": ...}

The UV resolution ``R`` of the bundle is ``uv_resolution`` (or ``resolution``) of
``prior/normaliser.json``, else of the prior's metadata, else the height of the UNet's
``sample_size`` ``(R, 2R)``.

This module stays cheap to import: torch and the model code are imported when the stage is built.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

from dmap.errors import ConfigError, InputError, ModelFileError, NumericalError
from dmap.hookspecs import hookimpl
from dmap_plugins.assets import DEFAULT_WEIGHTS

__all__ = ["DISPConfig", "DISPPrior", "DISPWeights", "load_disp_weights"]

_SAMPLERS = ("ddim", "ddpm")
_GUIDANCE = ("exact", "jacobian_free")
_OUTPUT_MASKS = ("panel", "intersect", "predicted")
_INITS = ("mean", "iou", "objective")
_STARTS = ("noise", "nearest_fill", "skinned_rest")
_RHO_SCHEDULES = ("constant", "sqrt_alpha_bar")
_DEVICES = ("auto", "cpu", "cuda")
STEP_NAMES = ("latent_fit", "rest_mesh", "uv_completion", "posed_mesh")
"""Keys of :attr:`DISPPrior.timings`, the four steps of the module docstring (plus ``"carve"`` and
``"skinned_rest"`` when those run)."""


@dataclass
class DISPConfig:
    """Settings of the DISP prior.

    Attributes:
        weights: the weight bundle: a folder or an asset URI (``builtin://weights/disp-v4`` is
            resolved to ``plugins/assets/weights/disp-v4`` by the assets plugin).
        uv_resolution: ``R`` the inputs must have; must equal the bundle's. 0 accepts the bundle's.
        iterations: Adam iterations of the Eq. (z) latent fit.
        lr: Adam learning rate of the latent fit.
        lambda_area: weight of the area term of Eq. (z) (per cell, relative to the hinge).
        lambda_z: weight of ``||z||_2`` in Eq. (z).
        init: start of the latent fit: ``"mean"`` (mean training latent), ``"iou"`` or
            ``"objective"`` (best training latent by mask IoU / by Eq. (z)).
        hinge_margin: ``m`` of the Eq. (z) hinge, in SDF units (UV units, a cell is ``2 / R``):
            observed cell centres are pushed to ``s <= -m``, so ``m`` of half a cell lets the
            panel reach the outer edge of its observed cells instead of their centres (0 = the
            paper's hinge).
        grid_resolution: cells per side of the UV grid that is clipped into ``G_rest``. The
            posed mesh reads U^ at these vertices, so the grid sets how finely the mesh follows the
            R x R map and the panel outline (the SDF's zero level). A finer grid pays off when U^
            is accurate and hurts when it is noisy: with ``disp-v4`` and the true mapping, the
            skinned start (``experiment=disp_from_skinned``, which sets 128) gains silhouette IoU
            and CD at 128 against 64, while the completion from noise (this default) loses normal
            consistency, its cell-to-cell noise no longer averaged by coarse vertices
            (``docs/results.md`` has both). Twice the grid per side gives about four times the
            vertices.
        sampler: ``"ddim"`` or ``"ddpm"``.
        steps: sampler steps (network evaluations).
        eta: DDIM stochasticity (0 = deterministic, 1 = the DDPM posterior noise on the
            shortened schedule). *Deviation* from DDIM's usual 0: the default is 1; with disp-v1
            on 12 validation garments (25 steps, Jacobian-free, ``rho_schedule=sqrt_alpha_bar``)
            CD 1.69 vs 2.55 cm with both views and 5.1 vs 7.2 cm front only; with 50 steps eta = 1
            was worse (4.2 vs 2.6 cm), so the two are tuned together
            (``benchmarks/disp_prior.py --split val --per-category 3 --ddim-steps 25 50
            --fit-iterations 50 --modes jacobian_free [--front-only] --set eta=0.0|1.0``).
        guidance_mode: ``"exact"`` (through the UNet, as in the paper) or ``"jacobian_free"``
            (``eps`` held constant: no backward pass, about half the cost per step). The default
            is ``"jacobian_free"`` because with the shipped prior (disp-v1) exact guidance is
            worse: with a constant rho and eta = 0 it did not converge (4 validation garments,
            both views, 25 DDIM steps: 13.9 cm at the automatic rho, 9.0 cm at rho = 3, against
            3.8 cm Jacobian-free); with the current defaults it gives 2.26 cm against 1.59 cm on
            the 4 test garments of docs/benchmarks.md (``benchmarks/disp_prior.py --per-category 1``);
            with the residual prior of disp-v4 the two are close there (0.97 vs 0.90 cm, exact
            1.4 times slower).
        rho: guidance step size; 0 = automatic (``dmap.diffusion.guidance.default_rho``:
            ``2.5 |M~| / steps``).
        rho_schedule: ``"constant"`` (the paper) or ``"sqrt_alpha_bar"`` (``rho`` scaled by
            ``sqrt(alpha_bar_t)``, so the correction does not grow as the noise level rises;
            ``dmap.diffusion.guidance.DISPGuidance``). *Deviation*: the default is
            ``"sqrt_alpha_bar"``; with 25 DDIM steps a constant ``rho`` kicks ``x_t`` up to 160x
            harder in the first (noisiest) steps than in the last ones. With disp-v1 on 4 validation
            garments (Jacobian-free, automatic rho) it lowered CD from 3.8 to 2.64 cm with both views
            and from 13.5 to 7.0 cm with the front view only; the automatic rho was the best of
            30, 100, auto, 500, 1000 (7.2, 3.2, 2.6, 5.9, 11.1 cm)
            (``benchmarks/disp_prior.py --split val --per-category 1 --ddim-steps 25
            --fit-iterations 50 [--front-only] --set rho_schedule=constant|sqrt_alpha_bar [--set rho=R]``).
        normalise_step: DPS step rule ``rho / L``.
        output_mask: mask of ``U^``: ``"panel"`` (default) = ISP's ``M``, so ``U^`` has a position in
            every cell of the recovered pattern and each vertex of ``G_rest`` (whose pattern is ``M``)
            reads its own cell; ``"predicted"`` (the prior's own mask channel) or ``"intersect"``
            leave holes wherever the prior's mask disagrees with ``M``, and the vertices there
            would fall back to the nearest filled cell, flattening the garment.
        start: ``"noise"`` (the paper: reverse diffusion from pure noise) or ``"nearest_fill"``
            (SDEdit: U~ completed by nearest-neighbour filling inside ``M``, noised to
            ``strength * T``, then the remaining sampler steps with the same guidance) or
            ``"skinned_rest"`` (the same SDEdit from G_rest skinned to the body estimate -- the ISP
            baseline's garment, ``dmap.geometry.skinning.skin_rest_garment`` -- rasterised into
            ``M`` and moved smoothly onto U~ where U~ is observed,
            ``dmap.geometry.uvmap.blend_observations``). Not in the paper, which starts from noise.
        strength: fraction of the schedule run from the ``"nearest_fill"`` or ``"skinned_rest"``
            start.
        skin_k, skin_smoothing: skinning of the ``"skinned_rest"`` start (as ``isp_skinning``). A
            residual prior skins with the settings it was trained with instead, and its
            ``"skinned_rest"`` start is the zero residual.
        keep_observed: replace ``U^`` by ``U~`` on the observed cells after sampling (data
            consistency, not in the paper; default off).
        silhouette_weight: weight of the free-space term of the guidance (not in the paper; 0 =
            off): every cell of ``M`` is pulled back inside the garment masks of the observed
            views (``PartialUVMap.silhouettes``), in proportion to how far out it is up to 5 cm
            and with a bounded pull beyond (a Huber penalty; ``dmap.diffusion.guidance.DISPGuidance``,
            ``dmap.geometry.silhouette.SilhouetteDistance``).
        free_space_occlusion: the body hides fabric (default on; ``false`` is the behaviour
            before it existed): where a view shows the body, a point more than 5 mm behind the
            body's surface (the body estimate's depth image, ``BodyEstimate.depth_front`` /
            ``depth_back``) is hidden in that view, which then says nothing about it, in the
            free-space term, carving and the cut alike; carving and the cut then take the
            *maximum* over the views (out as soon as a view that can see the point shows free
            space there) instead of the minimum. Without it the front mask pulls fabric that only
            the back view sees (a back hem behind the thighs, the inside of a collar behind the
            neck, the back of a sleeve behind the arm) towards the front garment pixels, and the
            hem ends short.
        carve_distance: silhouette carving (not in the paper; 0 = off), in metres. After the
            completion, each face of G whose centroid lies further than this outside the garment
            masks of *every* view (free space; the minimum over the views, so fabric that the
            body hides in one view is kept; with ``free_space_occlusion`` the maximum over the
            views that can see it) marks the UV cell under its pattern centroid as
            outside the panels (unless the cell is observed); z* is refitted from the first z*
            with the mirrored hinge on those cells (``dmap.isp.fit.fit_latent_to_mask``,
            ``outside_mask``) and G_rest is meshed again; G reads the same ``U^``. It removes
            fabric that the fitted pattern has and the garment has not, such as a web between
            trouser legs or under the arms, whose faces span the gap even where the free-space
            guidance pulled its cells onto the masks.
        carve_rounds: how many times carving may repeat (each round looks at the faces of the new
            pattern; it stops early when no new cell is found).
        carve_weight: weight of the carved cells' hinge in the refit, relative to the observed
            cells' (``LatentFitConfig.outside_weight``).
        carve_trade: observed fabric is worth more than carved space: a refit may give up at most
            this many observed cells (that the pattern covered before it) per carved cell that it
            removes from the pattern; one that gives up more is repeated with half the weight (up
            to four tries), and carving stops when none passes. (A strong weight can bend the
            whole latent and shrink the panels off observed fabric; a weak one leaves a long
            trouser leg in place.)
        carve_cut: silhouette cut (not in the paper; 0 = off), in metres. After the completion
            (and carving, if on), the pattern is cut where the garment that ``U^`` places there
            lies further than this outside the masks (of every view, or with
            ``free_space_occlusion`` of any view that can see it): the panel SDF is raised to
            the free-space distance of each meshing-grid node's point on ``U^`` (in UV units,
            ``dmap.isp.meshing.rest_garment_from_latent``, ``cut``) and G_rest is meshed again,
            so the new boundary follows the silhouette between the grid nodes. The centres of
            observed cells are never cut (the rest of their square, which the hinge margin adds
            and ``U^`` extrapolates, may be). Faces of the cut mesh whose centroid on ``U^`` is
            still further out are dropped: their corners lie on two parts that are each on the
            masks (a sleeve and the torso, two legs), so they span the gap between them. Unlike
            carving it needs no refit and reaches notches that the ISP's latent space cannot draw
            (an underarm or crotch corner); ``z*`` then describes the pattern before the cut
            (``RestGarment.panel_mask`` and ``mesh`` are the cut one).
        seed: seed of the sampler's noise.
        device: ``"auto"`` (CUDA if available), ``"cpu"`` or ``"cuda"``.
        threads: torch CPU threads (0 = leave torch's setting).
    """

    name: str = "disp"
    weights: str = DEFAULT_WEIGHTS
    uv_resolution: int = 0
    iterations: int = 50
    lr: float = 3e-2
    lambda_area: float = 0.005
    lambda_z: float = 1e-3
    init: str = "mean"
    hinge_margin: float = 0.0
    grid_resolution: int = 64
    sampler: str = "ddim"
    steps: int = 25
    eta: float = 1.0
    guidance_mode: str = "jacobian_free"
    rho: float = 0.0
    rho_schedule: str = "sqrt_alpha_bar"
    normalise_step: bool = False
    output_mask: str = "panel"
    start: str = "noise"
    strength: float = 0.5
    skin_k: int = 8
    skin_smoothing: int = 50
    keep_observed: bool = False
    silhouette_weight: float = 0.0
    free_space_occlusion: bool = True
    carve_distance: float = 0.0
    carve_rounds: int = 2
    carve_weight: float = 10.0
    carve_trade: float = 0.5
    carve_cut: float = 0.0
    seed: int = 0
    device: str = "auto"
    threads: int = 0


def _get(cfg: Any, key: str) -> Any:
    return cfg[key] if isinstance(cfg, dict) else getattr(cfg, key)


def _check_config(cfg: Any) -> None:
    """One-line ConfigError for an invalid setting."""
    for key, choices in (("sampler", _SAMPLERS), ("guidance_mode", _GUIDANCE),
                         ("output_mask", _OUTPUT_MASKS), ("init", _INITS), ("device", _DEVICES),
                         ("start", _STARTS), ("rho_schedule", _RHO_SCHEDULES)):
        value = _get(cfg, key)
        if value not in choices:
            raise ConfigError(f"garment_prior.{key}={value!r} is not one of {', '.join(choices)}")
    for key, low in (("iterations", 0), ("steps", 1), ("grid_resolution", 4), ("threads", 0),
                     ("uv_resolution", 0), ("skin_k", 1), ("skin_smoothing", 0), ("carve_rounds", 1)):
        if int(_get(cfg, key)) < low:
            raise ConfigError(f"garment_prior.{key}={_get(cfg, key)} must be >= {low}")
    for key in ("lr", "lambda_area", "lambda_z", "rho", "eta", "silhouette_weight", "carve_distance",
                "hinge_margin", "carve_weight", "carve_trade", "carve_cut"):
        if not float(_get(cfg, key)) >= 0:
            raise ConfigError(f"garment_prior.{key}={_get(cfg, key)} must be >= 0")
    if not 0 < float(_get(cfg, "strength")) <= 1:
        raise ConfigError(f"garment_prior.strength={_get(cfg, 'strength')} must be in (0, 1]")


def _missing_weights(location: str) -> ModelFileError:
    return ModelFileError(f"no DISP weights at {location}: train them with dmap-train (docs/training.md) "
                          "or set garment_prior.weights=<folder>")


@dataclass
class DISPWeights:
    """The loaded networks of a DISP bundle.

    Attributes:
        root: the bundle folder.
        isp: category -> ISP model (``dmap.isp.networks.ISPModel``, eval mode); one model may serve
            several categories.
        prior: the UV prior (``dmap.diffusion.unet.DenoiserModel``, eval mode).
        normaliser: the prior's ``UVNormaliser``.
        schedule: the prior's ``NoiseSchedule``.
        resolution: ``R`` of the UV maps the prior was trained on.
        categories: categories the bundle covers (ISP, prior and normaliser all know them).
        frame: where the prior sees garments, ``"world"`` (metadata without ``frame``) or
            ``"body"`` (``dmap.geometry.frames``).
        target: what the prior's maps hold, ``"position"`` (metadata without ``target``) or
            ``"residual"`` (positions minus the rest garment skinned to the body; body frame).
        skinning: ``{"k", "smoothing"}`` of a residual prior's skinning (as it was trained).
    """

    root: Any
    isp: dict
    prior: Any
    normaliser: Any
    schedule: Any
    resolution: int
    categories: tuple[str, ...]
    frame: str = "world"
    target: str = "position"
    skinning: dict | None = None


def _read_json(path) -> Any:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelFileError(f"{path}: not readable JSON ({exc})") from None


def load_disp_weights(location: str, device: str = "cpu") -> DISPWeights:
    """Open, verify and load a DISP bundle (layout in the module docstring).

    Args:
        location: a folder or an asset URI.
        device: torch device for the networks.

    Returns:
        The loaded weights.

    Raises:
        ModelFileError: no bundle there (one line pointing to dmap-train), a checksum mismatch, a
            file missing or not matching its config.
    """
    from pathlib import Path

    from dmap.weights import MANIFEST, open_bundle

    text = str(location)
    if "://" in text:
        from dmap.registry import resolve_asset

        try:
            text = resolve_asset(text)
        except ConfigError:
            raise _missing_weights(location) from None
    root = Path(text)
    if not (root / MANIFEST).is_file():
        raise _missing_weights(location if "://" in str(location) else root)
    bundle = open_bundle(root)  # verifies every sha256 before anything is loaded

    import torch

    from dmap.diffusion.guidance import UVNormaliser
    from dmap.diffusion.schedule import NoiseSchedule, ScheduleConfig
    from dmap.diffusion.unet import load_denoiser
    from dmap.isp.networks import load_isp
    from dmap.types import CATEGORIES

    # ISP: one file for all its categories, or one per category.
    isp: dict = {}
    files = sorted(bundle.manifest.get("files", {}))
    isp_files = (["isp.safetensors"] if "isp.safetensors" in files else
                 [f for f in files if f.startswith("isp/") and f.endswith(".safetensors")])
    if not isp_files:
        raise ModelFileError(f"{root}: the bundle has no ISP model (isp.safetensors + isp.json)")
    for name in isp_files:
        cfg_name = name[: -len(".safetensors")] + ".json"
        if not bundle.has(cfg_name):
            raise ModelFileError(f"{root}: {name} has no {cfg_name} listed in the manifest")
        try:
            model = load_isp(bundle.path(name), map_location=device)
        except ModelFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - an untrusted file: report it in one line
            raise ModelFileError(f"{root / name}: cannot load the ISP model: {exc}") from None
        for c in model.config.categories:
            isp.setdefault(c, model)

    # The UV prior and its normalisation.
    for name in ("prior/model.safetensors", "prior/config.json"):
        bundle.path(name)  # listed (hence verified) or a one-line error
    try:
        prior, meta = load_denoiser(root / "prior", map_location=device)
    except (FileNotFoundError, ValueError, TypeError) as exc:
        raise ModelFileError(f"{root / 'prior'}: cannot load the UV prior: {exc}") from None
    cfg = prior.config
    if cfg.in_channels != 4 or cfg.out_channels != 4 or cfg.cond_channels != 0:
        raise ModelFileError(f"{root / 'prior'}: the UV prior must map 4 channels to 4 with no condition, "
                             f"got in={cfg.in_channels}, out={cfg.out_channels}, cond={cfg.cond_channels}")
    extra: dict = {}
    if bundle.has("prior/normaliser.json"):
        extra = _read_json(bundle.path("prior/normaliser.json"))
        if not isinstance(extra, dict):
            raise ModelFileError(f"{root}/prior/normaliser.json: expected a JSON object")
    norm_dict = (extra if "centre" in extra else extra.get("normaliser")) or meta.get("normaliser")
    if not isinstance(norm_dict, dict):
        raise ModelFileError(f"{root / 'prior'}: no UV normaliser (prior/normaliser.json or the "
                             "'normaliser' metadata of prior/config.json)")
    try:
        normaliser = UVNormaliser.from_dict(norm_dict)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{root / 'prior'}: invalid UV normaliser: {exc}") from None
    sched = extra.get("schedule", meta.get("schedule"))
    try:
        schedule = NoiseSchedule(ScheduleConfig.from_dict(sched) if sched else None)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{root / 'prior'}: invalid noise schedule: {exc}") from None
    res = None
    for src in (extra, meta):
        for key in ("uv_resolution", "resolution"):
            if res is None and isinstance(src.get(key), int):
                res = int(src[key])
    if res is None:  # sample_size is informative only: used when nothing else records R
        height, width = (int(s) for s in cfg.sample_size)
        if width != 2 * height:
            raise ModelFileError(f"{root / 'prior'}: no uv_resolution recorded and the UNet sample_size "
                                 f"{(height, width)} is not (R, 2R)")
        res = height
    if res % cfg.downsample_factor:
        raise ModelFileError(f"{root / 'prior'}: UV resolution {res} is not divisible by the UNet's "
                             f"downsampling factor {cfg.downsample_factor}")

    n_norm = len(normaliser.scale)
    n_cls = cfg.num_class_embeds
    cats = tuple(c for c in CATEGORIES if c in isp and CATEGORIES.index(c) < n_norm
                 and (n_cls is None or CATEGORIES.index(c) < n_cls))
    if not cats:
        raise ModelFileError(f"{root}: the ISP model ({sorted(isp)}) and the UV prior share no garment category")
    from dmap.geometry.frames import FRAMES, PRIOR_TARGETS

    frame = meta.get("frame", "world")
    if frame not in FRAMES:
        raise ModelFileError(f"{root / 'prior'}: metadata frame={frame!r} is not one of {', '.join(FRAMES)}")
    target = meta.get("target", "position")
    if target not in PRIOR_TARGETS:
        raise ModelFileError(f"{root / 'prior'}: metadata target={target!r} is not one of {', '.join(PRIOR_TARGETS)}")
    skinning = None
    if target == "residual":
        skinning = meta.get("skinning")
        if (frame != "body" or not isinstance(skinning, dict)
                or not all(isinstance(skinning.get(k), int) for k in ("k", "smoothing"))):
            raise ModelFileError(f"{root / 'prior'}: a residual prior needs frame=body and integer skinning "
                                 f"k and smoothing in its metadata, got frame={frame!r}, skinning={skinning!r}")
    for m in {id(m): m for m in isp.values()}.values():
        m.to(device).eval()
    prior.to(torch.device(device)).eval()
    return DISPWeights(root, isp, prior, normaliser, schedule, res, cats, frame, target, skinning)


class DISPPrior:
    """The DISP garment prior (protocol ``dmap.interfaces.GarmentPrior``).

    Building it opens and verifies the bundle and loads both networks, so a missing or damaged
    bundle fails before the first image.

    Args:
        config: :class:`DISPConfig` (or a mapping with its fields).

    Attributes:
        weights: the loaded :class:`DISPWeights`.
        timings: seconds of each step of the last :meth:`fit` (keys :data:`STEP_NAMES`).
        last_guidance: the ``DISPGuidance`` of the last fit (its ``history`` is ``L`` per step).
        last_carved: ``(2, R, R)`` bool cells that silhouette carving marked as outside the
            panels in the last fit (``None`` when carving is off).
    """

    def __init__(self, config: Any) -> None:
        _check_config(config)
        self.config = config
        import torch

        dev = _get(config, "device")
        if dev == "auto":
            dev = "cuda" if torch.cuda.is_available() else "cpu"
        elif dev == "cuda" and not torch.cuda.is_available():
            raise ConfigError("garment_prior.device=cuda but torch sees no CUDA device; use device=cpu or auto")
        self.device = dev
        if int(_get(config, "threads")) > 0:
            torch.set_num_threads(int(_get(config, "threads")))
        self.weights = load_disp_weights(str(_get(config, "weights")), dev)
        want = int(_get(config, "uv_resolution"))
        if want and want != self.weights.resolution:
            raise ConfigError(f"garment_prior.uv_resolution={want} but the DISP weights at "
                              f"{self.weights.root} are for R={self.weights.resolution}; set "
                              f"pipeline.uv_resolution={self.weights.resolution} (or other weights)")
        self.timings: dict[str, float] = {}
        self.last_guidance = None
        self.last_carved = None
        self.last_cut = None

    # ---------------------------------------------------------------------------------- checks
    def _check_inputs(self, partial, category: str) -> None:
        w = self.weights
        if partial.resolution != w.resolution:
            raise InputError(f"the partial UV map has resolution R={partial.resolution} but the DISP weights at "
                             f"{w.root} need R={w.resolution}; set pipeline.uv_resolution={w.resolution}")
        if category not in w.categories:
            raise InputError(f"the DISP weights at {w.root} do not cover category {category!r}; "
                             f"they cover: {', '.join(w.categories)}")

    # ------------------------------------------------------------------------------------ fit
    def fit_rest(self, partial, category: str, timings: dict | None = None, body=None):
        """Steps 1-2 alone: z* by Eq. (z) from M~, the complete panel mask M and G_rest.

        Args:
            partial: ``PartialUVMap`` (only its mask M~ is read).
            category: garment category.
            timings: if given, receives the seconds of ``latent_fit`` and ``rest_mesh``.
            body: the body estimate; an ISP trained with ``rest_anchor="joint"`` places G_rest on
                this body's rest pose (``dmap.isp.anchor``) and needs its anny ``shape``. Ignored
                by ISPs with absolute rest positions.

        Returns:
            ``RestGarment(z* (D,), M (2, R, R) bool, G_rest)``.

        Raises:
            InputError: wrong resolution or unknown category; no body (parameters) for an
                anchored ISP.
            NumericalError: NaN in the latent fit, an empty fitted panel, or a pattern that cannot
                be meshed.
        """
        self._check_inputs(partial, category)
        return self._fit_rest(partial, category, self._anchor(category, body), timings)

    def _fit_rest(self, partial, category: str, anchor, timings: dict | None = None):
        """:meth:`fit_rest` with the rest anchor point already found (``_anchor``)."""
        import numpy as np
        import torch

        from dmap._checks import to_numpy
        from dmap.isp.fit import fit_latent_to_mask

        timings = {} if timings is None else timings
        isp, isp_category = self._isp(category)
        partial_mask = np.asarray(to_numpy(partial.mask)).astype(bool)

        # 1. Eq. (z): z* and the complete panel mask M.
        t0 = time.perf_counter()
        fitted = fit_latent_to_mask(isp, torch.as_tensor(partial_mask), isp_category, self._fit_config())
        timings["latent_fit"] = time.perf_counter() - t0
        # 2. G_rest from z* (ISP meshing, sewing and atlas).
        return self._rest_from_fit(fitted, category, anchor, timings)

    def _isp(self, category: str):
        """The category's ISP and the category argument its calls take (``None`` for a one-category ISP)."""
        isp = self.weights.isp[category]
        return isp, (category if len(isp.config.categories) > 1 else None)

    def _anchor(self, category: str, body):
        """The rest anchor point of an ISP with ``rest_anchor="joint"`` (else ``None``)."""
        from dmap.isp.anchor import rest_anchor_point

        if self.weights.isp[category].config.rest_anchor != "joint":
            return None
        return rest_anchor_point(getattr(body, "params", None), category)

    def _fit_config(self):
        from dmap.isp.fit import LatentFitConfig

        cfg = self.config
        return LatentFitConfig(lambda_area=float(_get(cfg, "lambda_area")), lambda_z=float(_get(cfg, "lambda_z")),
                               iterations=int(_get(cfg, "iterations")), lr=float(_get(cfg, "lr")),
                               init=str(_get(cfg, "init")), hinge_margin=float(_get(cfg, "hinge_margin")),
                               outside_weight=float(_get(cfg, "carve_weight")))

    def _rest_from_fit(self, fitted, category: str, anchor, timings: dict | None = None):
        """Checks a latent fit and meshes its pattern into ``RestGarment(z*, M, G_rest)``."""
        import numpy as np
        import torch

        from dmap.types import RestGarment

        z = fitted.latent
        if not bool(torch.isfinite(z).all()):
            raise NumericalError("the DISP latent fit (Eq. z) produced NaN; lower garment_prior.lr")
        panel_mask = np.asarray(fitted.panel_mask.cpu().numpy()).astype(bool)
        empty = [n for p, n in ((0, "front"), (1, "back")) if not panel_mask[p].any()]
        if empty:
            raise NumericalError(f"the DISP latent fit left the {empty[0]} panel empty; lower "
                                 "garment_prior.lambda_area or check the partial mask")
        t0 = time.perf_counter()
        rest_mesh = self._mesh_pattern(z, category, anchor)
        if timings is not None:
            timings["rest_mesh"] = time.perf_counter() - t0
        latent = z.detach().cpu().numpy().astype(np.float32).reshape(-1)
        return RestGarment(latent, panel_mask, rest_mesh)

    def _mesh_pattern(self, z, category: str, anchor, cut=None):
        """G_rest of the latent ``z`` (``GarmentMeshData``), optionally cut (``rest_garment_from_latent``)."""
        from dmap.isp.meshing import rest_garment_from_latent

        isp, isp_category = self._isp(category)
        try:
            return rest_garment_from_latent(isp, z, isp_category,
                                            int(_get(self.config, "grid_resolution")), anchor=anchor,
                                            cut=cut).to_mesh_data(category)
        except ValueError as exc:
            raise NumericalError(f"DISP could not mesh the fitted pattern ({exc}); raise "
                                 "garment_prior.grid_resolution or lower lambda_area") from None

    def _carve(self, partial, category: str, anchor, rest, uv_map, uv_mask, silhouette, timings: dict):
        """Silhouette carving (``carve_distance``): refits z* with the UV cells under the faces of G
        that lie in free space marked as outside the panels, and re-meshes G_rest.

        Returns:
            ``(rest, uv_map, uv_mask)`` with the new pattern; ``U^`` is kept on the cells of the new
            ``M``, its other cells are emptied, and cells that the refit added are filled from the
            kept ones (``panel_positions_from_uv_map`` at their centres), so the mask is ``M``.
        """
        import numpy as np
        import torch

        from dmap._checks import to_numpy
        from dmap.geometry.garment import panel_positions_from_uv_map
        from dmap.geometry.uvmap import cell_centers, side_to_panel, uv_to_cell
        from dmap.isp.fit import fit_latent_to_mask

        cfg = self.config
        isp, isp_category = self._isp(category)
        partial_mask = np.asarray(to_numpy(partial.mask)).astype(bool)
        r = partial_mask.shape[-1]
        threshold = float(_get(cfg, "carve_distance"))
        trade = float(_get(cfg, "carve_trade"))
        outside = np.zeros_like(partial_mask)
        t0 = time.perf_counter()
        for _ in range(int(_get(cfg, "carve_rounds"))):
            mesh = rest.mesh
            puv, pside = np.asarray(mesh.panel_uv, np.float64), np.asarray(mesh.panel_side)
            faces = np.asarray(mesh.faces, np.int64)
            pos = panel_positions_from_uv_map(puv, pside, uv_map, uv_mask & rest.panel_mask)
            centroids = torch.from_numpy(pos[faces].mean(axis=1).astype(np.float32))
            with torch.no_grad():
                free = _outside(silhouette, centroids).numpy() > threshold
            # the UV cell under each free face's centroid, unless observed or already outside
            row, col = uv_to_cell(puv[faces[free]].mean(axis=1), r)
            i = np.clip(np.floor(row + 0.5).astype(np.int64), 0, r - 1)
            j = np.clip(np.floor(col + 0.5).astype(np.int64), 0, r - 1)
            k = side_to_panel(pside[faces[free, 0]])
            new = np.zeros_like(outside)
            new[k, i, j] = True
            new &= ~partial_mask & ~outside
            if not new.any():
                break
            outside |= new
            # a refit may give up at most carve_trade observed cells per carved cell it removes;
            # one that gives up more is repeated with half the weight, and carving stops if none
            # passes
            covered = int((rest.panel_mask & partial_mask).sum())
            carved_in = rest.panel_mask & outside
            weight, fitted = float(_get(cfg, "carve_weight")), None
            for _try in range(4):
                trial = fit_latent_to_mask(isp, torch.as_tensor(partial_mask), isp_category,
                                           dataclasses.replace(self._fit_config(), outside_weight=weight),
                                           outside_mask=torch.as_tensor(outside),
                                           init_latent=torch.as_tensor(rest.latent))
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
            rest = self._rest_from_fit(fitted, category, anchor)  # timed as part of "carve"
        kept = uv_mask & rest.panel_mask
        if not kept[0].any() or not kept[1].any():
            raise NumericalError("DISP silhouette carving removed a whole panel of the completed map; raise "
                                 "garment_prior.carve_distance or set it to 0")
        out = np.where(kept[:, None], uv_map, -1.0).astype(np.float32)
        grown = rest.panel_mask & ~kept  # cells the refit added: extrapolated from the kept ones
        if grown.any():
            k, i, j = np.nonzero(grown)
            u, v = cell_centers(r)
            pos = panel_positions_from_uv_map(np.stack([u[j], v[i]], 1), np.where(k == 0, 1, -1), out, kept)
            out[k, :, i, j] = pos
        timings["carve"] = time.perf_counter() - t0
        self.last_carved = outside
        return rest, out, rest.panel_mask.copy()

    def _cut(self, partial, category: str, anchor, rest, uv_map, uv_mask, silhouette, timings: dict):
        """Silhouette cut (``carve_cut``): re-meshes G_rest from the panel SDF raised to the
        free-space distance of ``U^`` at the meshing grid's nodes.

        Returns:
            ``(rest, uv_map, uv_mask)``: ``rest`` with the cut mesh and ``M`` (cells whose centre
            is cut leave it), ``U^`` and its mask restricted to the new ``M``.
        """
        import numpy as np
        import torch

        from dmap._checks import to_numpy
        from dmap.geometry.garment import keep_faces, panel_positions_from_uv_map, posed_mesh_from_uv_map
        from dmap.geometry.uvmap import cell_centers, uv_to_cell
        from dmap.isp.sdf import grid_nodes
        from dmap.types import RestGarment

        t0 = time.perf_counter()
        level = float(_get(self.config, "carve_cut"))
        partial_mask = np.asarray(to_numpy(partial.mask)).astype(bool)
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
                dist = _outside(silhouette, torch.from_numpy(pos.astype(np.float32))).numpy()
            out = (dist.astype(np.float64) - level) / scale
            # the centres of observed cells (where U~ was seen) are kept; the rest of an observed
            # cell's square is extrapolated fabric and may be cut like any other
            row, col = uv_to_cell(uv, r)
            i, j = np.floor(row + 0.5).astype(np.int64), np.floor(col + 0.5).astype(np.int64)
            near = (np.abs(row - i) < 0.25) & (np.abs(col - j) < 0.25) & (i >= 0) & (i < r) & (j >= 0) & (j < r)
            seen = near.copy()
            seen[near] = partial_mask[p, i[near], j[near]]
            return np.where(seen, np.minimum(out, -1.0 / r), out)

        g = int(_get(self.config, "grid_resolution"))
        nodes = grid_nodes(g).reshape(-1, 2)
        cut = np.stack([field(nodes, p).reshape(g + 1, g + 1) for p in (0, 1)])
        u, v = cell_centers(r)
        centres = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)
        keep = np.stack([field(centres, p).reshape(r, r) <= 0 for p in (0, 1)])
        panel_mask = rest.panel_mask & keep
        removed = rest.panel_mask & ~keep
        if not panel_mask[0].any() or not panel_mask[1].any():
            raise NumericalError("the DISP silhouette cut removed a whole panel; raise garment_prior.carve_cut "
                                 "or set it to 0")
        mesh = self._mesh_pattern(rest.latent, category, anchor, cut=cut)
        uv_mask = uv_mask & panel_mask
        uv_map = np.where(uv_mask[:, None], uv_map, -1.0).astype(np.float32)
        # faces whose centroid on U^ is still out (their corners lie on two parts that are each on
        # the masks, a sleeve and the torso, two legs: they span the gap) are dropped
        posed = posed_mesh_from_uv_map(mesh, uv_map, uv_mask)
        centroids = np.asarray(posed.vertices, np.float32)[np.asarray(posed.mesh_faces)].mean(axis=1)
        with torch.no_grad():
            spanning = _outside(silhouette, torch.from_numpy(centroids)).numpy() > level
        if spanning.any() and not spanning.all():
            mesh = keep_faces(mesh, ~spanning)
        rest = RestGarment(rest.latent, panel_mask, mesh)
        timings["cut"] = time.perf_counter() - t0
        self.last_cut = removed  # cells of M whose centre the cut removes (observed ones never)
        return rest, uv_map, uv_mask

    def fit(self, partial, category: str, body):
        """Recover z*, M, G_rest from M~ and complete U~ into U^ and G (paper Sec. 4.3.1-2).

        Args:
            partial: ``PartialUVMap``: U~ ``(2, 3, R, R)`` metres and M~ ``(2, R, R)`` bool.
            category: garment category.
            body: the body estimate: a prior trained in the body frame (``DISPWeights.frame``)
                completes ``U~`` in the frame of this body (``dmap.geometry.frames.body_frame``);
                a residual prior (``DISPWeights.target``) completes ``U~`` minus G_rest skinned to
                this body with the bundle's skinning settings, and adds that garment back.

        Returns:
            ``PriorResult``: ``rest = RestGarment(z* (D,), M (2, R, R), G_rest)`` and
            ``posed = PosedGarment(G, U^ (2, 3, R, R), mask (2, R, R))``.

        Raises:
            InputError: wrong resolution or unknown category.
            NumericalError: NaN in the latent fit or the sampler, or an empty fitted panel.
        """
        import numpy as np

        from dmap._checks import to_numpy
        from dmap.diffusion.guidance import complete_uv_map
        from dmap.geometry.garment import posed_mesh_from_uv_map
        from dmap.types import PosedGarment, PriorResult

        cfg, w = self.config, self.weights
        frame = None  # the prior's frame (a body-frame prior), estimated before any work is done
        if w.frame == "body":
            from dmap.geometry.frames import body_frame

            frame = body_frame(body)
        timings: dict[str, float] = {}
        self._check_inputs(partial, category)
        anchor = self._anchor(category, body)
        rest = self._fit_rest(partial, category, anchor, timings)
        panel_mask, rest_mesh = rest.panel_mask, rest.mesh
        partial_mask = np.asarray(to_numpy(partial.mask)).astype(bool)
        partial_uv = np.asarray(to_numpy(partial.positions), dtype=np.float32)

        # 3. U^ by guided reverse diffusion from U~, M~ and M (in the prior's frame).
        t0 = time.perf_counter()
        start = str(_get(cfg, "start"))
        region = panel_mask | partial_mask
        initial_uv = base = None
        # the skinned G_rest, built directly in the prior's frame (the body's own one, or the world)
        if w.target == "residual":  # the prior models U minus G_rest skinned with its own weights
            base = _skinned_rest_map(rest_mesh, body, region, partial.resolution, int(w.skinning["k"]),
                                     int(w.skinning["smoothing"]), local=frame is not None)
        elif start == "skinned_rest":
            initial_uv = _skinned_rest_map(rest_mesh, body, region, partial.resolution, int(_get(cfg, "skin_k")),
                                           int(_get(cfg, "skin_smoothing")), local=frame is not None)
        if base is not None or initial_uv is not None:
            timings["skinned_rest"] = time.perf_counter() - t0
            t0 = time.perf_counter()
        if frame is not None:
            partial_uv = frame.uv_to_local(partial_uv, partial_mask)
        if base is not None:
            partial_uv = np.where(partial_mask[:, None], partial_uv - base, partial_uv)
            if start == "skinned_rest":  # the skinned rest garment itself: a zero residual
                initial_uv = np.where(region[:, None], np.zeros_like(base), -1.0).astype(np.float32)
        rho = float(_get(cfg, "rho"))
        silhouette_weight = float(_get(cfg, "silhouette_weight"))
        silhouette = None
        if silhouette_weight > 0:
            silhouette = _silhouette_distance(partial, body if _get(cfg, "free_space_occlusion") else None)
        uv_map, uv_mask, guidance = complete_uv_map(
            w.prior, partial_uv, partial_mask, panel_mask, category, w.normaliser,
            schedule=w.schedule, sampler=str(_get(cfg, "sampler")), steps=int(_get(cfg, "steps")),
            eta=float(_get(cfg, "eta")), guidance_mode=str(_get(cfg, "guidance_mode")),
            rho=None if rho == 0 else rho, normalise_step=bool(_get(cfg, "normalise_step")),
            rho_schedule=str(_get(cfg, "rho_schedule")),
            seed=int(_get(cfg, "seed")), output_mask=str(_get(cfg, "output_mask")),
            start="guess" if start == "skinned_rest" else start, strength=float(_get(cfg, "strength")),
            initial_uv=initial_uv, keep_observed=bool(_get(cfg, "keep_observed")),
            silhouette=silhouette, silhouette_weight=silhouette_weight, base=base,
            to_world=None if frame is None else (frame.rotation, np.asarray(frame.translation)),
            return_guidance=True)
        self.last_guidance = guidance
        self.last_carved = self.last_cut = None
        uv_map = uv_map.numpy().astype(np.float32)
        uv_mask = uv_mask.numpy().astype(bool)
        if base is not None:  # back to positions; the skinned rest garment exists inside M and M~ only
            uv_mask = uv_mask & region
            uv_map = np.where(uv_mask[:, None], uv_map + base, -1.0).astype(np.float32)
        if frame is not None:
            uv_map = frame.uv_to_world(uv_map, uv_mask & np.isfinite(uv_map).all(axis=1))
        if not np.isfinite(uv_map).all():
            raise NumericalError("the DISP sampler produced NaN or infinite UV positions; lower "
                                 "garment_prior.rho or use more garment_prior.steps")
        if not uv_mask.any():
            raise NumericalError("the DISP sampler produced an empty UV map; use "
                                 "garment_prior.output_mask=panel")
        timings["uv_completion"] = time.perf_counter() - t0

        # 3b, 3c. (not in the paper) silhouette carving and cut of the pattern.
        carve, cut = float(_get(cfg, "carve_distance")) > 0, float(_get(cfg, "carve_cut")) > 0
        if (carve or cut) and silhouette is None:
            silhouette = _silhouette_distance(partial, body if _get(cfg, "free_space_occlusion") else None)
        if carve:
            rest, uv_map, uv_mask = self._carve(partial, category, anchor, rest, uv_map, uv_mask, silhouette,
                                                timings)
        if cut:
            rest, uv_map, uv_mask = self._cut(partial, category, anchor, rest, uv_map, uv_mask, silhouette, timings)
        rest_mesh = rest.mesh

        # 4. G: the vertices of G_rest moved onto U^.
        t0 = time.perf_counter()
        posed_mesh = posed_mesh_from_uv_map(rest_mesh, uv_map, uv_mask)
        timings["posed_mesh"] = time.perf_counter() - t0
        self.timings = timings

        return PriorResult(rest, PosedGarment(posed_mesh, uv_map, uv_mask))


def _outside(silhouette, points):
    """Carving's and the cut's free-space distance of ``points`` (torch ``(N, 3)``).

    Without occluders, the minimum over the views: a view whose body hides the point would count
    it as outside. With them (``free_space_occlusion``) a view that cannot see the point already
    says 0, so the maximum: out as soon as one view that can see it shows free space there.
    """
    return silhouette(points, reduce="max" if silhouette.occluder_depth else "min")


def _silhouette_distance(partial, body=None):
    """The free-space term's distance images from the partial map's camera and garment masks.

    With ``body`` (``free_space_occlusion``), its depth images of the views that have a mask
    mark where the body hides fabric.
    """
    from dmap.geometry.silhouette import SilhouetteDistance

    if getattr(partial, "camera", None) is None or not getattr(partial, "silhouettes", None):
        raise InputError("garment_prior.silhouette_weight > 0 needs the camera and garment masks with the "
                         "partial UV map (the pipeline's back-projection provides them); set it to 0")
    occluders = None
    if body is not None:
        occluders = {view: getattr(body, f"depth_{view}") for view in partial.silhouettes}
    try:
        return SilhouetteDistance(partial.camera, partial.silhouettes, occluders)
    except ValueError as exc:
        raise InputError(f"garment_prior.silhouette_weight: {exc}") from None


def _skinned_rest_map(rest_mesh, body, region, resolution: int, k: int, smoothing: int, local: bool = False):
    """G_rest skinned to ``body`` as a UV map valid on every cell of ``region``.

    In the world frame, or with ``local`` in the body's own frame (that of ``body_frame(body)``).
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


def _make_disp(config: Any) -> DISPPrior:
    return DISPPrior(config)


@hookimpl
def dmap_register_components(registry):
    registry.add("garment_prior", "disp", _make_disp, DISPConfig,
                 "DISP: ISP latent fit (Eq. z) + guided UV diffusion prior (Sec. 4.3.1-2)")
