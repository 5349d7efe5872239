#include "grammar/model.h"

#include <cmath>
#include <random>
#include <sstream>

#include "grammar/errors.h"
#include "grammar/rotation.h"

namespace grammar {

using nn::Matrix;
using nn::Scalar;
using nn::Vector;

namespace {

// The residual r (207 numbers) between two states: x's additive parts as differences and each
// rotation as the axis-angle of N P^T. Where its parts start (x's are state.h's).
constexpr int kRJoints = 75, kRJointVel = 141;
constexpr int kNumRotations = 22;
constexpr int kContactOut = kNumContactJoints;

// Where rotation k (0 the root, k the k-th body joint) lives in r (3; in x: state.h's x_rotation).
int r_rotation(int k) { return k == 0 ? 6 : 12 + 3 * (k - 1); }
// Additive parts as (x index, r index, count).
constexpr int kAdditive[5][3] = {{kXTrans, 0, 3}, {kXTransVel, 3, 3}, {kXRootAngVel, 9, 3}, {kXJoints, kRJoints, 66},
                                 {kXJointVel, kRJointVel, 66}};

Mat3 get_rotation(const Matrix& x, Eigen::Index col, int k) {
  const int at = x_rotation(k);
  Mat3 R;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) R(r, c) = x(at + 3 * r + c, col);
  return R;
}
void set_rotation(Matrix* x, Eigen::Index col, int k, const Mat3& R) {
  const int at = x_rotation(k);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) (*x)(at + 3 * r + c, col) = static_cast<Scalar>(R(r, c));
}
Vec3 get3(const Matrix& m, int row, Eigen::Index col) { return m.block<3, 1>(row, col).cast<double>(); }

Matrix normalize(const Matrix& v, const Vector& mean, const Vector& std) {
  return ((v.colwise() - mean).array().colwise() / std.array()).matrix();
}
Matrix vstack(const Matrix& a, const Matrix& b) {
  Matrix out(a.rows() + b.rows(), a.cols());
  out << a, b;
  return out;
}

// KL(N(mq, exp(lq)) || N(mp, exp(lp))) summed over rows, averaged over columns; gradients scaled
// by `scale` written to the four d* matrices when they are not null.
double gaussian_kl(const Gaussian& q, const Gaussian& p, Scalar scale, Matrix* dmq, Matrix* dlq, Matrix* dmp,
                   Matrix* dlp) {
  const nn::Array vq = q.log_var.array().exp(), inv_vp = (-p.log_var.array()).exp();
  const nn::Array diff = q.mean.array() - p.mean.array();
  const nn::Array kl = 0.5f * (p.log_var.array() - q.log_var.array() + (vq + diff.square()) * inv_vp - 1.0f);
  const double B = static_cast<double>(q.mean.cols());
  if (dmq) {
    const Scalar s = scale / static_cast<Scalar>(B);
    *dmq = (s * diff * inv_vp).matrix();
    *dmp = -*dmq;
    *dlq = (s * 0.5f * (vq * inv_vp - 1.0f)).matrix();
    *dlp = (s * 0.5f * (1.0f - (vq + diff.square()) * inv_vp)).matrix();
  }
  return kl.cast<double>().sum() / B;
}

Gaussian split(const Matrix& out, int latent) { return {out.topRows(latent), out.bottomRows(latent)}; }

// d/da of L(exp(a) P) from G = dL/dR at R = exp(a) P: J_r(a) vee(G R^T - R G^T).
Vec3 rotation_residual_gradient(const Vec3& a, const Mat3& R, const Mat3& G) {
  const Mat3 M = G * R.transpose();
  const Vec3 w(M(2, 1) - M(1, 2), M(0, 2) - M(2, 0), M(1, 0) - M(0, 1));
  return right_jacobian_so3(a) * w;
}

}  // namespace

// ---- small types ----

std::string ModelConfig::describe() const {
  std::ostringstream s;
  s << (interaction ? "GraMMaR" : "HuMoR baseline") << ": encoder/prior " << depth << "x" << hidden << ", decoder "
    << decoder_depth << "x" << decoder_hidden << ", latent " << latent_motion;
  if (interaction) s << "+" << latent_interaction << ", interaction " << depth << "x" << interaction_hidden;
  return s.str();
}

LossTerms& LossTerms::operator+=(const LossTerms& o) {
  for (const auto& [name, field] : kLossTermFields) this->*field += o.*field;
  return *this;
}

LossTerms LossTerms::scaled(double s) const {
  LossTerms r = *this;
  for (const auto& [name, field] : kLossTermFields) r.*field *= s;
  return r;
}

// ---- residuals and statistics ----

Matrix residual_targets(const Matrix& x_prev, const Matrix& x_next) {
  if (x_prev.rows() != kMotionStateSize || x_next.rows() != kMotionStateSize || x_prev.cols() != x_next.cols())
    throw InvalidArgument("residual targets: expected two 339 x B matrices, got " + std::to_string(x_prev.rows()) +
                          " x " + std::to_string(x_prev.cols()) + " and " + std::to_string(x_next.rows()) + " x " +
                          std::to_string(x_next.cols()));
  Matrix r(kResidualSize, x_prev.cols());
#pragma omp parallel for schedule(static)
  for (Eigen::Index b = 0; b < x_prev.cols(); ++b) {
    for (const auto& a : kAdditive)
      r.block(a[1], b, a[2], 1) = x_next.block(a[0], b, a[2], 1) - x_prev.block(a[0], b, a[2], 1);
    for (int k = 0; k < kNumRotations; ++k) {
      const Mat3 P = project_to_rotation(get_rotation(x_prev, b, k));
      const Mat3 N = project_to_rotation(get_rotation(x_next, b, k));
      r.block<3, 1>(r_rotation(k), b) = log_so3(N * P.transpose()).cast<Scalar>();
    }
  }
  return r;
}

