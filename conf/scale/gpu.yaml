# @package _global_
# The image models at a GPU's scale (dmap-train task=back_normals|mapping scale=gpu): the wider
# network of docs/mapping.md at 256 x 256 views, a larger batch, on CUDA (one GPU; several with
# torchrun, docs/training.md). The default (scale unset) is what these two CPU cores can train:
# [32, 48, 64, 96] channels at 128 x 128. A model made at 256 takes observations of 256 x 256
# (dmap-synth resolution=256); the stage refuses other sizes in one line.
back_normals:
  network:
    block_out_channels: [64, 128, 256, 256]
    norm_num_groups: 32
  views:
    resolution: 256
  batch_size: 32
  steps: 50000
  device: cuda
mapping:
  network:
    block_out_channels: [64, 128, 256, 256]
    norm_num_groups: 32
  views:
    resolution: 256
  batch_size: 32
  steps: 50000
  device: cuda
