#include "grammar/init.h"

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include "grammar/errors.h"
#include "init_terms.h"
#include "joint_costs.h"
#include "pose_prior_rows.h"

namespace grammar {
namespace {

using namespace init_terms;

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


// Returns false when the callback stopped it.
bool solve(const RowMatrix& obs, const PosePrior& prior, const InitOptions& o, const Solve& s,
           const InitCallback& callback, std::vector<FramePose>* poses, double* offsets, InitResult* result) {
  FramePosePriors priors(prior, o.pose_prior_weight);
  ceres::Problem problem(priors.problem_options());
  for (int t : s.frames) {
    FramePose& f = (*poses)[t];
    for (int j = 0; j < kNumJoints; ++j) {  // one block a joint: the normal equations stay sparse
      const Vec3 observed = obs.block<1, 3>(t, 3 * j).transpose();
      if (!observed.allFinite()) continue;  // missing
      const std::vector<int> chain = ancestors(j);
      std::vector<double*> blocks = chain_blocks(f, chain);
      if (!s.skeleton_constant) blocks.push_back(offsets);
      problem.AddResidualBlock(
          new JointCost<JointPosition>({observed, 1.0 / o.joint_sigma}, j, chain, offsets,
                                       s.skeleton_constant ? Skeleton::kConstant : Skeleton::kVariable),
          nullptr, blocks);
    }
    if (o.pose_prior_weight > 0) priors.add(&problem, f.body);
  }
  if (s.consecutive) {
    const int begin = s.frames.front() - s.anchor, end = s.frames.back() + 1;
    add_smoothness(&problem, poses, begin, end, o.translation_smoothness, o.rotation_smoothness);
    for (int t = begin; t < s.frames.front(); ++t) {
      FramePose& f = (*poses)[t];
      std::vector<double*> blocks = {f.trans, f.root};
      for (int j = 0; j < kNumBodyJoints; ++j) blocks.push_back(f.body + 3 * j);
      for (double* block : blocks)
        if (problem.HasParameterBlock(block)) problem.SetParameterBlockConstant(block);
    }
  }
  if (!s.skeleton_constant) {  // else the joints' terms read the skeleton as a constant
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
  solve_serially(options, &problem, &summary);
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
  if (o.max_iterations < 0)  // Ceres would refuse the solve and leave the first guess
    throw InvalidArgument("initialiser options: max_iterations must be >= 0, got " + std::to_string(o.max_iterations));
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
  to_bones(rest, offsets);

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

  result.clip = clip_from_poses(poses, from_bones(offsets), fps);
  return result;
}

MotionClip clean_contacts(const MotionClip& clip, const RowMatrix& contacts, const ContactCleanupOptions& o) {
  const int T = clip.num_frames();
  if (contacts.rows() != T || contacts.cols() != kNumContactJoints)
    throw InvalidArgument("contact clean-up: contacts must be " + std::to_string(T) + " x 9, got " +
                          std::to_string(contacts.rows()) + " x " + std::to_string(contacts.cols()));
  if (!(o.stay_sigma > 0 && o.contact_sigma > 0 && o.slide_sigma > 0 && o.chunk_frames >= 3))
    throw InvalidArgument("contact clean-up options: sigmas must be positive and chunks at least 3 frames");
  if (o.max_iterations < 0)
    throw InvalidArgument("contact clean-up options: max_iterations must be >= 0, got " +
                          std::to_string(o.max_iterations));
  // Rotations as a continuous path (nearest_axis_angle).
  RowMatrix rotations = clip.rotations;
  for (int t = 1; t < T; ++t)
    for (int j = 0; j < kNumJoints; ++j)
      rotations.block<1, 3>(t, 3 * j) = nearest_axis_angle(rotations.block<1, 3>(t, 3 * j).transpose(),
                                                           rotations.block<1, 3>(t - 1, 3 * j).transpose())
                                            .transpose();
  std::vector<FramePose> poses(T);
  for (int t = 0; t < T; ++t) {
    for (int k = 0; k < 3; ++k) poses[t].trans[k] = clip.trans(t, k), poses[t].root[k] = rotations(t, k);
    for (int k = 0; k < 3 * kNumBodyJoints; ++k) poses[t].body[k] = rotations(t, 3 + k);
  }
  double offsets[kBones];
  to_bones(clip.offsets, offsets);
  const ContactOptions labels;
  auto touching = [&](int t, int c) { return contacts(t, c) > o.threshold; };

  for (int begin = 0; begin < T; begin += o.chunk_frames) {
    const int end = std::min(T, begin + o.chunk_frames), anchor = std::min(begin, 2);
    ceres::Problem problem;
    bool any = false;
    for (int t = begin; t < end; ++t) {
      for (int j = 0; j < kNumJoints; ++j) {  // one block a joint: the normal equations stay sparse
        const Vec3 fitted = clip.joints.block<1, 3>(t, 3 * j).transpose();
        if (!fitted.allFinite()) continue;
        const std::vector<int> chain = ancestors(j);
        problem.AddResidualBlock(new JointCost<JointPosition>({fitted, 1.0 / o.stay_sigma}, j, chain, offsets),
                                 nullptr, chain_blocks(poses[t], chain));
      }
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
    add_smoothness(&problem, &poses, begin - anchor, end, o.translation_smoothness, o.rotation_smoothness);
    // Frames before the chunk (already cleaned) are held; the skeleton is a constant of every term.
    for (int t = begin - anchor; t < begin; ++t)
      for (double* b : frame_blocks(poses[t]))
        if (problem.HasParameterBlock(b)) problem.SetParameterBlockConstant(b);
    ceres::Solver::Options options;
    options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    options.max_num_iterations = o.max_iterations;
    options.logging_type = ceres::SILENT;
    ceres::Solver::Summary summary;
    solve_serially(options, &problem, &summary);
  }

  return clip_from_poses(poses, clip.offsets, clip.fps);
}

}  // namespace grammar