void perturb_conditioning(Transitions* batch, const Normalization& n, double scale, uint64_t seed) {
  if (scale <= 0) return;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  for (Eigen::Index b = 0; b < batch->x_prev.cols(); ++b) {
    const double s = scale * uniform(rng);
    for (const auto& a : kAdditive)
      for (int i = 0; i < a[2]; ++i)
        batch->x_prev(a[0] + i, b) += static_cast<Scalar>(s * n.dx_std(a[1] + i) * normal(rng));
    for (int k = 0; k < kNumRotations; ++k) {
      Vec3 w;
      for (int i = 0; i < 3; ++i) w(i) = s * n.dx_std(r_rotation(k) + i) * normal(rng);
      set_rotation(&batch->x_prev, b, k, exp_so3(w) * project_to_rotation(get_rotation(batch->x_prev, b, k)));
    }
    if (batch->g_prev.rows() == kInteractionStateSize && n.dg_std.size() == kInteractionStateSize)
      for (int i = 0; i < kInteractionStateSize; ++i)
        batch->g_prev(i, b) += static_cast<Scalar>(s * n.dg_std(i) * normal(rng));
  }
}

namespace {
void mean_std(const Matrix& m, Scalar floor, Vector* mean, Vector* std) {
  const Eigen::MatrixXd d = m.cast<double>();
  const Eigen::VectorXd mu = d.rowwise().mean();
  const Eigen::VectorXd var = (d.colwise() - mu).array().square().rowwise().mean();
  *mean = mu.cast<Scalar>();
  *std = var.array().sqrt().max(static_cast<double>(floor)).cast<Scalar>().matrix();
}
}  // namespace

Normalization compute_normalization(const Transitions& data) {
  if (data.size() < 2) throw InvalidArgument("normalisation needs at least 2 transitions, got " + std::to_string(data.size()));
  Normalization n;
  mean_std(data.x_prev, 1e-2f, &n.x_mean, &n.x_std);
  mean_std(data.g_prev, 1e-2f, &n.g_mean, &n.g_std);
  mean_std(residual_targets(data.x_prev, data.x_next), 1e-4f, &n.dx_mean, &n.dx_std);
  mean_std(data.g_next - data.g_prev, 1e-4f, &n.dg_mean, &n.dg_std);
  return n;
}

// ---- the model ----

namespace {

// The layer sizes of each network of a configuration (the baseline has no interaction networks).
struct Networks {
  nn::MlpConfig motion_encoder, motion_prior, interaction_encoder, interaction_prior, decoder;
};

Networks networks(const ModelConfig& c) {
  const int Lm = c.latent_motion, Lg = c.interaction ? c.latent_interaction : 0;
  const int g = c.interaction ? kInteractionStateSize : 0;
  Networks n;
  n.motion_encoder = {2 * kMotionStateSize, 0, c.hidden, c.depth, 2 * Lm};
  n.motion_prior = {kMotionStateSize, 0, c.hidden, c.depth, 2 * Lm};
  n.interaction_encoder = {2 * kInteractionStateSize, 0, c.interaction_hidden, c.depth, 2 * Lg};
  n.interaction_prior = {kInteractionStateSize, 0, c.interaction_hidden, c.depth, 2 * Lg};
  n.decoder = {kMotionStateSize + g, Lm + Lg, c.decoder_hidden, c.decoder_depth, kResidualSize + g + kContactOut};
  return n;
}

// How many numbers a configuration's networks hold, before building them.
std::int64_t config_parameter_count(const ModelConfig& c) {
  const Networks n = networks(c);
  std::int64_t count = nn::Mlp::parameter_count(n.motion_encoder) + nn::Mlp::parameter_count(n.motion_prior) +
                       nn::Mlp::parameter_count(n.decoder);
  if (c.interaction)
    count += nn::Mlp::parameter_count(n.interaction_encoder) + nn::Mlp::parameter_count(n.interaction_prior);
  return count;
}

}  // namespace

MotionModel::MotionModel(const ModelConfig& config, const Normalization& normalization)
    : config_(config), norm_(normalization) {
  auto check = [](const Vector& v, int n, const char* what) {
    if (v.size() != n)
      throw InvalidArgument(std::string("normalisation ") + what + ": expected " + std::to_string(n) + " values, got " +
                            std::to_string(v.size()));
    if (!v.allFinite()) throw InvalidArgument(std::string("normalisation ") + what + " holds NaN or infinite values");
  };
  check(norm_.x_mean, kMotionStateSize, "x_mean");
  check(norm_.x_std, kMotionStateSize, "x_std");
  check(norm_.dx_mean, kResidualSize, "dx_mean");
  check(norm_.dx_std, kResidualSize, "dx_std");
  if (config.interaction) {
    check(norm_.g_mean, kInteractionStateSize, "g_mean");
    check(norm_.g_std, kInteractionStateSize, "g_std");
    check(norm_.dg_mean, kInteractionStateSize, "dg_mean");
    check(norm_.dg_std, kInteractionStateSize, "dg_std");
  }
  const int Lm = config.latent_motion, Lg = config.latent_interaction;
  if (Lm <= 0 || (config.interaction && Lg <= 0))
    throw InvalidArgument("latent sizes must be positive, got " + std::to_string(Lm) + " and " + std::to_string(Lg));
  const Networks n = networks(config);
  motion_encoder_ = nn::Mlp(n.motion_encoder, "motion_encoder");
  motion_prior_ = nn::Mlp(n.motion_prior, "motion_prior");
  if (config.interaction) {
    interaction_encoder_ = nn::Mlp(n.interaction_encoder, "interaction_encoder");
    interaction_prior_ = nn::Mlp(n.interaction_prior, "interaction_prior");
  }
  decoder_ = nn::Mlp(n.decoder, "decoder");
}

