// The per-frame parametrisation and least-squares terms the initialisers share (init.cpp for 3D
// joints, init2d.cpp for 2D keypoints): poses as Ceres parameter blocks, forward kinematics on
// Jets, the rest-pose, smoothness and contact terms (the pose prior's are in pose_prior_rows.h,
// one joint's terms with analytic derivatives in joint_costs.h). Internal to the library.
#pragma once

#include <dlfcn.h>

#include <cmath>
#include <cstdlib>
#include <vector>

#include <ceres/ceres.h>
#include <ceres/rotation.h>
#include <omp.h>

#include "grammar/init.h"

namespace grammar::init_terms {

constexpr int kBones = 3 * kNumBodyJoints;  // one rest offset (x, y, z) per joint but the pelvis

// The per-frame variables, laid out as Ceres parameter blocks.
struct FramePose {
  double trans[3];
  double root[3];
  double body[3 * kNumBodyJoints];
};

// A skeleton's rest offsets as the kBones numbers of a parameter block (the pelvis's, always
// zero, left out), and back.
inline void to_bones(const Offsets& offsets, double* bones) {
  for (int j = 1; j < kNumJoints; ++j)
    for (int c = 0; c < 3; ++c) bones[3 * (j - 1) + c] = offsets(j, c);
}
inline Offsets from_bones(const double* bones) {
  Offsets offsets = Offsets::Zero();
  for (int j = 1; j < kNumJoints; ++j)
    for (int c = 0; c < 3; ++c) offsets(j, c) = bones[3 * (j - 1) + c];
  return offsets;
}

// The motion of per-frame poses on a skeleton, its joints by forward kinematics.
inline MotionClip clip_from_poses(const std::vector<FramePose>& poses, const Offsets& offsets, double fps) {
  const int T = static_cast<int>(poses.size());
  MotionClip clip;
  clip.fps = fps;
  clip.offsets = offsets;
  clip.trans.resize(T, 3);
  clip.rotations.resize(T, 3 * kNumJoints);
  for (int t = 0; t < T; ++t) {
    for (int k = 0; k < 3; ++k) clip.trans(t, k) = poses[t].trans[k], clip.rotations(t, k) = poses[t].root[k];
    for (int k = 0; k < 3 * kNumBodyJoints; ++k) clip.rotations(t, 3 + k) = poses[t].body[k];
  }
  clip.joints.resize(T, 3 * kNumJoints);
  update_joints(clip);
  return clip;
}

// The skeleton's rest offsets against the training data's rest pose, per coordinate, over sigma:
// they may follow a rig that places its joints differently, but only as far as the data demands.
struct RestPoseResidual {
  Eigen::Matrix<double, kBones, 1> mean;
  double inv_sigma;
  RestPoseResidual(const PosePrior& prior, double sigma) : inv_sigma(1.0 / sigma) {
    for (int j = 1; j < kNumJoints; ++j)
      for (int c = 0; c < 3; ++c) mean(3 * (j - 1) + c) = prior.bone_directions()(j, c) * prior.mean_bone_lengths()(j);
  }
  template <typename T>
  bool operator()(const T* offsets, T* residuals) const {
    for (int k = 0; k < kBones; ++k) residuals[k] = (offsets[k] - mean(k)) * inv_sigma;
    return true;
  }
};

// Second differences of N numbers over three consecutive frames, over sigma.
template <int N>
struct AccelerationResidual {
  double inv_sigma;
  template <typename T>
  bool operator()(const T* a, const T* b, const T* c, T* residuals) const {
    for (int k = 0; k < N; ++k) residuals[k] = (a[k] - 2.0 * b[k] + c[k]) * inv_sigma;
    return true;
  }
};

// The joints whose rotations move `joint` (its ancestors but the pelvis, pelvis side first).
inline std::vector<int> ancestors(int joint) {
  std::vector<int> chain;
  for (int a = kParents[joint]; a > 0; a = kParents[a]) chain.insert(chain.begin(), a);
  return chain;
}

// FK of one joint along its chain on T: blocks are trans, root and the rotations of `chain`;
// offsets (kBones doubles) are constants.
template <typename T>
void chain_position(T const* const* blocks, const std::vector<int>& chain, const double* offsets, int joint,
                    T* position) {
  T G[9], R[9], next[9];
  for (int k = 0; k < 3; ++k) position[k] = blocks[0][k];
  if (joint == kPelvis) return;  // the pelvis is the root's translation
  ceres::AngleAxisToRotationMatrix(blocks[1], ceres::RowMajorAdapter3x3(G));
  for (size_t i = 0; i <= chain.size(); ++i) {
    const int child = i < chain.size() ? chain[i] : joint;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) position[r] += G[3 * r + c] * offsets[3 * (child - 1) + c];
    if (i == chain.size()) break;
    ceres::AngleAxisToRotationMatrix(blocks[2 + i], ceres::RowMajorAdapter3x3(R));
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) next[3 * r + c] = G[3 * r] * R[c] + G[3 * r + 1] * R[3 + c] + G[3 * r + 2] * R[6 + c];
    std::copy(next, next + 9, G);
  }
}

