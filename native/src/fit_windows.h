// The rollout fit of a whole track, window by window, shared by the 3D and the 2D fits
// (fit_joints3d, fit_keypoints2d): what its windows are fitted to, and the loop over batches.
#pragma once

#include "grammar/fit.h"

namespace grammar::fit_internal {

// What the windows are fitted to, in a world whose ground is z = 0.
struct WindowData {
  RowMatrix joints;           // T x 66 observed joints, NaN where missing (all NaN for 2D data)
  RowMatrix points, weights;  // 2D data: T x 44 pixels and T x 22 weights; empty for 3D data
  Camera camera;              // 2D data: world to camera; the fitted one on return
  double pixel_sigma = 100.0;
  bool optimise_camera = false;  // the camera's tilt and height (RolloutObjective::set_keypoints)
};

// Fits the rollout to data starting from init (the initialiser's motion in the world; moved with
// the camera when that is optimised) and fills result's clip (cleaned up), contacts, windows,
// fallbacks and timings. With no model, or result->cancelled already set, the clip is init.
void fit_windows(MotionModel* model, const PosePrior& prior, WindowData* data, MotionClip* init,
                 const FitOptions& options, const FitCallback& callback, FitResult* result);

// Throws InvalidArgument for options the fit cannot run with.
void check_fit_options(const FitOptions& options);

// A motion moved rigidly by A (trans, root orientation and joints; the body is unchanged).
MotionClip moved(const MotionClip& clip, const Eigen::Isometry3d& A);

// Mean pixel distance of joints (T x 66 in the world, frames first.. of data) to data's
// keypoints as `camera` sees them, weighted by the keypoints' weights.
double pixel_distance(const RowMatrix& joints, const WindowData& data, const Camera& camera, int first);

}  // namespace grammar::fit_internal