void MotionModel::init(uint64_t seed) {
  std::mt19937 rng(static_cast<std::mt19937::result_type>(seed));
  motion_encoder_.init(rng, 0.1f);
  motion_prior_.init(rng, 0.1f);
  if (config_.interaction) {
    interaction_encoder_.init(rng, 0.1f);
    interaction_prior_.init(rng, 0.1f);
  }
  decoder_.init(rng, 0.1f);
}

nn::ParameterList MotionModel::parameters() {
  nn::ParameterList list;
  for (nn::Mlp* m : {&motion_encoder_, &motion_prior_, &interaction_encoder_, &interaction_prior_, &decoder_}) {
    if (m->config().output == 0) continue;  // the baseline has no interaction networks
    for (nn::Parameter* p : m->parameters()) list.push_back(p);
  }
  return list;
}

Gaussian MotionModel::encode_motion(const Matrix& x_prev, const Matrix& x_next) const {
  const Matrix in = vstack(normalize(x_prev, norm_.x_mean, norm_.x_std), normalize(x_next, norm_.x_mean, norm_.x_std));
  return split(motion_encoder_.forward(in, nullptr, nullptr), config_.latent_motion);
}

Gaussian MotionModel::prior_motion(const Matrix& x_prev) const {
  return split(motion_prior_.forward(normalize(x_prev, norm_.x_mean, norm_.x_std), nullptr, nullptr),
               config_.latent_motion);
}

Gaussian MotionModel::encode_interaction(const Matrix& g_prev, const Matrix& g_next) const {
  if (!config_.interaction) throw InvalidArgument("the HuMoR baseline has no interaction encoder");
  const Matrix in = vstack(normalize(g_prev, norm_.g_mean, norm_.g_std), normalize(g_next, norm_.g_mean, norm_.g_std));
  return split(interaction_encoder_.forward(in, nullptr, nullptr), config_.latent_interaction);
}

Gaussian MotionModel::prior_interaction(const Matrix& g_prev) const {
  if (!config_.interaction) throw InvalidArgument("the HuMoR baseline has no interaction prior");
  return split(interaction_prior_.forward(normalize(g_prev, norm_.g_mean, norm_.g_std), nullptr, nullptr),
               config_.latent_interaction);
}

Matrix apply_residuals(const Matrix& x_prev, const Matrix& r) {
  if (x_prev.rows() != kMotionStateSize || r.rows() != kResidualSize || x_prev.cols() != r.cols())
    throw InvalidArgument("apply_residuals: expected 339 x B states and 207 x B residuals, got " +
                          std::to_string(x_prev.rows()) + " x " + std::to_string(x_prev.cols()) + " and " +
                          std::to_string(r.rows()) + " x " + std::to_string(r.cols()));
  Matrix x(kMotionStateSize, x_prev.cols());
#pragma omp parallel for schedule(static)
  for (Eigen::Index b = 0; b < x_prev.cols(); ++b) {
    for (const auto& a : kAdditive) x.block(a[0], b, a[2], 1) = x_prev.block(a[0], b, a[2], 1) + r.block(a[1], b, a[2], 1);
    for (int k = 0; k < kNumRotations; ++k)
      set_rotation(&x, b, k, exp_so3(get3(r, r_rotation(k), b)) * get_rotation(x_prev, b, k));
  }
  return x;
}

Matrix MotionModel::physical_residuals(const Matrix& normalised) const {
  return (normalised.array().colwise() * norm_.dx_std.array()).colwise() + norm_.dx_mean.array();
}

namespace {
// g recomputed from a motion state: each joint's height and vertical velocity (ground z = 0).
Matrix interaction_from_state(const Matrix& x) {
  Matrix g(kInteractionStateSize, x.cols());
  for (int j = 0; j < kNumJoints; ++j) {
    g.row(2 * j) = x.row(kXJoints + 3 * j + 2);
    g.row(2 * j + 1) = x.row(kXJointVel + 3 * j + 2);
  }
  return g;
}
}  // namespace

