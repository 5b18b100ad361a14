# @package _global_
# The paper's synthetic protocol: ground-truth front normals and body, learned back normals and
# mapping (the shipped image-model bundle builtin://weights/mapping-v1, run by onnxruntime: as
# accurate as torch and faster, docs/benchmarks.md; docs/mapping.md), the DISP prior.
defaults:
  - override /back_normal_model: onnx
  - override /mapping_model: onnx
