"""DISP: ISP + a UV-map diffusion prior, fitted to the observations by manifold guidance.

DISP (paper Sec. 3) is the Implicit Sewing Pattern model (rest garment) together with a diffusion
model ``epsilon_theta`` over UV position maps (posed garment). Fitting it to the partial UV map
``U~`` and mask ``M~`` back-projected from the image is paper Sec. 4.3.1-2.

* :mod:`dmap.disp.settings` -- every setting of the fit (no torch; the ``disp`` plugin's config
  extends :class:`~dmap.disp.settings.DISPSettings`);
* :mod:`dmap.disp.bundle` -- the weight bundle: format, verified container, reader, writer;
* :mod:`dmap.disp.fit` -- the steps (latent fit, rest mesh, completion, carving, cut, posed mesh)
  as functions of the weights and the settings;
* :mod:`dmap.disp.completion` -- step 3, the guided completion of U~ into U^;
* :mod:`dmap.disp.prior` -- the ``garment_prior`` stage over a loaded bundle.

Names are imported lazily: ``import dmap.disp`` loads no torch.
"""

from __future__ import annotations

from dmap._lazy import lazy_exports

_EXPORTS = {
    "DISPSettings": "settings", "StartConfig": "settings", "Start": "settings", "CarvingConfig": "settings",
    "OutputMask": "settings",
    "DISPWeights": "bundle", "ISPWeights": "bundle", "load_disp_weights": "bundle", "load_isp_weights": "bundle",
    "open_bundle": "bundle", "write_bundle": "bundle", "write_disp_bundle": "bundle",
    "DISPFit": "fit", "fit_rest": "fit", "rest_garment": "fit",
    "complete_uv_map": "completion",
    "DISPPrior": "prior",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
