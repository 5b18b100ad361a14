"""The photo front end (issue 21), the parts that need no training: reading and checking a photo,
framing the person into the networks' orthographic frame and mapping results back, GrabCut
segmentation, 2D keypoints from a file or a keypoint model, and anny fitted to the keypoints and the
person silhouette. The stages that wrap them are ``plugins/photo.py``; ``docs/photo.md`` is the guide.

Modules (each imports its heavy back ends inside its functions):

- :mod:`~dmap.frontend.images`: an image file or array to ``(3, H, W)`` float RGB, with the checks
  and conversions of a photo (grayscale, 16-bit, alpha, huge, tiny, not an image);
- :mod:`~dmap.frontend.types`: the segmentation with a person mask and the framed input that remembers
  where it came from;
- :mod:`~dmap.frontend.framing`: the crop and scale into the networks' frame, ``to_source``, the
  cropped camera, and warping framed images back onto the photo;
- :mod:`~dmap.frontend.grabcut`: OpenCV GrabCut from a box or a mask;
- :mod:`~dmap.frontend.keypoints`: the keypoint JSON format and the keypoint-model hook;
- :mod:`~dmap.frontend.body_fit`: the keypoint and silhouette fit of anny (torch);
- :mod:`~dmap.frontend.hmr`: the ONNX contract of a human-mesh-recovery network;
- :mod:`~dmap.frontend.overlay`: the reconstruction drawn over the photo;
- :mod:`~dmap.frontend.evaluate`: the body fit measured on synthetic samples.
"""
