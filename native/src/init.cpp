#include "grammar/init.h"

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include "grammar/errors.h"

namespace grammar {
namespace {

constexpr int kBones = 3 * kNumBodyJoints;  // one rest offset (x, y, z) per joint but the pelvis

// The per-frame variables, laid out as Ceres parameter blocks.
struct FramePose {
  double trans[3];
  double root[3];
  double body[3 * kNumBodyJoints];
};

// Forward kinematics of one frame on T (double or a Ceres Jet): 22 joint positions, row-major.
template <typename T>
void frame_joints(const T* trans, const T* root, const T* const* body, const T* offsets, T* positions) {
  T G[kNumJoints][9];
  ceres::AngleAxisToRotationMatrix(root, ceres::RowMajorAdapter3x3(G[0]));
  for (int k = 0; k < 3; ++k) positions[k] = trans[k];
  for (int j = 1; j < kNumJoints; ++j) {
    const int p = kParents[j];
    T R[9];
    ceres::AngleAxisToRotationMatrix(body[j - 1], ceres::RowMajorAdapter3x3(R));
    for (int r = 0; r < 3; ++r) {
      T offset = T(0);
      for (int c = 0; c < 3; ++c) offset += G[p][3 * r + c] * offsets[3 * (j - 1) + c];
      positions[3 * j + r] = positions[3 * p + r] + offset;
      for (int c = 0; c < 3; ++c)
        G[j][3 * r + c] = G[p][3 * r + 0] * R[0 + c] + G[p][3 * r + 1] * R[3 + c] + G[p][3 * r + 2] * R[6 + c];
    }
  }
}

// Observed joints of one frame: (p_j - observed_j) / sigma, zero for a missing joint. Parameter
// blocks: trans, root, the 21 body rotations one by one (so that smoothness stays sparse), offsets.
struct JointsResidual {
  static constexpr int kBlocks = 3 + kNumBodyJoints;
  Eigen::Matrix<double, 1, 3 * kNumJoints> observed;
  double inv_sigma;
  template <typename T>
  bool operator()(T const* const* blocks, T* residuals) const {
    T p[3 * kNumJoints];
    frame_joints(blocks[0], blocks[1], blocks + 2, blocks[kBlocks - 1], p);
    for (int k = 0; k < 3 * kNumJoints; ++k)
      residuals[k] = std::isnan(observed(k)) ? T(0) : (p[k] - observed(k)) * inv_sigma;
    return true;
  }
};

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

// The pose prior as least squares over the 21 body rotations (21 blocks of 3): the nearest
// component's whitened residual, plus a constant residual that makes 0.5 |r|^2 equal
// weight * (c_k - min_k log_norm_k).
class PosePriorResidual : public ceres::CostFunction {
 public:
  PosePriorResidual(const PosePrior& prior, double weight) : prior_(prior), scale_(std::sqrt(weight)) {
    set_num_residuals(3 * kNumBodyJoints + 1);
    for (int j = 0; j < kNumBodyJoints; ++j) mutable_parameter_block_sizes()->push_back(3);
  }
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    Eigen::VectorXd x(3 * kNumBodyJoints);
    for (int j = 0; j < kNumBodyJoints; ++j) x.segment<3>(3 * j) = Eigen::Map<const Vec3>(parameters[j]);
    const int k = prior_.nearest(x);
    Eigen::Map<Eigen::VectorXd>(residuals, 3 * kNumBodyJoints) = scale_ * prior_.residual(k, x);
    residuals[3 * kNumBodyJoints] = scale_ * std::sqrt(2.0 * std::max(0.0, prior_.log_norm(k) - prior_.min_log_norm()));
    if (jacobians)
      for (int j = 0; j < kNumBodyJoints; ++j) {
        if (!jacobians[j]) continue;
        Eigen::Map<Eigen::Matrix<double, 3 * kNumBodyJoints + 1, 3, Eigen::RowMajor>> J(jacobians[j]);
        J.topRows(3 * kNumBodyJoints) = scale_ * prior_.residual_jacobian(k).middleCols<3>(3 * j);
        J.bottomRows(1).setZero();
      }
    return true;
  }

