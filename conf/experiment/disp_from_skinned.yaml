# @package _global_
# The DISP prior started from the skinned ISP rest garment (conf/garment_prior/disp_from_skinned.yaml
# says how), which is also the default of reconstruct.yaml: this overlay exists so sweeps and tables
# can name it beside the other starts, e.g. with the ground-truth mapping protocol.
defaults:
  - override /garment_prior: disp_from_skinned
