"""Implicit Sewing Patterns (ISP, Li et al. 2023; DMap Sec. 3.1 and 4.3.1).

* :mod:`dmap.isp.sdf` -- exact panel SDFs and nearest-boundary labels (training targets).
* :mod:`dmap.isp.networks` -- :class:`ISPModel` (latents, pattern net, atlas net), safetensors I/O.
* :mod:`dmap.isp.fit` -- Eq. (z): latent fit to a partial panel mask.
* :mod:`dmap.isp.meshing` -- grid meshing clipped by the SDF, sewing by labels, rest garment.

Training lives in :mod:`dmap.train.isp`.
"""

from dmap.isp.fit import LatentFitConfig, LatentFitResult, fit_latent_to_mask, panel_iou
from dmap.isp.meshing import RestGarmentMesh, clip_grid_mesh, rest_garment_from_latent, sew_panels
from dmap.isp.networks import ISPCheckpointError, ISPConfig, ISPModel, load_isp, save_isp
from dmap.isp.sdf import (PanelShape, as_panel, cell_centres, grid_nodes, panels_from_pattern,
                          pattern_label_names, polygon_sdf, polygon_sdf_and_label,
                          rasterise_panel, sample_boundary)

__all__ = [
    "ISPCheckpointError", "ISPConfig", "ISPModel", "LatentFitConfig", "LatentFitResult",
    "PanelShape", "RestGarmentMesh", "as_panel", "cell_centres", "clip_grid_mesh",
    "fit_latent_to_mask", "grid_nodes", "load_isp", "panel_iou", "panels_from_pattern",
    "pattern_label_names", "polygon_sdf",
    "polygon_sdf_and_label", "rasterise_panel", "rest_garment_from_latent", "save_isp",
    "sample_boundary", "sew_panels",
]
