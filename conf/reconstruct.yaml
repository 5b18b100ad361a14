# dmap-reconstruct: one image (or synthetic sample) in, garment + pattern + body out.
# Every stage group's options are the registered plugins (run `dmap-plugins`); they are stored
# in Hydra's ConfigStore from each plugin's config dataclass, so no YAML file is needed per option.
# A YAML file in conf/<group>/ is a preset: a registered plugin with other settings.
# The defaults are the paper's synthetic protocol with dmap's best measured settings: front normals,
# body and mask from the sample (oracles until the photo front end lands), back normals and the
# mapping from the shipped networks run by onnxruntime, the DISP prior started from the skinned ISP
# garment (docs/results.md), then the body refinement and the garment refinement (displacement
# field, then free vertices; docs/refinement.md). experiment=ground_truth_mapping puts the oracles
# back for the learned stages (the upper bound); experiment=no_refine stops at the prior;
# experiment=paper runs the paper's own choices (completion from noise, the authors' step counts).
defaults:
  - paths: default
  - pipeline: default
  - segmenter: oracle
  - framer: identity
  - normal_estimator: oracle
  - body_estimator: oracle
  - back_normal_model: onnx
  - mapping_model: onnx
  - garment_prior: disp_from_skinned
  - body_refiner: anny_fit
  - garment_refiner: displacement_field
  - _self_
  - experiment: null

# What to reconstruct: a synthetic sample (.npz) or an image file, as a path or an asset URI
# (builtin://... resolves to the files the built-in plugins ship; this one is the shipped example).
input: builtin://examples/synthetic_skirt.npz
# Where results go. Defaults to Hydra's run directory; give output_dir=... to choose.
output_dir: ${paths.output_dir}
# Overwrite an existing, non-empty output directory.
overwrite: false
seed: 0

hydra:
  # run.dir stays Hydra's outputs/<date>/<time> by default; dmap-reconstruct sets it to
  # ${output_dir} when output_dir is given (and hydra.run.dir is not), so that the job log goes
  # into the chosen output folder and nothing into the working directory (docs/outputs.md).
  job:
    name: reconstruct  # the log file's name (reconstruct.log)
    chdir: false
  output_subdir: null
