"""Files in and out: result files (results.py: FitResult and its .npz layout), 3D joint tracks
(tracks.py: .npz and .csv) and 2D keypoint tracks from pose detectors (keypoints.py), with the
errors their readers raise (errors.py). Imports nothing above it in the package: the API
(grammar.api) builds on these modules, never the other way round."""
