# @package _global_
# Ablation "front only": U~ is assembled from the front mapping alone (no back normals/mapping).
pipeline:
  use_back_view: false
