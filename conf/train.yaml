# dmap-train: train the DISP networks (ISP, paper Sec. 3.1; the UV diffusion prior, Sec. 3.2) and
# collect them into a weight bundle. Fields and their meaning: dmap.train.settings.TrainSettings
# (docs/training.md). Required: task=isp|prior|bundle; data.root for isp and prior.
# task=photo|photo_bundle train and bundle the photo network (docs/photo_models.md).
defaults:
  - train_schema
  - _self_
  - scale: null  # scale=gpu: the image models at a GPU's scale (conf/scale/gpu.yaml)
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled

# Hydra writes nothing: the run folder (out_dir) holds the composed config (train_config.yaml),
# run.json, checkpoints and the JSONL loss log, written by dmap-train itself.
hydra:
  job:
    chdir: false
  output_subdir: null
  run:
    dir: .
