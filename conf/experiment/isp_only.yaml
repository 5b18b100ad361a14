# @package _global_
# Baseline "ISP" (paper Sec. 5, Table synthetic): the rest garment deformed by the estimated body's
# linear-blend skinning (garment_prior=isp_skinning), with no refinement: this is the no_refine
# overlay (body_refiner=none, garment_refiner=none, listed there) plus the skinning prior.
defaults:
  - no_refine
  - override /garment_prior: isp_skinning
