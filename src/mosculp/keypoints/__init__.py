"""2D keypoints over time: BlazePose detections and the temporal HMM."""