Prediction MotionModel::decode(const Matrix& z, const Matrix& x_prev, const Matrix& g_prev,
                               DecodeCache* cache) const {
  if (z.rows() != latent_size() || x_prev.rows() != kMotionStateSize || z.cols() != x_prev.cols())
    throw InvalidArgument("decode: expected z " + std::to_string(latent_size()) + " x B and x_prev 339 x B, got " +
                          std::to_string(z.rows()) + " x " + std::to_string(z.cols()) + " and " +
                          std::to_string(x_prev.rows()) + " x " + std::to_string(x_prev.cols()));
  Matrix in = normalize(x_prev, norm_.x_mean, norm_.x_std);
  if (config_.interaction) {
    if (g_prev.rows() != kInteractionStateSize || g_prev.cols() != x_prev.cols())
      throw InvalidArgument("decode: expected g_prev 44 x " + std::to_string(x_prev.cols()));
    in = vstack(in, normalize(g_prev, norm_.g_mean, norm_.g_std));
  }
  const Matrix out = decoder_.forward(in, &z, cache ? &cache->mlp : nullptr);
  if (cache) {
    cache->x_prev = x_prev;
    cache->g_prev = config_.interaction ? g_prev : Matrix();
    cache->out = out;
  }
  Prediction p;
  p.x = apply_residuals(x_prev, physical_residuals(out.topRows(kResidualSize)));
  if (config_.interaction) {
    p.g = g_prev + ((out.middleRows(kResidualSize, kInteractionStateSize).array().colwise() * norm_.dg_std.array())
                        .colwise() +
                    norm_.dg_mean.array())
                       .matrix();
  } else {
    p.g = interaction_from_state(p.x);
  }
  p.contact_logits = out.bottomRows(kContactOut);
  return p;
}

MotionModel::DecodeGradient MotionModel::decode_backward(const DecodeCache& cache, const Matrix& dx_in,
                                                         const Matrix& dg_in, const Matrix& dlogits) const {
  const Eigen::Index B = cache.x_prev.cols();
  const bool gi = config_.interaction;
  auto or_zero = [&](const Matrix& m, int rows, const char* what) {
    if (m.size() == 0) return Matrix(Matrix::Zero(rows, B));
    if (m.rows() != rows || m.cols() != B)
      throw InvalidArgument(std::string("decode_backward: expected ") + what + " " + std::to_string(rows) + " x " +
                            std::to_string(B) + ", got " + std::to_string(m.rows()) + " x " + std::to_string(m.cols()));
    return m;
  };
  Matrix dx = or_zero(dx_in, kMotionStateSize, "dx");
  const Matrix dg = or_zero(dg_in, kInteractionStateSize, "dg");
  DecodeGradient grad;
  grad.x_prev = Matrix::Zero(kMotionStateSize, B);
  if (gi) {
    grad.g_prev = dg;  // g = g_prev + residual
  } else {             // the baseline's g is read off its joints
    for (int j = 0; j < kNumJoints; ++j) {
      dx.row(kXJoints + 3 * j + 2) += dg.row(2 * j);
      dx.row(kXJointVel + 3 * j + 2) += dg.row(2 * j + 1);
    }
  }
  Matrix dout = Matrix::Zero(cache.out.rows(), B);
  const Matrix r = physical_residuals(cache.out.topRows(kResidualSize));
  Matrix dr = Matrix::Zero(kResidualSize, B);  // physical residual gradients
#pragma omp parallel for schedule(static) if (B >= 8)
  for (Eigen::Index b = 0; b < B; ++b) {
    for (const auto& a : kAdditive) {
      grad.x_prev.block(a[0], b, a[2], 1) += dx.block(a[0], b, a[2], 1);
      dr.block(a[1], b, a[2], 1) = dx.block(a[0], b, a[2], 1);
    }
    for (int k = 0; k < kNumRotations; ++k) {
      const Vec3 a = get3(r, r_rotation(k), b);
      const Mat3 E = exp_so3(a), P = get_rotation(cache.x_prev, b, k);
      Mat3 G;
      for (int i = 0; i < 3; ++i)
        for (int c = 0; c < 3; ++c) G(i, c) = dx(x_rotation(k) + 3 * i + c, b);
      dr.block<3, 1>(r_rotation(k), b) = rotation_residual_gradient(a, E * P, G).cast<Scalar>();
      const Mat3 dP = E.transpose() * G;
      for (int i = 0; i < 3; ++i)
        for (int c = 0; c < 3; ++c) grad.x_prev(x_rotation(k) + 3 * i + c, b) += static_cast<Scalar>(dP(i, c));
    }
  }
  dout.topRows(kResidualSize) = (dr.array().colwise() * norm_.dx_std.array()).matrix();
  if (gi) dout.middleRows(kResidualSize, kInteractionStateSize) = (dg.array().colwise() * norm_.dg_std.array()).matrix();
  dout.bottomRows(kContactOut) = or_zero(dlogits, kContactOut, "dlogits");
  Matrix din;
  decoder_.input_gradient(cache.mlp, dout, &din, &grad.z);
  grad.x_prev += (din.topRows(kMotionStateSize).array().colwise() / norm_.x_std.array()).matrix();
  if (gi)
    grad.g_prev += (din.bottomRows(kInteractionStateSize).array().colwise() / norm_.g_std.array()).matrix();
  return grad;
}

