# dmap-synth: make synthetic samples (pattern, sewn mesh, anny body, motion, drape, view).
# Fields and their meaning: dmap.synth.generate.SynthConfig (docs/data.md).
defaults:
  - synth_schema
  - _self_

out_dir: ${oc.env:DMAP_DATA_DIR,data/synth}
categories: [skirt, trousers, shirt, open_shirt]
count: 1
workers: 1

hydra:
  job:
    chdir: false
  output_subdir: null
  run:
    dir: ${out_dir}/.hydra_runs/${now:%Y-%m-%d_%H-%M-%S}