// One contact joint's height in one frame kept between low and high, over sigma.
struct ContactHeightResidual {
  int joint;
  std::vector<int> chain;
  const double* offsets;
  double low, high, inv_sigma;
  template <typename T>
  bool operator()(T const* const* blocks, T* residuals) const {
    T p[3];
    chain_position(blocks, chain, offsets, joint, p);
    residuals[0] = (p[2] < T(low) ? p[2] - low : p[2] > T(high) ? p[2] - high : T(0)) * inv_sigma;
    return true;
  }
};

// One contact joint's displacement from one frame to the next, over sigma: the blocks of the
// first frame (as ContactHeightResidual), then the same of the second.
struct ContactSlideResidual {
  int joint;
  std::vector<int> chain;
  const double* offsets;
  double inv_sigma;
  template <typename T>
  bool operator()(T const* const* blocks, T* residuals) const {
    T a[3], b[3];
    chain_position(blocks, chain, offsets, joint, a);
    chain_position(blocks + 2 + chain.size(), chain, offsets, joint, b);
    for (int k = 0; k < 3; ++k) residuals[k] = (b[k] - a[k]) * inv_sigma;
    return true;
  }
};

// The blocks of one frame that move `joint`: trans, root, the rotations of its chain.
inline std::vector<double*> chain_blocks(FramePose& f, const std::vector<int>& chain) {
  std::vector<double*> blocks = {f.trans, f.root};
  for (int a : chain) blocks.push_back(f.body + 3 * (a - 1));
  return blocks;
}

// The parameter blocks of one frame: trans, root, the 21 body rotations.
inline std::vector<double*> frame_blocks(FramePose& f) {
  std::vector<double*> blocks = {f.trans, f.root};
  for (int j = 0; j < kNumBodyJoints; ++j) blocks.push_back(f.body + 3 * j);
  return blocks;
}

// A cost over `blocks` blocks of 3 numbers.
template <typename Residual>
ceres::DynamicAutoDiffCostFunction<Residual, 8>* dynamic_cost(Residual* r, int blocks, int residuals) {
  auto* cost = new ceres::DynamicAutoDiffCostFunction<Residual, 8>(r);
  for (int k = 0; k < blocks; ++k) cost->AddParameterBlock(3);
  cost->SetNumResiduals(residuals);
  return cost;
}

// Smoothness of frames begin..end-1: the second differences of the root's translation (over
// translation_sigma) and of every rotation (over rotation_sigma) for each three consecutive frames.
// Of the axis-angle vectors of one rotation (w, and w (1 + 2 pi k / |w|) for k = -2 .. 2), the
// one nearest `previous`: a sequence made of these is a continuous path, where the smoothness
// terms would otherwise see a jump of 2 pi wherever a rotation passes a half-turn.
inline Vec3 nearest_axis_angle(const Vec3& given, const Vec3& previous) {
  const double angle = given.norm();
  if (angle < 1e-9) return given;
  Vec3 w = given;
  for (int turns = -2; turns <= 2; ++turns) {
    const Vec3 other = given * (1.0 + 2.0 * M_PI * turns / angle);
    if ((other - previous).norm() < (w - previous).norm()) w = other;
  }
  return w;
}

