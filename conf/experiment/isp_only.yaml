# @package _global_
# Baseline "ISP" (paper Sec. 5, Table synthetic): the rest garment recovered by the ISP latent fit
# of M~ (garment_prior.rest_from=isp, the shipped DISP bundle's ISP) deformed by the estimated
# body's linear-blend skinning (garment_prior=isp_skinning), with no refinement: this is the
# no_refine overlay (body_refiner=none, garment_refiner=none, listed there) plus the skinning prior.
# garment_prior.rest_from=oracle skins the ground-truth rest garment instead (deformation alone).
defaults:
  - no_refine
  - override /garment_prior: isp_skinning

garment_prior:
  rest_from: isp