MotionModel::PriorTerm MotionModel::prior_nll(const Matrix& z, const Matrix& x_prev, const Matrix& g_prev) const {
  const bool gi = config_.interaction;
  const int Lm = config_.latent_motion, Lg = gi ? config_.latent_interaction : 0;
  const Eigen::Index B = x_prev.cols();
  if (z.rows() != Lm + Lg || z.cols() != B || x_prev.rows() != kMotionStateSize ||
      (gi && (g_prev.rows() != kInteractionStateSize || g_prev.cols() != B)))
    throw InvalidArgument("prior_nll: expected z " + std::to_string(Lm + Lg) + " x B, x_prev 339 x B" +
                          (gi ? std::string(" and g_prev 44 x B") : std::string()) + " with the same B");
  constexpr double kLog2Pi = 1.8378770664093453;
  PriorTerm term;
  term.nll = nn::Vector::Zero(B);
  term.z.resize(Lm + Lg, B);
  // One branch: NLL of z_part under N(mean, exp(log_var)), gradients into dz_part and d(out).
  auto branch = [&](const Matrix& out, const auto& zp, int L, auto dz_part) {
    const nn::Array mean = out.topRows(L).array(), log_var = out.bottomRows(L).array();
    const nn::Array inv = (-log_var).exp(), d = zp.array() - mean;
    term.nll += (0.5 * (d.square() * inv + log_var + kLog2Pi)).colwise().sum().matrix().transpose().cast<Scalar>();
    dz_part = (d * inv).matrix();
    Matrix dout(2 * L, B);
    dout.topRows(L) = (-d * inv).matrix();
    dout.bottomRows(L) = (0.5f * (1.0f - d.square() * inv)).matrix();
    return dout;
  };
  nn::Mlp::Cache cm;
  const Matrix xp = normalize(x_prev, norm_.x_mean, norm_.x_std);
  const Matrix om = motion_prior_.forward(xp, nullptr, &cm);
  const Matrix dom = branch(om, z.topRows(Lm), Lm, term.z.topRows(Lm));
  Matrix din;
  motion_prior_.input_gradient(cm, dom, &din, nullptr);
  term.x_prev = (din.array().colwise() / norm_.x_std.array()).matrix();
  if (gi) {
    nn::Mlp::Cache cg;
    const Matrix og = interaction_prior_.forward(normalize(g_prev, norm_.g_mean, norm_.g_std), nullptr, &cg);
    const Matrix dog = branch(og, z.bottomRows(Lg), Lg, term.z.bottomRows(Lg));
    interaction_prior_.input_gradient(cg, dog, &din, nullptr);
    term.g_prev = (din.array().colwise() / norm_.g_std.array()).matrix();
  }
  return term;
}

LossTerms MotionModel::train_step(const Transitions& batch, const LossWeights& weights, uint64_t noise_seed,
                                  Prediction* predicted) {
  std::mt19937 rng(static_cast<std::mt19937::result_type>(noise_seed));
  std::normal_distribution<float> normal;
  Matrix noise(latent_size(), batch.size());
  for (Eigen::Index k = 0; k < noise.size(); ++k) noise.data()[k] = normal(rng);
  return run(batch, weights, &noise, true, predicted);
}

LossTerms MotionModel::evaluate(const Transitions& batch, const LossWeights& weights, Prediction* predicted) const {
  // run() writes gradients only when asked to; here it only reads the model.
  return const_cast<MotionModel*>(this)->run(batch, weights, nullptr, false, predicted);
}

// What one pass of the training loss keeps from its forward half for its backward half.
struct MotionModel::Forward {
  int B = 0, Lm = 0, Lg = 0;
  bool gi = false, backward = false;
  Scalar inv_B = 0;
  nn::Mlp::Cache c_qm, c_pm, c_qg, c_pg, c_dec;
  Gaussian qm, pm, qg, pg;
  Matrix xp, gp, sigma_eps, out, dout, g_hat, r_phys, x_hat, dx_hat, dr_rot;
  Matrix dmq, dlq, dmp, dlp, dmqg, dlqg, dmpg, dlpg;  // KL gradients
};

void MotionModel::check_batch(const Transitions& batch) const {
  const int B = batch.size();
  auto expect = [&](const Matrix& m, int rows, const char* what) {
    if (m.rows() != rows || m.cols() != B)
      throw InvalidArgument(std::string("batch ") + what + ": expected " + std::to_string(rows) + " x " +
                            std::to_string(B) + ", got " + std::to_string(m.rows()) + " x " + std::to_string(m.cols()));
  };
  if (B < 1) throw InvalidArgument("batch: expected at least one transition");
  expect(batch.x_next, kMotionStateSize, "x_next");
  expect(batch.x_prev, kMotionStateSize, "x_prev");
  expect(batch.contacts, kContactOut, "contacts");
  expect(batch.offsets, 3 * kNumJoints, "offsets");
  if (config_.interaction) {
    expect(batch.g_prev, kInteractionStateSize, "g_prev");
    expect(batch.g_next, kInteractionStateSize, "g_next");
  }
}

LossTerms MotionModel::run(const Transitions& batch, const LossWeights& w, const Matrix* noise, bool backward,
                           Prediction* predicted) {
  check_batch(batch);
  Forward f;
  f.B = batch.size();
  f.gi = config_.interaction;
  f.backward = backward;
  f.Lm = config_.latent_motion;
  f.Lg = f.gi ? config_.latent_interaction : 0;
  f.inv_B = 1.0f / static_cast<Scalar>(f.B);
  LossTerms loss;
  encode_and_decode(batch, noise, &f);
  output_losses(batch, w, &f, &loss);
  loss.joint_consistency = joint_consistency_loss(batch, w, &f);
  loss.total = w.reconstruction_x * loss.reconstruction_x + w.reconstruction_g * loss.reconstruction_g +
               w.kl * (loss.kl_motion + loss.kl_interaction) + w.consistency * loss.consistency +
               w.contact * loss.contact + w.joint_consistency * loss.joint_consistency;
  if (predicted) {
    predicted->x = f.x_hat;
    predicted->g = f.gi ? f.g_hat : interaction_from_state(f.x_hat);
    predicted->contact_logits = f.out.bottomRows(kContactOut);
  }
  if (backward) backpropagate(noise != nullptr, &f);
  return loss;
}

