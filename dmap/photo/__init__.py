"""The learned photo front end (issue 21): one small network that reads an RGB image and predicts the
garment mask and category, the front normals N_F and the 2D COCO keypoints.

Modules: :mod:`dmap.photo.data` (the photo view cache: shaded renders of many yaws per drape, and the
appearance randomisation of training), :mod:`dmap.photo.network` (the network and its checkpoint
folder), :mod:`dmap.photo.losses`, :mod:`dmap.photo.predict` (an image in, NumPy results out, from the
torch network or an ONNX model), :mod:`dmap.photo.contracts` (the ONNX segmenter and normal-model
contracts), :mod:`dmap.photo.keypoints` (the 2D keypoint estimator the body fit calls) and
:mod:`dmap.photo.evaluate` (the metrics on held-out renders). Importing this package imports no torch.
"""
