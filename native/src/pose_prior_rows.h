// The pose prior (pose_prior.h) as Ceres residuals over many frames, its rows split by joint so
// that each residual block touches only the rotations its rows read. Internal to the library
// (init.cpp, init2d.cpp).
//
// A component's whitening is triangular, so the prior's three rows of joint i read only the
// rotations of joints i..20 (or 0..i). As one 64-row block on all 21 rotations, the prior made 88%
// of the products that build the 2D initialiser's normal equations; split, it needs 36% of them.
// The nearest component, which every row depends on, is picked once per frame and evaluation
// point by Ceres's EvaluationCallback, before any residual is evaluated.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include <ceres/ceres.h>

#include "grammar/pose_prior.h"

namespace grammar::init_terms {

class FramePosePriors;

// Rows 3i..3i+2 of one frame's whitened residual sqrt(weight) L_k^T (x - mu_k), k the frame's
// nearest component; the last row block also carries the component's constant,
// sqrt(2 weight (log_norm_k - min log_norm)), whose derivative is zero. Parameter blocks: the
// rotations of `joints` (those the rows read, in joint order).
class PosePriorRows : public ceres::CostFunction {
 public:
  PosePriorRows(const FramePosePriors& priors, int frame, int row_block, std::vector<int> joints);
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override;

 private:
  const FramePosePriors& priors_;
  int frame_, row_block_;
  std::vector<int> joints_;
  bool last_;
};

// The prior on each added frame's 21 body rotations, at `weight`. Pass it as the problem's
// evaluation_callback (problem_options() does) and keep it alive as long as the problem. Its rows
// refuse to evaluate (return false) at a point it was not told of, e.g. outside a solve.
class FramePosePriors : public ceres::EvaluationCallback {
 public:
  // Component k's rows of row block i on the rotations it reads, side by side (row-major, so that
  // an evaluation reads them in order).
  using RowBlock = Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor>;

  FramePosePriors(const PosePrior& prior, double weight) : prior_(prior), scale_(std::sqrt(weight)) {
    find_support();
    for (int k = 0; k < prior.components(); ++k) {
      rows_.emplace_back();
      for (size_t i = 0; i < support_.size(); ++i) {
        RowBlock rows(3, 3 * support_[i].size());
        for (size_t b = 0; b < support_[i].size(); ++b)
          rows.middleCols<3>(3 * b) = prior.residual_jacobian(k).block<3, 3>(3 * i, 3 * support_[i][b]);
        rows_[k].push_back(rows);
      }
    }
  }

  // Options for a Problem with this as its evaluation callback.
  ceres::Problem::Options problem_options() {
    ceres::Problem::Options options;
    options.evaluation_callback = this;
    return options;
  }

  // Adds the rows of the frame whose rotations start at body (21 blocks of 3, one after another).
  void add(ceres::Problem* problem, double* body) {
    const int frame = static_cast<int>(bodies_.size());
    bodies_.push_back(body);
    nearest_.push_back(-1);  // until PrepareForEvaluation
    for (int i = 0; i < static_cast<int>(support_.size()); ++i) {
      if (support_[i].empty()) continue;  // rows of zeros whatever the pose
      std::vector<double*> blocks;
      for (int j : support_[i]) blocks.push_back(body + 3 * j);
      problem->AddResidualBlock(new PosePriorRows(*this, frame, i, support_[i]), nullptr, blocks);
    }
  }

  void PrepareForEvaluation(bool, bool new_evaluation_point) override {
    if (!new_evaluation_point) return;
    for (size_t f = 0; f < bodies_.size(); ++f)
      nearest_[f] = prior_.nearest(Eigen::Map<const Eigen::VectorXd>(bodies_[f], prior_.dim()));
  }

  const RowBlock& rows(int k, int i) const { return rows_[k][i]; }
  const PosePrior& prior() const { return prior_; }
  double scale() const { return scale_; }
  int nearest(int frame) const { return nearest_[frame]; }
  int last_row_block() const { return last_row_block_; }

 private:
  // Which rotations each row block reads: those where some component's whitening is not zero.
  void find_support() {
    const int joints = prior_.dim() / 3;
    support_.resize(joints);
    for (int i = 0; i < joints; ++i)
      for (int j = 0; j < joints; ++j) {
        bool reads = false;
        for (int k = 0; k < prior_.components(); ++k)
          reads = reads || (prior_.residual_jacobian(k).block(3 * i, 3 * j, 3, 3).array() != 0.0).any();
        if (reads) support_[i].push_back(j);
      }
    for (int i = 0; i < joints; ++i)
      if (!support_[i].empty()) last_row_block_ = i;
  }

  const PosePrior& prior_;
  double scale_;
  std::vector<std::vector<int>> support_;    // per row block, the joints whose rotations it reads
  int last_row_block_ = 0;                   // the last that reads any: it carries the constant
  std::vector<std::vector<RowBlock>> rows_;  // [component][row block]
  std::vector<double*> bodies_;
  std::vector<int> nearest_;
};

inline PosePriorRows::PosePriorRows(const FramePosePriors& priors, int frame, int row_block, std::vector<int> joints)
    : priors_(priors), frame_(frame), row_block_(row_block), joints_(std::move(joints)),
      last_(row_block == priors.last_row_block()) {
  set_num_residuals(last_ ? 4 : 3);
  for (size_t b = 0; b < joints_.size(); ++b) mutable_parameter_block_sizes()->push_back(3);
}

inline bool PosePriorRows::Evaluate(double const* const* parameters, double* residuals, double** jacobians) const {
  const int k = priors_.nearest(frame_);
  if (k < 0) return false;  // not evaluated through the problem's callback
  const PosePrior& prior = priors_.prior();
  const double s = priors_.scale();
  const FramePosePriors::RowBlock& rows = priors_.rows(k, row_block_);
  const Eigen::VectorXd& mean = prior.mean(k);
  Eigen::Map<Eigen::Vector3d> r(residuals);
  r.setZero();
  for (size_t b = 0; b < joints_.size(); ++b) {
    const auto cell = rows.middleCols<3>(3 * b);
    r += cell * (Eigen::Map<const Eigen::Vector3d>(parameters[b]) - mean.segment<3>(3 * joints_[b]));
    if (jacobians && jacobians[b]) {
      Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>> J(jacobians[b], num_residuals(), 3);
      J.topRows<3>() = s * cell;
      if (last_) J.row(3).setZero();
    }
  }
  r *= s;
  if (last_) residuals[3] = s * std::sqrt(2.0 * std::max(0.0, prior.log_norm(k) - prior.min_log_norm()));
  return true;
}

}  // namespace grammar::init_terms