void MotionModel::encode_and_decode(const Transitions& batch, const Matrix* noise, Forward* f) const {
  // Encoders and priors.
  const bool keep = f->backward;
  f->xp = normalize(batch.x_prev, norm_.x_mean, norm_.x_std);
  const Matrix xn = normalize(batch.x_next, norm_.x_mean, norm_.x_std);
  f->qm = split(motion_encoder_.forward(vstack(f->xp, xn), nullptr, keep ? &f->c_qm : nullptr), f->Lm);
  f->pm = split(motion_prior_.forward(f->xp, nullptr, keep ? &f->c_pm : nullptr), f->Lm);
  if (f->gi) {
    f->gp = normalize(batch.g_prev, norm_.g_mean, norm_.g_std);
    const Matrix gn = normalize(batch.g_next, norm_.g_mean, norm_.g_std);
    f->qg = split(interaction_encoder_.forward(vstack(f->gp, gn), nullptr, keep ? &f->c_qg : nullptr), f->Lg);
    f->pg = split(interaction_prior_.forward(f->gp, nullptr, keep ? &f->c_pg : nullptr), f->Lg);
  }

  // Latent: reparameterised sample, or the posterior mean.
  Matrix z(f->Lm + f->Lg, f->B);
  z.topRows(f->Lm) = f->qm.mean;
  if (f->gi) z.bottomRows(f->Lg) = f->qg.mean;
  if (noise) {
    Matrix log_var(f->Lm + f->Lg, f->B);
    log_var.topRows(f->Lm) = f->qm.log_var;
    if (f->gi) log_var.bottomRows(f->Lg) = f->qg.log_var;
    f->sigma_eps = ((0.5f * log_var.array()).exp() * noise->array()).matrix();  // for the backward pass
    z += f->sigma_eps;
  }

  // Decoder.
  const Matrix dec_in = f->gi ? vstack(f->xp, f->gp) : f->xp;
  f->out = decoder_.forward(dec_in, &z, keep ? &f->c_dec : nullptr);
}

void MotionModel::output_losses(const Transitions& batch, const LossWeights& w, Forward* f, LossTerms* loss) const {
  const int B = f->B;
  const Scalar inv_B = f->inv_B;
  const Matrix& out = f->out;
  Matrix& dout = f->dout;
  dout = Matrix::Zero(out.rows(), B);
  const auto r_x = out.topRows(kResidualSize);

  // Reconstruction of x (in normalised residual units).
  const Matrix t_x = normalize(residual_targets(batch.x_prev, batch.x_next), norm_.dx_mean, norm_.dx_std);
  loss->reconstruction_x = (r_x - t_x).cast<double>().squaredNorm() * inv_B;
  dout.topRows(kResidualSize) = (2.0f * w.reconstruction_x * inv_B) * (r_x - t_x);

  // Reconstruction of g.
  if (f->gi) {
    const auto r_g = out.middleRows(kResidualSize, kInteractionStateSize);
    const Matrix t_g = normalize(batch.g_next - batch.g_prev, norm_.dg_mean, norm_.dg_std);
    loss->reconstruction_g = (r_g - t_g).cast<double>().squaredNorm() * inv_B;
    dout.middleRows(kResidualSize, kInteractionStateSize) = (2.0f * w.reconstruction_g * inv_B) * (r_g - t_g);
    f->g_hat = batch.g_prev +
               ((r_g.array().colwise() * norm_.dg_std.array()).colwise() + norm_.dg_mean.array()).matrix();
  }

  // KL terms.
  loss->kl_motion = gaussian_kl(f->qm, f->pm, w.kl, f->backward ? &f->dmq : nullptr, &f->dlq, &f->dmp, &f->dlp);
  if (f->gi)
    loss->kl_interaction =
        gaussian_kl(f->qg, f->pg, w.kl, f->backward ? &f->dmqg : nullptr, &f->dlqg, &f->dmpg, &f->dlpg);

  // Contacts: binary cross-entropy with logits.
  {
    const auto logits = out.bottomRows(kContactOut).array();
    const auto y = batch.contacts.array();
    const nn::Array softplus = logits.max(0.0f) + (-logits.abs()).exp().log1p();
    loss->contact = (softplus - y * logits).cast<double>().sum() * inv_B;
    const nn::Array sigmoid = 1.0f / (1.0f + (-logits).exp());
    dout.bottomRows(kContactOut) = ((w.contact * inv_B) * (sigmoid - y)).matrix();
  }

  // The predicted state in physical units; the physical residual gradients below are converted
  // to normalised-residual gradients through dx_std.
  f->r_phys = physical_residuals(r_x);
  f->x_hat = apply_residuals(batch.x_prev, f->r_phys);
  f->dx_hat = Matrix::Zero(kMotionStateSize, B);  // physical gradients of additive parts
  f->dr_rot = Matrix::Zero(kResidualSize, B);     // physical gradients of axis-angle residuals

  // Consistency of the predicted g with the predicted joints on the true ground (z = 0 here).
  if (f->gi) {
    const Matrix fx = interaction_from_state(f->x_hat);
    const Matrix d = ((f->g_hat - fx).array().colwise() / norm_.dg_std.array()).matrix();
    loss->consistency = d.cast<double>().squaredNorm() * inv_B;
    const Matrix dg = ((2.0f * w.consistency * inv_B) * d.array()).colwise() / norm_.dg_std.array();
    dout.middleRows(kResidualSize, kInteractionStateSize).array() += dg.array().colwise() * norm_.dg_std.array();
    for (int j = 0; j < kNumJoints; ++j) {
      f->dx_hat.row(kXJoints + 3 * j + 2) -= dg.row(2 * j);
      f->dx_hat.row(kXJointVel + 3 * j + 2) -= dg.row(2 * j + 1);
    }
  }
}

