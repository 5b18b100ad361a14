"""Photo front end without training: image checks, framing, GrabCut segmentation, keypoint-file and silhouette body fit (issue 21)."""
