# @package _global_
# The RGB protocol: every observation estimated from the image alone, nothing read from the sample.
# The photo network (photo-v1, docs/photo_models.md) gives the garment mask, its category, the front
# normals and the 2D keypoints; the keypoints and the person silhouette give the anny body
# (keypoint_fit, docs/photo.md) in a camera the fit chooses; then the shipped back-normal and mapping
# networks, the prior and the refinement as in the defaults. dmap-evaluate scores such a garment
# after moving it from the fit's camera into the sample's (dmap.evaluation.scoring.image_aligned).
# The fit accepts two keypoints (its default asks for four): a skirt framed from the hips down can
# show no more, and on the validation split the fit from two or three still gave a usable body.
# A synthetic sample's RGB render is already framed as the networks were trained; for a photo add
# framer=person_box.
defaults:
  - override /segmenter: photo_net
  - override /normal_estimator: photo_net
  - override /body_estimator: keypoint_fit

body_estimator:
  keypoints:
    min_keypoints: 2
