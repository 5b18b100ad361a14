"""Photo front end, learned: garment segmentation, front normals and 2D keypoints from an RGB photo, torch and ONNX (issue 21)."""