 private:
  const PosePrior& prior_;
  double scale_;
};

// The joints whose rotations move `joint` (its ancestors but the pelvis, pelvis side first).
std::vector<int> ancestors(int joint) {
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
  ceres::AngleAxisToRotationMatrix(blocks[1], ceres::RowMajorAdapter3x3(G));
  for (int k = 0; k < 3; ++k) position[k] = blocks[0][k];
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
std::vector<double*> chain_blocks(FramePose& f, const std::vector<int>& chain) {
  std::vector<double*> blocks = {f.trans, f.root};
  for (int a : chain) blocks.push_back(f.body + 3 * (a - 1));
  return blocks;
}

// The parameter blocks of one frame: trans, root, the 21 body rotations.
std::vector<double*> frame_blocks(FramePose& f) {
  std::vector<double*> blocks = {f.trans, f.root};
  for (int j = 0; j < kNumBodyJoints; ++j) blocks.push_back(f.body + 3 * j);
  return blocks;
}

// A cost over `blocks` blocks of 3 numbers (then one of the kBones offsets if with_offsets).
template <typename Residual>
ceres::DynamicAutoDiffCostFunction<Residual, 8>* dynamic_cost(Residual* r, int blocks, int residuals,
                                                               bool with_offsets = false) {
  auto* cost = new ceres::DynamicAutoDiffCostFunction<Residual, 8>(r);
  for (int k = 0; k < blocks; ++k) cost->AddParameterBlock(3);
  if (with_offsets) cost->AddParameterBlock(kBones);
  cost->SetNumResiduals(residuals);
  return cost;
}

bool observed_joint(const RowMatrix& obs, int t, int j) { return !std::isnan(obs(t, 3 * j)); }

// Starting values: the pelvis at the observed pelvis (or the hips' midpoint), the root turned
// onto the observed torso (Kabsch on the hips and spine), the body in the rest pose. Frames too
// sparse to say copy their nearest neighbour.
std::vector<FramePose> starting_poses(const RowMatrix& obs, const Offsets& rest) {
  const int T = static_cast<int>(obs.rows());
  std::vector<FramePose> poses(T);
  std::vector<bool> known(T, false);
  JointPositions rest_joints = forward_kinematics(Vec3::Zero(), JointRotations::Zero(), rest).positions;
  const int torso[] = {kLeftHip, kRightHip, kSpine1, kSpine2, kSpine3, kNeck, kLeftCollar, kRightCollar};
  Vec3 previous_aa = Vec3::Zero();
  for (int t = 0; t < T; ++t) {
    FramePose& f = poses[t];
    std::fill(std::begin(f.body), std::end(f.body), 0.0);
    Vec3 pelvis;
    if (observed_joint(obs, t, kPelvis)) {
      pelvis = obs.block<1, 3>(t, 0).transpose();
    } else if (observed_joint(obs, t, kLeftHip) && observed_joint(obs, t, kRightHip)) {
      pelvis = 0.5 * (obs.block<1, 3>(t, 3 * kLeftHip) + obs.block<1, 3>(t, 3 * kRightHip)).transpose();
    } else {
      continue;
    }
    Mat3 H = Mat3::Zero();
    int n = 0;
    for (int j : torso)
      if (observed_joint(obs, t, j)) {
        H += rest_joints.row(j).transpose() * (obs.block<1, 3>(t, 3 * j).transpose() - pelvis).transpose();
        ++n;
      }
    if (n < 3) continue;
    Eigen::JacobiSVD<Mat3> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Mat3 D = Mat3::Identity();
    D(2, 2) = (svd.matrixV() * svd.matrixU().transpose()).determinant() < 0 ? -1.0 : 1.0;
    const Mat3 R = svd.matrixV() * D * svd.matrixU().transpose();
    Vec3 aa = log_so3(R);
    // Of the two axis-angle vectors of nearly half-turns, keep the one nearer the last frame's.
    const double angle = aa.norm();
    if (angle > 1e-6) {
      const Vec3 other = aa * (1.0 - 2.0 * M_PI / angle);
      if ((other - previous_aa).norm() < (aa - previous_aa).norm()) aa = other;
    }
    previous_aa = aa;
    for (int k = 0; k < 3; ++k) f.trans[k] = pelvis(k), f.root[k] = aa(k);
    known[t] = true;
  }
  int last = -1;
  for (int t = 0; t < T; ++t)
    if (known[t]) last = t;
    else if (last >= 0) poses[t] = poses[last];
  const auto first = std::find(known.begin(), known.end(), true);
  if (first == known.end()) throw InvalidArgument("observed joints: no frame shows the pelvis and torso");
  for (int t = 0; t < first - known.begin(); ++t) poses[t] = poses[first - known.begin()];
  return poses;
}

struct Solve {
  int index = 0, count = 1;    // which solve of how many, for the callback
  std::vector<int> frames;     // the frames whose poses are variables
  bool consecutive = true;     // add smoothness between neighbouring frames
  int anchor = 0;              // frames before frames[0] held constant for smoothness (0 to 2)
  bool skeleton_constant = false;
};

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

// Returns false when the callback stopped it.
bool solve(const RowMatrix& obs, const PosePrior& prior, const InitOptions& o, const Solve& s,
           const InitCallback& callback, std::vector<FramePose>* poses, double* offsets, InitResult* result) {
  ceres::Problem problem;
  for (int t : s.frames) {
    FramePose& f = (*poses)[t];
    auto* cost = new ceres::DynamicAutoDiffCostFunction<JointsResidual, 8>(
        new JointsResidual{obs.row(t), 1.0 / o.joint_sigma});
    std::vector<double*> blocks = {f.trans, f.root};
    cost->AddParameterBlock(3);
    cost->AddParameterBlock(3);
    for (int j = 0; j < kNumBodyJoints; ++j) {
      cost->AddParameterBlock(3);
      blocks.push_back(f.body + 3 * j);
    }
    cost->AddParameterBlock(kBones);
    blocks.push_back(offsets);
    cost->SetNumResiduals(3 * kNumJoints);
    problem.AddResidualBlock(cost, nullptr, blocks);
    if (o.pose_prior_weight > 0) {
      std::vector<double*> body;
      for (int j = 0; j < kNumBodyJoints; ++j) body.push_back(f.body + 3 * j);
      problem.AddResidualBlock(new PosePriorResidual(prior, o.pose_prior_weight), nullptr, body);
    }
  }
  if (s.consecutive) {
    const int begin = s.frames.front() - s.anchor, end = s.frames.back() + 1;
    for (int t = begin; t + 2 < end; ++t) {
      FramePose &a = (*poses)[t], &b = (*poses)[t + 1], &c = (*poses)[t + 2];
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<AccelerationResidual<3>, 3, 3, 3, 3>(
                                   new AccelerationResidual<3>{1.0 / o.translation_smoothness}),
                               nullptr, a.trans, b.trans, c.trans);
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<AccelerationResidual<3>, 3, 3, 3, 3>(
                                   new AccelerationResidual<3>{1.0 / o.rotation_smoothness}),
                               nullptr, a.root, b.root, c.root);
      for (int j = 0; j < kNumBodyJoints; ++j)
        problem.AddResidualBlock(new ceres::AutoDiffCostFunction<AccelerationResidual<3>, 3, 3, 3, 3>(
                                     new AccelerationResidual<3>{1.0 / o.rotation_smoothness}),
                                 nullptr, a.body + 3 * j, b.body + 3 * j, c.body + 3 * j);
    }
    for (int t = begin; t < s.frames.front(); ++t) {
      FramePose& f = (*poses)[t];
      std::vector<double*> blocks = {f.trans, f.root};
      for (int j = 0; j < kNumBodyJoints; ++j) blocks.push_back(f.body + 3 * j);
      for (double* block : blocks)
        if (problem.HasParameterBlock(block)) problem.SetParameterBlockConstant(block);
    }
  }
  if (s.skeleton_constant) {
    problem.SetParameterBlockConstant(offsets);
  } else {
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<RestPoseResidual, kBones, kBones>(
                                 new RestPoseResidual(prior, o.rest_pose_sigma)),
                             nullptr, offsets);
  }
  ceres::Solver::Options options;
  options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
  options.max_num_iterations = o.max_iterations;
  options.num_threads = std::max(1, o.threads);
  options.function_tolerance = o.function_tolerance;
  options.logging_type = ceres::SILENT;
  Progress progress;
  progress.callback = &callback;
  progress.index = s.index;
  progress.count = s.count;
  options.callbacks.push_back(&progress);
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  result->iterations += static_cast<int>(summary.iterations.size());
  result->final_cost += summary.final_cost;
  result->cancelled = progress.cancelled;
  return !progress.cancelled;
}

}  // namespace

