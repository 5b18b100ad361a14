# @package _global_
# The ground-truth mapping protocol: back normals and the mapping (pattern coordinates, garment depth)
# read from the synthetic sample instead of predicted by the shipped networks. With the oracle front
# normals and body of the defaults every observation is exact, so the rows measure the garment prior
# and completion alone: the upper bound of the learned pipeline (docs/results.md).
defaults:
  - override /back_normal_model: oracle
  - override /mapping_model: oracle