double MotionModel::joint_consistency_loss(const Transitions& batch, const LossWeights& w, Forward* f) const {
  // Predicted joints against forward kinematics of the predicted rotations.
  const int B = f->B;
  const Scalar inv_B = f->inv_B;
  const Matrix& x_hat = f->x_hat;
  const double fk_scale = norm_.dx_std.segment(kRJoints, 66).cast<double>().mean();
  std::vector<double> fk_loss(B, 0.0);
#pragma omp parallel for schedule(static)
  for (int b = 0; b < B; ++b) {
    std::array<Mat3, kNumJoints> R, G, dG;
    std::array<Vec3, kNumJoints> p, dp;
    for (int k = 0; k < kNumJoints; ++k) R[k] = get_rotation(x_hat, b, k);
    G[0] = R[0];
    p[0] = get3(x_hat, 0, b);
    for (int j = 1; j < kNumJoints; ++j) {
      const int par = kParents[j];
      G[j] = G[par] * R[j];
      p[j] = p[par] + G[par] * get3(batch.offsets, 3 * j, b);
    }
    double sum = 0.0;
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 diff = (get3(x_hat, kXJoints + 3 * j, b) - p[j]) / fk_scale;
      sum += diff.squaredNorm();
      const Vec3 g = (2.0 * w.joint_consistency * inv_B / fk_scale) * diff;
      f->dx_hat.block<3, 1>(kXJoints + 3 * j, b) += g.cast<Scalar>();
      dp[j] = -g;
      dG[j].setZero();
    }
    fk_loss[b] = sum;
    if (!f->backward) continue;
    std::array<Mat3, kNumJoints> dR;  // Euclidean gradients of the predicted rotations
    for (int j = kNumJoints - 1; j >= 1; --j) {
      const int par = kParents[j];
      dp[par] += dp[j];
      dG[par] += dp[j] * get3(batch.offsets, 3 * j, b).transpose();
      dR[j] = G[par].transpose() * dG[j];
      dG[par] += dG[j] * R[j].transpose();
    }
    dR[0] = dG[0];
    for (int k = 0; k < kNumJoints; ++k)
      f->dr_rot.block<3, 1>(r_rotation(k), b) +=
          rotation_residual_gradient(get3(f->r_phys, r_rotation(k), b), R[k], dR[k]).cast<Scalar>();
    f->dx_hat.block<3, 1>(0, b) += dp[0].cast<Scalar>();
  }
  double loss = 0.0;
  for (double v : fk_loss) loss += v;
  return loss * inv_B;
}

void MotionModel::backpropagate(bool sampled, Forward* f) {
  // Physical residual gradients to normalised ones.
  for (const auto& a : kAdditive) f->dr_rot.middleRows(a[1], a[2]) += f->dx_hat.middleRows(a[0], a[2]);
  f->dout.topRows(kResidualSize).array() += f->dr_rot.array().colwise() * norm_.dx_std.array();

  // Back through the decoder, the reparameterisation and the encoders/priors.
  Matrix dz;
  decoder_.backward(f->c_dec, f->dout, nullptr, &dz);
  if (sampled) {
    Matrix dlog_var = 0.5f * (dz.array() * f->sigma_eps.array()).matrix();
    f->dlq += dlog_var.topRows(f->Lm);
    if (f->gi) f->dlqg += dlog_var.bottomRows(f->Lg);
  }
  f->dmq += dz.topRows(f->Lm);
  motion_encoder_.backward(f->c_qm, vstack(f->dmq, f->dlq), nullptr, nullptr);
  motion_prior_.backward(f->c_pm, vstack(f->dmp, f->dlp), nullptr, nullptr);
  if (f->gi) {
    f->dmqg += dz.bottomRows(f->Lg);
    interaction_encoder_.backward(f->c_qg, vstack(f->dmqg, f->dlqg), nullptr, nullptr);
    interaction_prior_.backward(f->c_pg, vstack(f->dmpg, f->dlpg), nullptr, nullptr);
  }
}

// ---- re-canonicalisation ----

void recanonicalize(Matrix* x, std::vector<Mat3>* yaw, std::vector<Vec3>* origin) {
  if (x->rows() != kMotionStateSize)
    throw InvalidArgument("recanonicalize: expected 339 x B, got " + std::to_string(x->rows()) + " rows");
  const Eigen::Index B = x->cols();
  if (yaw) yaw->resize(B);
  if (origin) origin->resize(B);
  for (Eigen::Index b = 0; b < B; ++b) {
    double in[kMotionStateSize], out[kMotionStateSize];
    for (int k = 0; k < kMotionStateSize; ++k) in[k] = (*x)(k, b);
    const CanonicalFrame c = canonical_frame(read_matrix(in + kXRoot), read3(in + kXTrans));
    state_in_frame(in, c, out);
    for (int k = 0; k < kMotionStateSize; ++k) (*x)(k, b) = static_cast<Scalar>(out[k]);
    if (yaw) (*yaw)[b] = c.yaw;
    if (origin) (*origin)[b] = c.origin;
  }
}