InitResult fit_initial(const RowMatrix& observed, double fps, const PosePrior& prior, const InitOptions& o,
                       const InitCallback& callback) {
  if (observed.cols() != 3 * kNumJoints)
    throw InvalidArgument("observed joints: expected T x 66 (22 joints x 3), got " + std::to_string(observed.cols()) +
                          " columns");
  const int T = static_cast<int>(observed.rows());
  if (T < 1) throw InvalidArgument("observed joints: no frames");
  if (!(fps > 0) || !std::isfinite(fps)) throw InvalidArgument("frame rate must be positive, got " + std::to_string(fps));
  if (prior.dim() != 3 * kNumBodyJoints) throw InvalidArgument("pose prior must be over 63 numbers");
  if (!(o.joint_sigma > 0 && o.translation_smoothness > 0 && o.rotation_smoothness > 0 && o.chunk_frames >= 3))
    throw InvalidArgument("initialiser options: sigmas must be positive and chunks at least 3 frames");
  // A joint counts as missing when any of its coordinates is NaN; infinities are errors.
  RowMatrix obs = observed;
  for (int t = 0; t < T; ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      auto p = obs.block<1, 3>(t, 3 * j);
      if (p.array().isNaN().any()) p.setConstant(std::nan(""));
      else if (!p.allFinite())
        throw InvalidArgument("observed joints: infinite value at frame " + std::to_string(t) + ", joint " +
                              kJointNames[j]);
    }

  Offsets rest = prior.bone_directions();
  for (int j = 1; j < kNumJoints; ++j) rest.row(j) *= prior.mean_bone_lengths()(j);
  std::vector<FramePose> poses = starting_poses(obs, rest);
  double offsets[kBones];
  for (int j = 1; j < kNumJoints; ++j)
    for (int c = 0; c < 3; ++c)
      offsets[3 * (j - 1) + c] = prior.bone_directions()(j, c) * prior.mean_bone_lengths()(j);

  InitResult result;
  if (T <= o.chunk_frames) {
    Solve s;
    for (int t = 0; t < T; ++t) s.frames.push_back(t);
    solve(obs, prior, o, s, callback, &poses, offsets, &result);
  } else {
    // The skeleton from frames spread over the track, then the track chunk by chunk with the
    // skeleton fixed, each chunk's smoothness reaching back to the two frames before it.
    const int chunks = (T + o.chunk_frames - 1) / o.chunk_frames;
    Solve bones;
    bones.count = 1 + chunks;
    bones.consecutive = false;
    const int n = std::min(o.bone_frames, T);
    for (int k = 0; k < n; ++k) bones.frames.push_back(static_cast<int>((static_cast<int64_t>(k) * (T - 1)) / std::max(1, n - 1)));
    bones.frames.erase(std::unique(bones.frames.begin(), bones.frames.end()), bones.frames.end());
    std::vector<FramePose> sampled = poses;
    bool going = solve(obs, prior, o, bones, callback, &sampled, offsets, &result);
    for (int begin = 0; going && begin < T; begin += o.chunk_frames) {
      Solve s;
      s.index = 1 + begin / o.chunk_frames;
      s.count = 1 + chunks;
      s.skeleton_constant = true;
      s.anchor = std::min(begin, 2);
      for (int t = begin; t < std::min(T, begin + o.chunk_frames); ++t) s.frames.push_back(t);
      going = solve(obs, prior, o, s, callback, &poses, offsets, &result);
    }
  }

  MotionClip& clip = result.clip;
  clip.fps = fps;
  clip.offsets.setZero();
  for (int j = 1; j < kNumJoints; ++j)
    for (int c = 0; c < 3; ++c) clip.offsets(j, c) = offsets[3 * (j - 1) + c];
  clip.trans.resize(T, 3);
  clip.rotations.resize(T, 3 * kNumJoints);
  for (int t = 0; t < T; ++t) {
    for (int k = 0; k < 3; ++k) clip.trans(t, k) = poses[t].trans[k], clip.rotations(t, k) = poses[t].root[k];
    for (int k = 0; k < 3 * kNumBodyJoints; ++k) clip.rotations(t, 3 + k) = poses[t].body[k];
  }
  clip.joints.resize(T, 3 * kNumJoints);
  update_joints(clip);
  return result;
}

