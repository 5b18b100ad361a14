"""The image-space models of the paper: back normals (Sec. 4.1) and the mapping (Sec. 4.2).

* :mod:`dmap.mapping.conditions`: the one packing of condition channels and targets, shared by
  training and inference (torch and ONNX);
* :mod:`dmap.mapping.views`: many rendered views per synthetic drape, cached, with the
  augmentations that estimated inputs need;
* :mod:`dmap.mapping.predict`: turning a network's output back into the pipeline's types.
"""
