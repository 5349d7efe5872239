#include "grammar/pose_prior.h"

#include <cmath>
#include <limits>

#include "grammar/errors.h"

namespace grammar {

PosePrior PosePrior::from_weight_file(const WeightFile& file, const std::string& source) {
  if (file.kind != kPosePriorFileKind)
    throw FileError(source, 0, std::string("expected a ") + kPosePriorFileKind + " file, got kind '" + file.kind + "'");
  for (const char* name : {"weights", "means", "precision_cholesky", "log_norm"})
    if (!file.has_tensor(name)) throw FileError(source, 0, std::string("missing tensor '") + name + "'");
  const Eigen::MatrixXf& means = file.tensor("means");
  const Eigen::MatrixXf& chol = file.tensor("precision_cholesky");
  const Eigen::MatrixXf& log_norm = file.tensor("log_norm");
  const Eigen::Index K = means.rows(), D = means.cols();
  if (K < 1 || D != 63)
    throw FileError(source, 0, "means must be K x 63, got " + std::to_string(K) + " x " + std::to_string(D));
  if (chol.rows() != K * D || chol.cols() != D)
    throw FileError(source, 0, "precision_cholesky must be " + std::to_string(K * D) + " x " + std::to_string(D));
  if (log_norm.rows() != K || log_norm.cols() != 1)
    throw FileError(source, 0, "log_norm must be " + std::to_string(K) + " x 1");
  PosePrior p;
  p.dim_ = static_cast<int>(D);
  p.min_log_norm_ = std::numeric_limits<double>::infinity();
  for (Eigen::Index k = 0; k < K; ++k) {
    p.means_.push_back(means.row(k).transpose().cast<double>());
    p.whitening_.push_back(chol.block(k * D, 0, D, D).transpose().cast<double>());
    p.log_norm_.push_back(log_norm(k, 0));
    if (!std::isfinite(p.log_norm_.back()) || !p.whitening_.back().allFinite())
      throw FileError(source, 0, "component " + std::to_string(k) + " is not finite");
    p.min_log_norm_ = std::min(p.min_log_norm_, p.log_norm_.back());
  }
  p.set_rest_pose(template_offsets());
  if (file.has_tensor("bone_directions") || file.has_tensor("bone_lengths")) {
    if (!file.has_tensor("bone_directions") || !file.has_tensor("bone_lengths"))
      throw FileError(source, 0, "bone_directions and bone_lengths come together");
    const Eigen::MatrixXf& d = file.tensor("bone_directions");
    const Eigen::MatrixXf& l = file.tensor("bone_lengths");
    if (d.rows() != kNumJoints || d.cols() != 3 || l.rows() != kNumJoints || l.cols() != 1)
      throw FileError(source, 0, "bone_directions must be 22 x 3 and bone_lengths 22 x 1");
    Offsets o;
    for (int j = 0; j < kNumJoints; ++j) o.row(j) = d.row(j).cast<double>() * l(j, 0);
    p.set_rest_pose(o);
  }
  return p;
}

void PosePrior::set_rest_pose(const Offsets& offsets) {
  for (int j = 1; j < kNumJoints; ++j) {
    lengths_(j) = offsets.row(j).norm();
    if (!(lengths_(j) > 1e-6)) throw InvalidArgument("rest pose: bone " + std::string(kJointNames[j]) + " has no length");
    directions_.row(j) = offsets.row(j) / lengths_(j);
  }
}

PosePrior PosePrior::standard_normal(int dim) {
  PosePrior p;
  p.set_rest_pose(template_offsets());
  p.dim_ = dim;
  p.means_.push_back(Eigen::VectorXd::Zero(dim));
  p.whitening_.push_back(Eigen::MatrixXd::Identity(dim, dim));
  p.log_norm_.push_back(0.5 * dim * std::log(2.0 * M_PI));
  p.min_log_norm_ = p.log_norm_[0];
  return p;
}

Eigen::VectorXd PosePrior::residual(int k, const Eigen::VectorXd& x) const {
  return whitening_[k] * (x - means_[k]);
}

int PosePrior::nearest(const Eigen::VectorXd& x) const {
  int best = 0;
  double best_cost = std::numeric_limits<double>::infinity();
  for (int k = 0; k < components(); ++k) {
    const double c = log_norm_[k] + 0.5 * residual(k, x).squaredNorm();
    if (c < best_cost) best_cost = c, best = k;
  }
  return best;
}

double PosePrior::cost(const Eigen::VectorXd& x, Eigen::VectorXd* gradient) const {
  if (x.size() != dim_)
    throw InvalidArgument("pose prior: expected " + std::to_string(dim_) + " numbers, got " + std::to_string(x.size()));
  const int k = nearest(x);
  const Eigen::VectorXd r = residual(k, x);
  if (gradient) *gradient = whitening_[k].transpose() * r;
  return log_norm_[k] + 0.5 * r.squaredNorm();
}

Offsets mean_skeleton(const PosePrior& prior) {
  Offsets offsets = prior.bone_directions();
  for (int j = 1; j < kNumJoints; ++j) offsets.row(j) *= prior.mean_bone_lengths()(j);
  return offsets;
}

}  // namespace grammar
