// The fit of a 2D keypoint track seen by a static camera when the ground is unknown: the 2D
// initialiser in the camera's frame (init2d.h), a first ground plane from the initialiser's
// resting feet and its body's up direction (estimate_ground_2d), then the rollout fit (fit.h) in
// the frame of that plane with the camera's tilt and height optimised together with the initial
// states and latents, so that the plane ends where the motion prior and the contact terms put
// the feet. The result is the motion in a world whose ground is z = 0, with the camera in it.
//
//   Fit2DResult r = fit_keypoints2d(&model, prior, points, confidence, weights, K);  // 30 Hz
//   r.fit.clip.joints;     // T x 66 in the world (z up, ground z = 0)
//   r.camera.R, r.camera.t // world to camera (OpenCV axes); r.ground_camera: the plane in it
#pragma once

#include "grammar/fit.h"
#include "grammar/init2d.h"

namespace grammar {

// DESIGN.md's weights for 2D keypoints (HuMoR's): reprojection 1e-3 under Geman-McClure of
// 100 px, motion prior 0.075, joint consistency 100, bone length 2000, contact velocity 100,
// contact height 10; the initial-state prior and prior consistency scaled with the motion prior;
// no camera tilt prior. A reprojection of 1.6e-2 with a tilt prior of 1e3 fits the benchmark's
// views far better (the pose 26.9 mm from the truth against 39.1, the ground 2.39 degrees against
// 3.12), but the benchmark's keypoints are the fitted skeleton's own joints: on the example walk,
// another rig, the torso then leans 31 degrees where the truth leans 5 (docs/RESULTS.md, "The
// fit's weights"). With the lifted pose in the rollout (Fit2DOptions::lifted_weight) it leans 6.3,
// but on 54 validation pieces 1.6e-2 then brings the ground no nearer (2.11 degrees against 2.04)
// and the motion is rougher, so the weight stays.
FitWeights keypoint_fit_weights();

struct Fit2DOptions {
  FitOptions fit;        // the rollout fit; its weights are keypoint_fit_weights()
  // The 2D initialiser. Its height, the person's (0: unknown), scales the result: the fit itself
  // always runs on the mean skeleton, the size the motion model knows (a 1.70 m skeleton sends
  // its rollouts drifting 0.9 m in 3 s), and a pinhole camera sees a scene scaled about its
  // lens the same, so the result is then scaled by height / skeleton_height(mean_skeleton).
  Init2DOptions init;
  bool optimise_ground = true;  // false keeps the first estimate of the ground (and so the camera)
  // With a lifted track, the lifted pose's weight in the rollout (LiftedOffsets, data_term.h) per
  // joint against a keypoint of weight 1 (init.lifted_weight is the initialiser's); its sigma is
  // init.lifted_sigma. 0: the rollout sees the keypoints alone. On 54 validation pieces 3 against
  // 0 took the ground from 2.53 to 2.04 degrees and PA-MPJPE from 33.2 to 24.0 mm; 1 gave 2.06 and
  // 26.1, 6 2.07 and 23.5, 10 2.18 and 23.5 (docs/RESULTS.md, "The lifted pose in the rollout").
  double lifted_weight = 3.0;
  Fit2DOptions() {
    fit.weights = keypoint_fit_weights();
    fit.start_smoothing = 5.0;  // the 2D initialiser's motion wobbles more than the 3D one's
    // The initialiser follows the pixels' noise: a good rollout ends 20 to 60% further from
    // them (and 30 to 40% nearer the truth); one that ran away ends 4 to 8 times as far.
    fit.fallback_ratio = 2.0;
    // L-BFGS as before issue 18: with the 3D fit's rank 200 the keypoint objective goes lower
    // and the truth further (16 validation pieces: PA-MPJPE 39.6 mm against 35.3, the ground
    // 3.61 degrees off against 2.73, at 300 iterations), as with these weights the prior pulls
    // off the pixels (docs/RESULTS.md, "The fit's weights").
    fit.iterations = 300;
    fit.lbfgs_rank = 20;
    fit.batch_windows = 32;
  }
};

struct Fit2DResult {
  FitResult fit;              // clip and init.clip in the world (ground z = 0)
  Camera camera;              // K and the pose from world to camera
  Plane ground_camera;        // the ground plane in the camera's frame, n pointing up
  Plane initial_ground_camera;  // the first estimate, from the initialiser's motion
};

// A ground plane (in the clip's frame, n pointing up, away from the ground) under a motion that
// was fitted in a camera's frame: n is the body's mean up direction corrected by a least-squares
// plane through the toes where they rest, the offset puts those toes at the training data's toe
// clearance (2 cm). Where the toes span only a line (a straight walk) the up direction decides
// the tilt about it. With a lifted track of the clip's frames (lifted.h), the up direction is the
// lifter's (lifted_up) and the resting toes those it sees in contact (at least 3 of them, else
// the slow ones). Throws InvalidArgument for a clip of no frames or a lifted track of others.
Plane estimate_ground_2d(const MotionClip& clip, const LiftedTrack* lifted = nullptr);

// points: T x 44 pixels (NaN where none), confidence: T x 22, weights: 22 per joint (0 for
// none), at 30 Hz; K the intrinsics. model null returns the initialiser's motion on the first
// ground estimate. lifted: the lifter's track of the keypoints (lifted.h) for the initialiser
// and the first ground estimate, or null. Throws InvalidArgument for bad input (see fit_initial_2d).
Fit2DResult fit_keypoints2d(const MotionModel* model, const PosePrior& prior, const RowMatrix& points,
                            const RowMatrix& confidence, const Eigen::VectorXd& weights, const Mat3& K,
                            const Fit2DOptions& options = {}, const FitCallback& callback = nullptr,
                            const LiftedTrack* lifted = nullptr);

}  // namespace grammar
