// The rollout fit of a whole track, window by window, shared by the 3D and the 2D fits
// (fit_joints3d, fit_keypoints2d): what its windows are fitted to, the loop over batches, and the
// threads the fit runs on (ScopedThreads, run_both).
#pragma once

#include <chrono>
#include <exception>

#include <omp.h>

#include "grammar/fit.h"

namespace grammar::fit_internal {

using Clock = std::chrono::steady_clock;
inline double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

// Runs the enclosed code on n threads (OpenMP and Eigen), restoring the previous count after.
class ScopedThreads {
 public:
  explicit ScopedThreads(int n) : omp_(omp_get_max_threads()), eigen_(Eigen::nbThreads()) {
    omp_set_num_threads(n);
    Eigen::setNbThreads(n);
  }
  ~ScopedThreads() {
    omp_set_num_threads(omp_);
    Eigen::setNbThreads(eigen_);
  }

 private:
  int omp_, eigen_;
};

// Runs first() and second(), side by side on two OpenMP threads when parallel (first on the
// calling thread, second always on the team's other thread, so each keeps its own data in its
// cache from call to call), else one after the other, as also when OpenMP gives one thread. An
// exception in either is rethrown here, after both have ended.
template <typename First, typename Second>
void run_both(First&& first, Second&& second, bool parallel) {
  std::exception_ptr errors[2];
  auto guarded = [&errors](int k, auto& f) {
    try {
      f();
    } catch (...) {
      errors[k] = std::current_exception();
    }
  };
#pragma omp parallel num_threads(2) if (parallel)
  {
    const int k = omp_get_thread_num();
    if (omp_get_num_threads() < 2) {
      guarded(0, first);
      guarded(1, second);
    } else if (k == 0) {
      guarded(0, first);
    } else if (k == 1) {
      guarded(1, second);
    }
  }
  for (const std::exception_ptr& e : errors)
    if (e) std::rethrow_exception(e);
}

// What the windows are fitted to, in a world whose ground is z = 0.
struct WindowData {
  RowMatrix joints;           // T x 66 observed joints, NaN where missing (all NaN for 2D data)
  RowMatrix points, weights;  // 2D data: T x 44 pixels and T x 22 weights; empty for 3D data
  Camera camera;              // 2D data: world to camera; the fitted one on return
  double pixel_sigma = 100.0;
  bool optimise_camera = false;  // the camera's tilt and height (Keypoints2DTerm, data_term.h)
  // 2D data with a lifted track: the whole track's lifted pose as LiftedOffsets holds one window
  // (T x 66 and T); Batch slices it per window. Empty offsets: no lifted term.
  LiftedOffsets lifted;
};

// Fits the rollout to data starting from init (the initialiser's motion in the world; moved with
// the camera when that is optimised) and fills result's clip (cleaned up), contacts, windows,
// fallbacks, window_reports and timings. With no model, or result->cancelled already set, the
// clip is init (no windows without a model; with one, every window reports why).
void fit_windows(const MotionModel* model, const PosePrior& prior, WindowData* data, MotionClip* init,
                 const FitOptions& options, const FitCallback& callback, FitResult* result);

// Throws InvalidArgument saying what is wrong when model (not null) fails check_rollout.
void check_model(const MotionModel* model, const PosePrior& prior);

// A motion moved rigidly by A (trans, root orientation and joints; the body is unchanged).
MotionClip moved(const MotionClip& clip, const Eigen::Isometry3d& A);
// Scales a motion's translation, bones and joints by s about the origin.
void scale_motion(MotionClip* clip, double s);

// Mean pixel distance of joints (T x 66 in the world, frames first.. of data) to data's
// keypoints as `camera` sees them, weighted by the keypoints' weights.
double pixel_distance(const RowMatrix& joints, const WindowData& data, const Camera& camera, int first);

}  // namespace grammar::fit_internal