inline void add_smoothness(ceres::Problem* problem, std::vector<FramePose>* poses, int begin, int end,
                           double translation_sigma, double rotation_sigma) {
  using Cost = ceres::AutoDiffCostFunction<AccelerationResidual<3>, 3, 3, 3, 3>;
  for (int t = begin; t + 2 < end; ++t) {
    FramePose &a = (*poses)[t], &b = (*poses)[t + 1], &c = (*poses)[t + 2];
    problem->AddResidualBlock(new Cost(new AccelerationResidual<3>{1.0 / translation_sigma}), nullptr, a.trans,
                              b.trans, c.trans);
    problem->AddResidualBlock(new Cost(new AccelerationResidual<3>{1.0 / rotation_sigma}), nullptr, a.root, b.root,
                              c.root);
    for (int j = 0; j < kNumBodyJoints; ++j)
      problem->AddResidualBlock(new Cost(new AccelerationResidual<3>{1.0 / rotation_sigma}), nullptr,
                                a.body + 3 * j, b.body + 3 * j, c.body + 3 * j);
  }
}

// CHOLMOD's dense kernels run in the BLAS that libblas.so.3 resolves to (the Debian alternative
// at build time; the wheel carries the one it was built with). OpenBLAS, which install_deps.sh
// installs, is faster there than ATLAS (a 90-frame 3D fit 2.0 -> 1.76 s, the 2D fit's
// initialiser 3.07 -> 2.30 s, side by side), but its pthreads build keeps a thread per core that
// spins between calls: on two cores that made the 3D fit about 15% slower than one BLAS thread.
// So the first solve sets it to one thread, once, for the process: the wheel's private copy, or
// the system's (then also that of Debian's numpy in the same process). Not when the user set
// OPENBLAS_NUM_THREADS, and not OpenBLAS's OpenMP build (which follows OpenMP, and whose
// openblas_set_num_threads also sets the caller's OpenMP threads in 0.3.21). Found through the
// library that provides dgemm_ (the module is loaded RTLD_LOCAL, out of the global scope); dgemm_
// is weak, so a build without a BLAS links and leaves it. True when it set one thread.
extern "C" __attribute__((weak)) void dgemm_(const char*, const char*, const int*, const int*, const int*,
                                             const double*, const double*, const int*, const double*, const int*,
                                             const double*, double*, const int*);
inline bool use_one_openblas_thread() {
  Dl_info info;
  if (std::getenv("OPENBLAS_NUM_THREADS") || !dgemm_ ||
      !dladdr(reinterpret_cast<void*>(&dgemm_), &info) || !info.dli_fname)
    return false;
  void* blas = dlopen(info.dli_fname, RTLD_LAZY | RTLD_NOLOAD);
  if (!blas) return false;
  const auto set_threads = reinterpret_cast<void (*)(int)>(dlsym(blas, "openblas_set_num_threads"));
  const auto parallel = reinterpret_cast<int (*)()>(dlsym(blas, "openblas_get_parallel"));
  const bool pthreads = set_threads && parallel && parallel() == 1;  // 0 sequential, 2 OpenMP
  if (pthreads) set_threads(1);
  dlclose(blas);  // NOLOAD took a reference of its own; the library stays loaded
  return pthreads;
}

// Solves a per-frame fit with no OpenMP team under it (and OpenBLAS on one thread, above).
// Debian's SuiteSparse (CHOLMOD, built with OpenMP) starts four threads on every supernodal
// factorisation, whatever the machine's cores; on two cores their spinning and waking made a
// 90-frame initialiser and contact clean-up 25 to 45% slower than with OpenMP held to one thread.
// Ceres's own threads (Solver::Options::num_threads) are not OpenMP's and are unaffected.
// max-active-levels is a per-thread setting in GCC 11's libgomp and later (Debian 12 has GCC 12),
// so fits on other threads keep theirs.
inline void solve_serially(const ceres::Solver::Options& options, ceres::Problem* problem,
                           ceres::Solver::Summary* summary) {
  [[maybe_unused]] static const bool openblas_serial = use_one_openblas_thread();
  struct Levels {
    int before = omp_get_max_active_levels();
    Levels() { omp_set_max_active_levels(0); }  // no parallel region is active: teams of one
    ~Levels() { omp_set_max_active_levels(before); }
  } serial;
  ceres::Solve(options, problem, summary);
}

// Forwards Levenberg-Marquardt iterations to an InitCallback (solve `index` of `count`).
struct Progress : ceres::IterationCallback {
  const InitCallback* callback = nullptr;
  int index = 0, count = 1;
  bool cancelled = false;
  ceres::CallbackReturnType operator()(const ceres::IterationSummary&) override {
    if (*callback && !(*callback)(index, count)) {
      cancelled = true;
      return ceres::SOLVER_ABORT;
    }
    return ceres::SOLVER_CONTINUE;
  }
};

}  // namespace grammar::init_terms