MotionClip clean_contacts(const MotionClip& clip, const RowMatrix& contacts, const ContactCleanupOptions& o) {
  const int T = clip.num_frames();
  if (contacts.rows() != T || contacts.cols() != kNumContactJoints)
    throw InvalidArgument("contact clean-up: contacts must be " + std::to_string(T) + " x 9, got " +
                          std::to_string(contacts.rows()) + " x " + std::to_string(contacts.cols()));
  if (!(o.stay_sigma > 0 && o.contact_sigma > 0 && o.slide_sigma > 0 && o.chunk_frames >= 3))
    throw InvalidArgument("contact clean-up options: sigmas must be positive and chunks at least 3 frames");
  // Rotations as a continuous path: of the axis-angle vectors of one rotation (w and
  // w (1 - 2 pi / |w|)), each frame takes the one nearest the last frame's, else the
  // smoothness terms would see a jump of 2 pi wherever a rotation passes a half-turn.
  RowMatrix rotations = clip.rotations;
  for (int t = 1; t < T; ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 given = rotations.block<1, 3>(t, 3 * j).transpose();
      const Vec3 previous = rotations.block<1, 3>(t - 1, 3 * j).transpose();
      const double angle = given.norm();
      if (angle < 1e-9) continue;
      Vec3 w = given;
      for (int turns = -2; turns <= 2; ++turns) {
        const Vec3 other = given * (1.0 + 2.0 * M_PI * turns / angle);
        if ((other - previous).norm() < (w - previous).norm()) w = other;
      }
      rotations.block<1, 3>(t, 3 * j) = w.transpose();
    }
  std::vector<FramePose> poses(T);
  for (int t = 0; t < T; ++t) {
    for (int k = 0; k < 3; ++k) poses[t].trans[k] = clip.trans(t, k), poses[t].root[k] = rotations(t, k);
    for (int k = 0; k < 3 * kNumBodyJoints; ++k) poses[t].body[k] = rotations(t, 3 + k);
  }
  double offsets[kBones];
  for (int j = 1; j < kNumJoints; ++j)
    for (int c = 0; c < 3; ++c) offsets[3 * (j - 1) + c] = clip.offsets(j, c);
  const ContactOptions labels;
  auto touching = [&](int t, int c) { return contacts(t, c) > o.threshold; };

  for (int begin = 0; begin < T; begin += o.chunk_frames) {
    const int end = std::min(T, begin + o.chunk_frames), anchor = std::min(begin, 2);
    ceres::Problem problem;
    bool any = false;
    for (int t = begin; t < end; ++t) {
      std::vector<double*> blocks = frame_blocks(poses[t]);
      blocks.push_back(offsets);
      problem.AddResidualBlock(dynamic_cost(new JointsResidual{clip.joints.row(t), 1.0 / o.stay_sigma},
                                            JointsResidual::kBlocks - 1, 3 * kNumJoints, true),
                               nullptr, blocks);
      for (int c = 0; c < kNumContactJoints; ++c) {
        if (!touching(t, c)) continue;
        any = true;
        const int j = kContactJoints[c];
        const std::vector<int> chain = ancestors(j);
        const bool toe = j == kLeftFoot || j == kRightFoot;
        const double high = toe ? o.toe_height
                            : j == kPelvis ? labels.pelvis_height
                            : j == kLeftAnkle || j == kRightAnkle ? std::min(o.other_height, labels.other_height)
                                                                  : labels.other_height;
        const int n = 2 + static_cast<int>(chain.size());
        problem.AddResidualBlock(
            dynamic_cost(new ContactHeightResidual{j, chain, offsets, toe ? o.toe_height : 0.0, high,
                                                   1.0 / o.contact_sigma},
                         n, 1),
            nullptr, chain_blocks(poses[t], chain));
        if (t > 0 && touching(t - 1, c)) {
          std::vector<double*> pair = chain_blocks(poses[t - 1], chain);
          for (double* b : chain_blocks(poses[t], chain)) pair.push_back(b);
          problem.AddResidualBlock(dynamic_cost(new ContactSlideResidual{j, chain, offsets, 1.0 / o.slide_sigma},
                                                2 * n, 3),
                                   nullptr, pair);
        }
      }
    }
    if (!any) continue;  // nothing in contact: the motion stays as it is
    for (int t = begin - anchor; t + 2 < end; ++t) {
      FramePose &a = poses[t], &b = poses[t + 1], &c = poses[t + 2];
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<AccelerationResidual<3>, 3, 3, 3, 3>(
                                   new AccelerationResidual<3>{1.0 / o.translation_smoothness}),
                               nullptr, a.trans, b.trans, c.trans);
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<AccelerationResidual<3>, 3, 3, 3, 3>(
                                   new AccelerationResidual<3>{1.0 / o.rotation_smoothness}),
                               nullptr, a.root, b.root, c.root);
      for (int j = 0; j < kNumBodyJoints; ++j)
        problem.AddResidualBlock(new ceres::AutoDiffCostFunction<AccelerationResidual<3>, 3, 3, 3, 3>(
                                     new AccelerationResidual<3>{1.0 / o.rotation_smoothness}),
                                 nullptr, a.body + 3 * j, b.body + 3 * j, c.body + 3 * j);
    }
    // Frames before the chunk (already cleaned) and the skeleton are held.
    for (int t = begin - anchor; t < begin; ++t)
      for (double* b : frame_blocks(poses[t]))
        if (problem.HasParameterBlock(b)) problem.SetParameterBlockConstant(b);
    problem.SetParameterBlockConstant(offsets);
    ceres::Solver::Options options;
    options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    options.max_num_iterations = o.max_iterations;
    options.logging_type = ceres::SILENT;
    ceres::Solver::Summary summary;
    ceres::Solve(options, &problem, &summary);
  }

  MotionClip out = clip;
  for (int t = 0; t < T; ++t) {
    for (int k = 0; k < 3; ++k) out.trans(t, k) = poses[t].trans[k], out.rotations(t, k) = poses[t].root[k];
    for (int k = 0; k < 3 * kNumBodyJoints; ++k) out.rotations(t, 3 + k) = poses[t].body[k];
  }
  update_joints(out);
  return out;
}

}  // namespace grammar
