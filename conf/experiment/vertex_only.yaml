# @package _global_
# Ablation "w/o the neural displacement field" (paper Fig. 8e): the garment refiner moves the free
# vertices only; the field phase is off.
garment_refiner:
  ndf:
    enabled: false
