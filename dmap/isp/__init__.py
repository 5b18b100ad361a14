"""Implicit Sewing Patterns (ISP, Li et al. 2023; DMap Sec. 3.1 and 4.3.1).

* :mod:`dmap.isp.sdf` -- exact panel SDFs and nearest-boundary labels (training targets).
* :mod:`dmap.isp.networks` -- :class:`ISPModel` (latents, pattern net, atlas net), safetensors I/O.
* :mod:`dmap.isp.settings` -- settings of the latent fit (no torch).
* :mod:`dmap.isp.fit` -- Eq. (z): latent fit to a partial panel mask.
* :mod:`dmap.isp.meshing` -- grid meshing clipped by the SDF, sewing by labels, rest garment.

Training lives in :mod:`dmap.train.isp`. Names are imported lazily, so that importing a submodule
without torch (``dmap.isp.settings``) stays cheap.
"""

from __future__ import annotations

from dmap._lazy import lazy_exports

_EXPORTS = {
    "LatentFitConfig": "settings", "LatentInit": "settings",
    "LatentFitResult": "fit", "fit_latent_to_mask": "fit", "panel_iou": "fit",
    "RestGarmentMesh": "meshing", "clip_grid_mesh": "meshing", "rest_garment_from_latent": "meshing",
    "sew_panels": "meshing",
    "ISPCheckpointError": "networks", "ISPConfig": "networks", "ISPModel": "networks", "load_isp": "networks",
    "save_isp": "networks",
    "PanelShape": "sdf", "as_panel": "sdf", "cell_centres": "sdf", "grid_nodes": "sdf",
    "panels_from_pattern": "sdf", "pattern_label_names": "sdf", "polygon_sdf": "sdf",
    "polygon_sdf_and_label": "sdf", "rasterise_panel": "sdf", "sample_boundary": "sdf",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
