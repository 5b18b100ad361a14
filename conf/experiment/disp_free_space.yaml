# @package _global_
# Not in the paper: the paper's DISP completion from noise with one more guidance term, the free
# space seen in the garment masks. Every cell of the panel mask M is pulled back inside the masks
# of the observed views (dmap.geometry.silhouette.SilhouetteDistance), as the observed cells are
# pulled to U~ (dmap.diffusion.settings.GuidanceConfig: silhouette_weight). docs/results.md measures it.
# It starts from the paper's DISP (garment_prior=disp), not from the default preset.
defaults:
  - override /garment_prior: disp
garment_prior:
  guidance:
    silhouette_weight: 2.0