// ---- weight file ----

namespace {
// Weight files hold float32 (weights.h): the double flavour rounds its parameters on writing.
Eigen::MatrixXf column(const Vector& v) { return v.cast<float>(); }
}  // namespace

WeightFile MotionModel::to_weight_file(const std::vector<std::pair<std::string, std::string>>& extra) const {
  WeightFile f;
  f.kind = kModelFileKind;
  const ModelConfig& c = config_;
  f.metadata = {{"architecture", c.describe()},
                {"interaction", c.interaction ? "1" : "0"},
                {"hidden", std::to_string(c.hidden)},
                {"depth", std::to_string(c.depth)},
                {"decoder_hidden", std::to_string(c.decoder_hidden)},
                {"decoder_depth", std::to_string(c.decoder_depth)},
                {"interaction_hidden", std::to_string(c.interaction_hidden)},
                {"latent_motion", std::to_string(c.latent_motion)},
                {"latent_interaction", std::to_string(c.latent_interaction)}};
  for (const auto& kv : extra) f.metadata.push_back(kv);
  f.tensors = {{"norm.x_mean", column(norm_.x_mean)},   {"norm.x_std", column(norm_.x_std)},
               {"norm.dx_mean", column(norm_.dx_mean)}, {"norm.dx_std", column(norm_.dx_std)}};
  if (c.interaction) {
    f.tensors.push_back({"norm.g_mean", column(norm_.g_mean)});
    f.tensors.push_back({"norm.g_std", column(norm_.g_std)});
    f.tensors.push_back({"norm.dg_mean", column(norm_.dg_mean)});
    f.tensors.push_back({"norm.dg_std", column(norm_.dg_std)});
  }
  for (nn::Parameter* p : const_cast<MotionModel*>(this)->parameters()) f.tensors.push_back({p->name, p->value.cast<float>()});
  return f;
}

MotionModel MotionModel::from_weight_file(const WeightFile& file, const std::string& source) {
  if (file.kind != kModelFileKind)
    throw FileError(source, 0, "expected a " + std::string(kModelFileKind) + " file, got kind '" + file.kind + "'");
  auto integer = [&](const char* key, int lo, int hi) { return file.architecture_integer(key, lo, hi, source); };
  ModelConfig c;
  c.interaction = integer("interaction", 0, 1) == 1;
  c.hidden = integer("hidden", 1, 8192);
  c.depth = integer("depth", 0, 64);
  c.decoder_hidden = integer("decoder_hidden", 1, 8192);
  c.decoder_depth = integer("decoder_depth", 0, 64);
  c.interaction_hidden = integer("interaction_hidden", 1, 8192);
  c.latent_motion = integer("latent_motion", 1, 4096);
  c.latent_interaction = integer("latent_interaction", 1, 4096);
  auto vec = [&](const char* name, int n) -> Vector {
    if (!file.has_tensor(name)) throw FileError(source, 0, std::string("missing tensor '") + name + "'");
    const Eigen::MatrixXf& m = file.tensor(name);
    if (m.rows() != n || m.cols() != 1)
      throw FileError(source, 0, std::string("tensor '") + name + "': expected " + std::to_string(n) + " x 1, got " +
                                     std::to_string(m.rows()) + " x " + std::to_string(m.cols()));
    return m.col(0).cast<Scalar>();
  };
  Normalization n;
  n.x_mean = vec("norm.x_mean", kMotionStateSize);
  n.x_std = vec("norm.x_std", kMotionStateSize);
  n.dx_mean = vec("norm.dx_mean", kResidualSize);
  n.dx_std = vec("norm.dx_std", kResidualSize);
  if (c.interaction) {
    n.g_mean = vec("norm.g_mean", kInteractionStateSize);
    n.g_std = vec("norm.g_std", kInteractionStateSize);
    n.dg_mean = vec("norm.dg_mean", kInteractionStateSize);
    n.dg_std = vec("norm.dg_std", kInteractionStateSize);
  }
  if ((n.x_std.array() <= 0).any() || (n.dx_std.array() <= 0).any() ||
      (c.interaction && ((n.g_std.array() <= 0).any() || (n.dg_std.array() <= 0).any())))
    throw FileError(source, 0, "normalisation holds a standard deviation that is not positive");
  // The architecture keys decide how much is allocated: a file whose keys ask for more numbers
  // than its tensors hold (8192 wide and 64 deep: 17 GB) is refused before anything is built.
  std::int64_t stored = 0;
  for (const auto& [name, m] : file.tensors) stored += static_cast<std::int64_t>(m.size());
  const std::int64_t needed = config_parameter_count(c);
  if (needed > stored)
    throw FileError(source, 0, "architecture keys '" + c.describe() + "' (hidden " + std::to_string(c.hidden) +
                                   ", depth " + std::to_string(c.depth) + ", decoder_hidden " +
                                   std::to_string(c.decoder_hidden) + ", decoder_depth " +
                                   std::to_string(c.decoder_depth) + ", interaction_hidden " +
                                   std::to_string(c.interaction_hidden) + ") need " + std::to_string(needed) +
                                   " weights, but the file's tensors hold only " + std::to_string(stored) +
                                   " numbers: the keys do not match the tensors");
  MotionModel model(c, n);
  file.read_parameters(model.parameters(), source);
  return model;
}

}  // namespace grammar
