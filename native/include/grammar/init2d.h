// The initialiser for 2D keypoints: a per-frame fit of the body to a static camera's view, in the
// camera's frame (OpenCV axes, camera.h). Robust (Geman-McClure) reprojection weighted by each
// keypoint's confidence and by how well its SMPL joint matches the detector's, the pose prior,
// smoothness of the root and of every rotation; Ceres, sparse over frames.
//
// The monocular scale is fixed by the body's size: the skeleton is the training data's mean
// rest pose (mean_skeleton), scaled to the person's height where one is given
// (Init2DOptions::height), and the root's depth follows from it. Starting values put the body at
// the depth where its torso has its observed length in pixels, in the lifted pose where a lifted
// track is given, else upright (the camera's -y) in the rest pose, facing the camera or away from
// it as the shoulders say.
//
//   InitResult init = fit_initial_2d(points, confidence, weights, K, 30.0, prior);  // camera frame
#pragma once

#include "grammar/init.h"
#include "grammar/lifted.h"

namespace grammar {

struct Init2DOptions {
  double pixel_sigma = 100.0;            // px: Geman-McClure scale of the reprojection error (DESIGN.md)
  double refine_sigma = 15.0;            // px: the same for a second pass (0: none)
  double pose_prior_weight = 1.0;        // on the pose prior's negative log-likelihood
  // Sigmas of the root's and every rotation's acceleration. Pixels leave depth free, so these
  // are tight: at 0.01 m and 0.05 rad the legs swing in depth from frame to frame (joint
  // accelerations 10x the truth's on the benchmark clips, eval/video.py).
  double translation_smoothness = 0.001;  // m per frame^2
  double rotation_smoothness = 0.005;     // rad per frame^2
  double height = 0.0;                   // m: the person's height; 0 keeps the mean skeleton's
  int max_iterations = 30;               // Levenberg-Marquardt iterations per chunk and pass
  // The same where a lifted track starts the fit at the lifted pose (lifted_rotations) instead of
  // the rest pose: on 54 video validation pieces that start took PA-MPJPE after the rollout from
  // 24.0 to 23.2 mm and skating from 9.5 to 7.8 cm/s, the ground 2.04 -> 2.10 degrees (+-0.12);
  // there 10 iterations fit as well as 30 (docs/RESULTS.md, "Speed").
  int lifted_iterations = 10;
  int chunk_frames = 300;                // longer tracks are solved in chunks of this many frames
  // With a lifted track (lifted.h): each joint's offset from the pelvis is pulled toward the lifted
  // one, scaled to the skeleton (lifted_scale), under Geman-McClure of lifted_sigma; the term
  // counts in pixels at the frame's depth (a joint 1 cm off weighs as a keypoint f / z cm off),
  // times lifted_weight. The lifter's root orientation is then the only heading tried.
  double lifted_weight = 1.0;            // against one keypoint's reprojection (0: the lifted pose unused)
  double lifted_sigma = 0.15;            // m
};

// points: T x 44 (22 joints x (u, v) pixels, NaN where none); confidence: T x 22 in [0, 1];
// weights: 22 (per joint, 0 for none); lifted: the lifter's track of the same T frames, or null. The result's clip is in the camera's frame, on the
// scaled mean skeleton. Throws InvalidArgument for wrong shapes, a bad K or no usable frame.
InitResult fit_initial_2d(const RowMatrix& points, const RowMatrix& confidence, const Eigen::VectorXd& weights,
                          const Mat3& K, double fps, const PosePrior& prior, const Init2DOptions& options = {},
                          const InitCallback& callback = {}, const LiftedTrack* lifted = nullptr);

}  // namespace grammar
