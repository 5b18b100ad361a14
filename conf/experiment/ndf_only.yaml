# @package _global_
# Ablation "w/o vertex refinement" (paper Fig. 8d): the garment refiner runs its neural
# displacement field only; the free-vertex phase is off.
garment_refiner:
  vertices:
    enabled: false
