# @package _global_
# Not in the paper: DISP completion started from the naive completion instead of pure noise.
# U~ is filled by nearest neighbours inside the ISP panel mask M, noised to strength * T and
# denoised with the same guidance (SDEdit); afterwards the observed cells of U^ are set to U~.
# Measures how much of the prior's value survives when it only has to repair the naive fill
# (docs/results.md).
# It starts from the paper's DISP (garment_prior=disp), not from the default preset.
defaults:
  - override /garment_prior: disp
garment_prior:
  start:
    kind: nearest_fill
    strength: 0.3
  keep_observed: true
