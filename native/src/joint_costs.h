// One joint of one frame as a Ceres cost with analytic derivatives: its position along its chain
// (init_terms.h's chain_position) with d position / d block beside it, and the terms put on it (a
// keypoint's reprojection and the lifted pose's offset in the 2D initialiser, the position to
// stay near in the contact clean-up). Internal to the library (init2d.cpp, init.cpp). Autodiff
// over the chain had been a sixth of the 2D initialiser's time.
#pragma once

#include <array>
#include <vector>

#include <ceres/ceres.h>

#include "grammar/rotation.h"
#include "init_terms.h"

namespace grammar::init_terms {

// chain_position in double, with d position / d block (3 x 3 each, in the blocks' order: trans,
// root, the chain's rotations) in jacobians[0 .. 2 + chain.size()). For trans it is the identity;
// for the rotation w_e of each joint e on the way (the root first) it is -hat(p - p_e) G_e J_r(w_e),
// where p_e is where e sits and G_e its global rotation: rotate_derivative seen from the world.
// With offset_jacobians, also d position / d offset of the chain's joints then `joint` (the rest
// offsets the chain adds up, in that order; none for the pelvis): the global rotation each is
// turned by.
inline Vec3 chain_position_jacobian(double const* const* blocks, const std::vector<int>& chain, const double* offsets,
                                    int joint, Mat3* jacobians, Mat3* offset_jacobians = nullptr) {
  Vec3 p = Eigen::Map<const Vec3>(blocks[0]);
  jacobians[0].setIdentity();
  if (joint == kPelvis) {  // the root's translation, whatever the rotation
    jacobians[1].setZero();
    return p;
  }
  std::array<Vec3, kNumJoints> at;      // where each rotation on the way sits
  std::array<Mat3, kNumJoints> global;  // its global rotation, times J_r of its axis-angle
  Mat3 G = Mat3::Identity();
  for (size_t e = 0; e <= chain.size(); ++e) {
    const Vec3 w = Eigen::Map<const Vec3>(blocks[1 + e]);
    G = G * exp_so3(w);
    at[e] = p;
    global[e] = G * right_jacobian_so3(w);
    const int child = e < chain.size() ? chain[e] : joint;
    p += G * Eigen::Map<const Vec3>(offsets + 3 * (child - 1));
    if (offset_jacobians) offset_jacobians[e] = G;
  }
  for (size_t e = 0; e <= chain.size(); ++e) jacobians[1 + e] = -hat(p - at[e]) * global[e];
  return p;
}

// A joint's keypoint: its pixel (intrinsics fx, fy, cx, cy) minus the keypoint (u, v). Depths
// under 5 cm are held at 5 cm, which keeps the projection finite behind the lens.
struct Reprojection {
  static constexpr int kResiduals = 2;
  double fx, fy, cx, cy, u, v;
  // r and d r / d p at the joint's position p (the frame's translation unused).
  void operator()(const Vec3& p, const Vec3&, double* r, Eigen::Matrix<double, 2, 3>* dp,
                  Eigen::Matrix<double, 2, 3>* dtrans) const {
    const bool held = !(p.z() > 0.05);
    const double z = held ? 0.05 : p.z();
    r[0] = fx * p.x() / z + cx - u;
    r[1] = fy * p.y() / z + cy - v;
    *dp << fx / z, 0.0, held ? 0.0 : -fx * p.x() / (z * z), 0.0, fy / z, held ? 0.0 : -fy * p.y() / (z * z);
    dtrans->setZero();
  }
};

// A joint's offset from the pelvis against a target (m), times scale.
struct PelvisOffset {
  static constexpr int kResiduals = 3;
  Vec3 target;
  double scale;
  void operator()(const Vec3& p, const Vec3& trans, double* r, Eigen::Matrix3d* dp, Eigen::Matrix3d* dtrans) const {
    Eigen::Map<Vec3> residual(r);
    residual = (p - trans - target) * scale;
    *dp = scale * Mat3::Identity();
    *dtrans = -scale * Mat3::Identity();
  }
};

// A joint's position against a target (m), over sigma.
struct JointPosition {
  static constexpr int kResiduals = 3;
  Vec3 target;
  double inv_sigma;
  void operator()(const Vec3& p, const Vec3&, double* r, Eigen::Matrix3d* dp, Eigen::Matrix3d* dtrans) const {
    Eigen::Map<Vec3> residual(r);
    residual = (p - target) * inv_sigma;
    *dp = inv_sigma * Mat3::Identity();
    dtrans->setZero();
  }
};

// Whether a JointCost's skeleton is a parameter block of its own or a constant it reads.
enum class Skeleton { kConstant, kVariable };

// Term's residuals on one joint, over the blocks chain_blocks gives: trans, root, the chain's
// rotations; then, with a variable skeleton, the kBones rest offsets (which `offsets` points at).
template <typename Term>
class JointCost : public ceres::CostFunction {
 public:
  static constexpr int N = Term::kResiduals;
  JointCost(Term term, int joint, std::vector<int> chain, const double* offsets,
            Skeleton skeleton = Skeleton::kConstant)
      : term_(term), joint_(joint), chain_(std::move(chain)), offsets_(offsets),
        variable_(skeleton == Skeleton::kVariable) {
    set_num_residuals(N);
    for (size_t b = 0; b < 2 + chain_.size(); ++b) mutable_parameter_block_sizes()->push_back(3);
    if (variable_) mutable_parameter_block_sizes()->push_back(kBones);
  }

  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const size_t n = 2 + chain_.size();  // blocks before the skeleton's
    const double* offsets = variable_ ? parameters[n] : offsets_;
    const bool skeleton_jacobian = variable_ && jacobians && jacobians[n];
    std::array<Mat3, kNumJoints + 1> dp, dp_doffsets;
    const Vec3 p = chain_position_jacobian(parameters, chain_, offsets, joint_, dp.data(),
                                           skeleton_jacobian ? dp_doffsets.data() : nullptr);
    Eigen::Matrix<double, N, 3> dr_dp, dr_dtrans;
    term_(p, Eigen::Map<const Vec3>(parameters[0]), residuals, &dr_dp, &dr_dtrans);
    if (!jacobians) return true;
    for (size_t b = 0; b < n; ++b) {
      if (!jacobians[b]) continue;
      Eigen::Map<Eigen::Matrix<double, N, 3, Eigen::RowMajor>> J(jacobians[b]);
      J = dr_dp * dp[b];
      if (b == 0) J += dr_dtrans;
    }
    if (skeleton_jacobian) {
      Eigen::Map<Eigen::Matrix<double, N, kBones, Eigen::RowMajor>> J(jacobians[n]);
      J.setZero();
      if (joint_ != kPelvis)
        for (size_t e = 0; e <= chain_.size(); ++e) {
          const int child = e < chain_.size() ? chain_[e] : joint_;
          J.template middleCols<3>(3 * (child - 1)) = dr_dp * dp_doffsets[e];
        }
    }
    return true;
  }

 private:
  Term term_;
  int joint_;
  std::vector<int> chain_;
  const double* offsets_;
  bool variable_;
};

}  // namespace grammar::init_terms
