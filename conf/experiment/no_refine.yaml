# @package _global_
# Ablation "w/o refinement": the garment is the DISP prior's completed mesh, the body the estimate.
defaults:
  - override /body_refiner: none
  - override /garment_refiner: none
