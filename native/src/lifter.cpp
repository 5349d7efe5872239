#include "grammar/lifter.h"

#include <algorithm>
#include <cmath>

#include "grammar/errors.h"

namespace grammar {

using nn::Matrix;
using nn::Scalar;

// ---- input ----

nn::Matrix lifter_input(const RowMatrix& points, const RowMatrix& confidence, const Mat3& K) {
  const Eigen::Index T = points.rows();
  if (points.cols() != 2 * kNumJoints || confidence.rows() != T || confidence.cols() != kNumJoints)
    throw InvalidArgument("lifter_input: expected points T x 44 and confidence T x 22, got " +
                          std::to_string(points.rows()) + " x " + std::to_string(points.cols()) + " and " +
                          std::to_string(confidence.rows()) + " x " + std::to_string(confidence.cols()));
  if (!(K(0, 0) > 0) || !(K(1, 1) > 0) || !K.allFinite())
    throw InvalidArgument("lifter_input: the intrinsics need positive focal lengths, got fx " +
                          std::to_string(K(0, 0)) + ", fy " + std::to_string(K(1, 1)));
  Matrix input = Matrix::Zero(kLifterInputSize, T);
  for (Eigen::Index t = 0; t < T; ++t) {
    Eigen::Vector2d centre = Eigen::Vector2d::Zero();
    double total = 0;
    Eigen::Matrix<double, 2, kNumJoints> normalised;
    bool seen[kNumJoints];
    for (int j = 0; j < kNumJoints; ++j) {
      const double u = points(t, 2 * j), v = points(t, 2 * j + 1), c = confidence(t, j);
      seen[j] = std::isfinite(u) && std::isfinite(v) && std::isfinite(c) && c > 0;
      if (!seen[j]) continue;
      normalised.col(j) << (u - K(0, 2)) / K(0, 0), (v - K(1, 2)) / K(1, 1);
      centre += c * normalised.col(j);
      total += c;
    }
    if (total > 0) centre /= total;
    for (int j = 0; j < kNumJoints; ++j) {
      if (!seen[j]) {
        input(4 * j + 3, t) = 1;
        continue;
      }
      const Eigen::Vector2d offset = kLifterOffsetScale * (normalised.col(j) - centre);
      input(4 * j, t) = static_cast<Scalar>(offset.x());
      input(4 * j + 1, t) = static_cast<Scalar>(offset.y());
      input(4 * j + 2, t) = static_cast<Scalar>(std::min(1.0, confidence(t, j)));
    }
    input(4 * kNumJoints, t) = static_cast<Scalar>(centre.x());
    input(4 * kNumJoints + 1, t) = static_cast<Scalar>(centre.y());
  }
  return input;
}

// ---- config ----

std::string LifterConfig::describe() const {
  return "lifter " + std::to_string(channels) + " channels, " + std::to_string(blocks) + " blocks";
}

void LifterConfig::validate() const {
  if (channels < 1 || channels > 4096)
    throw InvalidArgument("LifterConfig.channels: expected 1 to 4096, got " + std::to_string(channels));
  if (blocks < 0 || blocks > 6)
    throw InvalidArgument("LifterConfig.blocks: expected 0 to 6, got " + std::to_string(blocks));
}

namespace {
std::int64_t lifter_parameter_count(const LifterConfig& c) {
  const std::int64_t C = c.channels;
  const std::int64_t input = 3 * kLifterInputSize * C + C;
  const std::int64_t block = 3 * C * C + C + C * C + C;
  const std::int64_t norms = (1 + 2 * std::int64_t{c.blocks}) * 2 * C;
  return input + c.blocks * block + norms + C * kLifterOutputSize + kLifterOutputSize;
}

Scalar sigmoid(Scalar z) { return Scalar(1) / (Scalar(1) + std::exp(-z)); }
}  // namespace

// ---- network ----

Lifter::Lifter(const LifterConfig& config) : config_(config) {
  config_.validate();
  const int C = config_.channels;
  input_conv_ = nn::TemporalConv(kLifterInputSize, C, 1, "lift.in");
  norms_.emplace_back(C, "lift.norm0");
  int dilation = 1;
  for (int k = 0; k < config_.blocks; ++k) {
    dilation *= 3;
    const std::string name = "lift.block" + std::to_string(k);
    convs_.emplace_back(C, C, dilation, name + ".conv");
    mixes_.emplace_back(C, C, name + ".mix");
    norms_.emplace_back(C, name + ".norm_conv");
    norms_.emplace_back(C, name + ".norm_mix");
  }
  head_ = nn::Dense(C, kLifterOutputSize, "lift.head");
}

void Lifter::init(std::uint64_t seed) {
  std::mt19937 rng(static_cast<std::mt19937::result_type>(seed));
  input_conv_.init(rng);
  for (size_t k = 0; k < convs_.size(); ++k) {
    convs_[k].init(rng);
    mixes_[k].init(rng);
  }
  head_.init(rng, Scalar(0.1f));
}

int Lifter::receptive_field() const {
  int reach = 1, dilation = 1;  // the input convolution reaches 1 frame each way
  for (int k = 0; k < config_.blocks; ++k) reach += (dilation *= 3);
  return 1 + 2 * reach;
}

nn::ParameterList Lifter::parameters() {
  nn::ParameterList p = input_conv_.parameters();
  for (size_t k = 0; k < convs_.size(); ++k) {
    for (nn::Parameter* q : convs_[k].parameters()) p.push_back(q);
    for (nn::Parameter* q : mixes_[k].parameters()) p.push_back(q);
  }
  for (nn::LayerNorm& n : norms_)
    for (nn::Parameter* q : n.parameters()) p.push_back(q);
  for (nn::Parameter* q : head_.parameters()) p.push_back(q);
  return p;
}

Matrix Lifter::forward(const Matrix& input, int frames, Cache* cache) const {
  if (input.rows() != kLifterInputSize || frames <= 0 || input.cols() % frames != 0)
    throw InvalidArgument("Lifter::forward: expected " + std::to_string(kLifterInputSize) +
                          " rows and whole sequences of " + std::to_string(frames) + " frames, got " +
                          std::to_string(input.rows()) + " x " + std::to_string(input.cols()));
  const int B = config_.blocks;
  if (cache) {
    cache->convs.assign(1 + B, {});
    cache->norms.assign(1 + 2 * B, {});
    cache->normalised.assign(1 + 2 * B, {});
    cache->mixed_input.assign(B, {});
  }
  // Layer i's normalisation then SiLU, its input kept for the backward pass.
  auto activate = [&](const Matrix& z, int i) {
    Matrix n = norms_[i].forward(z, cache ? &cache->norms[i] : nullptr);
    Matrix a = nn::silu(n);
    if (cache) cache->normalised[i] = std::move(n);
    return a;
  };
  Matrix h = activate(input_conv_.forward(input, frames, cache ? &cache->convs[0] : nullptr), 0);
  for (int k = 0; k < B; ++k) {
    Matrix a = activate(convs_[k].forward(h, frames, cache ? &cache->convs[1 + k] : nullptr), 1 + 2 * k);
    h += activate(mixes_[k].forward(a), 2 + 2 * k);
    if (cache) cache->mixed_input[k] = std::move(a);
  }
  Matrix y = head_.forward(h);
  if (cache) cache->features = std::move(h);
  return y;
}

void Lifter::backward(const Cache& cache, const Matrix& dy, int frames) {
  Matrix dh, dz, da, dc;
  head_.backward(cache.features, dy, &dh);
  // d(SiLU(norm(z))) back to dz, through layer i.
  auto deactivate = [&](Matrix d, int i) {
    nn::silu_backward(cache.normalised[i], &d);
    Matrix out;
    norms_[i].backward(cache.norms[i], d, &out);
    return out;
  };
  for (int k = config_.blocks - 1; k >= 0; --k) {
    dz = deactivate(dh, 2 + 2 * k);  // h_out = h_in + silu(norm(mix(a)))
    mixes_[k].backward(cache.mixed_input[k], dz, &da);
    dc = deactivate(std::move(da), 1 + 2 * k);
    Matrix dh_in;
    convs_[k].backward(cache.convs[1 + k], dc, frames, &dh_in);
    dh += dh_in;
  }
  input_conv_.backward(cache.convs[0], deactivate(std::move(dh), 0), frames, nullptr);
}

LiftedTrack Lifter::lift(const Matrix& input) const {
  const Eigen::Index T = input.cols();
  if (T == 0) throw InvalidArgument("Lifter::lift: the track has no frames");
  const Matrix y = forward(input, static_cast<int>(T), nullptr);
  LiftedTrack out;
  out.joints = RowMatrix::Zero(T, 3 * kNumJoints);
  out.depth.resize(T);
  out.up.resize(T, 3);
  out.contacts.resize(T, kNumContactJoints);
  for (Eigen::Index t = 0; t < T; ++t) {
    for (int r = 0; r < 3 * kNumBodyJoints; ++r) out.joints(t, 3 + r) = y(kLifterJointsRow + r, t);
    out.depth[t] = std::exp(static_cast<double>(y(kLifterDepthRow, t)));
    Eigen::Vector3d up = y.block(kLifterUpRow, t, 3, 1).cast<double>();
    out.up.row(t) = (up.norm() > 0 ? up.normalized() : Eigen::Vector3d(0, -1, 0)).transpose();
    for (int c = 0; c < kNumContactJoints; ++c) out.contacts(t, c) = sigmoid(y(kLifterContactRow + c, t));
  }
  return out;
}

// ---- loss ----

LifterLoss lifter_loss(const Matrix& output, const Matrix& target, const LifterLossWeights& w, Matrix* dy) {
  if (output.rows() != kLifterOutputSize || target.rows() != kLifterOutputSize || output.cols() != target.cols() ||
      output.cols() == 0)
    throw InvalidArgument("lifter_loss: expected outputs and targets of " + std::to_string(kLifterOutputSize) +
                          " x N, N > 0, got " + std::to_string(output.rows()) + " x " +
                          std::to_string(output.cols()) + " and " + std::to_string(target.rows()) + " x " +
                          std::to_string(target.cols()));
  const Eigen::Index N = output.cols();
  const Matrix diff = output - target;
  LifterLoss loss;
  if (dy) *dy = Matrix::Zero(kLifterOutputSize, N);
  for (Eigen::Index c = 0; c < N; ++c) {
    const auto joints = diff.col(c).segment(kLifterJointsRow, 3 * kNumBodyJoints);
    const auto up = diff.col(c).segment(kLifterUpRow, 3);
    const double depth = diff(kLifterDepthRow, c);
    loss.joints += w.joints * joints.squaredNorm();
    loss.depth += w.depth * depth * depth;
    loss.up += w.up * up.squaredNorm();
    for (int j = 0; j < kNumBodyJoints; ++j) loss.joint_error += joints.segment(3 * j, 3).norm() / kNumBodyJoints;
    for (int k = 0; k < kNumContactJoints; ++k) {
      const Scalar z = output(kLifterContactRow + k, c), y = target(kLifterContactRow + k, c);
      // Binary cross-entropy of logit z, softplus(z) - y z, written to stay finite for any z.
      loss.contacts += w.contacts * (std::max(z, Scalar(0)) + std::log1p(std::exp(-std::abs(z))) - y * z);
      if (dy) (*dy)(kLifterContactRow + k, c) = static_cast<Scalar>(w.contacts * (sigmoid(z) - y) / N);
    }
    if (dy) {
      dy->col(c).segment(kLifterJointsRow, 3 * kNumBodyJoints) = Scalar(2 * w.joints / N) * joints;
      (*dy)(kLifterDepthRow, c) = static_cast<Scalar>(2 * w.depth * depth / N);
      dy->col(c).segment(kLifterUpRow, 3) = Scalar(2 * w.up / N) * up;
    }
  }
  for (double* v : {&loss.joints, &loss.depth, &loss.up, &loss.contacts, &loss.joint_error}) *v /= N;
  loss.total = loss.joints + loss.depth + loss.up + loss.contacts;
  return loss;
}

// ---- weight file ----

WeightFile Lifter::to_weight_file(const std::vector<std::pair<std::string, std::string>>& metadata) const {
  WeightFile f;
  f.kind = kLifterFileKind;
  f.metadata = {{"architecture", config_.describe()},
                {"channels", std::to_string(config_.channels)},
                {"blocks", std::to_string(config_.blocks)},
                {"input", "v1: 22 joints x (offset from the centre x 5, normalised camera coordinates; confidence; "
                          "missing), then the centre"},
                {"output", "v1: 21 root-relative joints (m, camera), log root depth, up (camera), 9 contact logits"}};
  for (const auto& kv : metadata) f.metadata.push_back(kv);
  for (nn::Parameter* p : const_cast<Lifter*>(this)->parameters()) f.tensors.push_back({p->name, p->value.cast<float>()});
  return f;
}

Lifter Lifter::from_weight_file(const WeightFile& file, const std::string& source) {
  if (file.kind != kLifterFileKind)
    throw FileError(source, 0, "expected a " + std::string(kLifterFileKind) + " file, got kind '" + file.kind + "'");
  LifterConfig c;
  c.channels = file.architecture_integer("channels", 1, 4096, source);
  c.blocks = file.architecture_integer("blocks", 0, 6, source);
  // Refused before anything is allocated: keys that ask for more numbers than the tensors hold.
  std::int64_t stored = 0;
  for (const auto& [name, m] : file.tensors) stored += static_cast<std::int64_t>(m.size());
  const std::int64_t needed = lifter_parameter_count(c);
  if (needed > stored)
    throw FileError(source, 0, "architecture keys '" + c.describe() + "' need " + std::to_string(needed) +
                                   " weights, but the file's tensors hold only " + std::to_string(stored) +
                                   " numbers: the keys do not match the tensors");
  Lifter lifter(c);
  file.read_parameters(lifter.parameters(), source);
  return lifter;
}

// ---- training ----

LifterTrainer::LifterTrainer(Lifter lifter, LifterTrainOptions options)
    : lifter_(std::move(lifter)), options_(options) {
  params_ = lifter_.parameters();
  nn::AdamOptions adam;
  adam.learning_rate = options_.learning_rate;
  adam_ = std::make_unique<nn::Adam>(params_, adam);
}

LifterLoss LifterTrainer::step(const Matrix& input, const Matrix& target, int frames) {
  nn::zero_grad(params_);
  Lifter::Cache cache;
  const Matrix y = lifter_.forward(input, frames, &cache);
  Matrix dy;
  const LifterLoss loss = lifter_loss(y, target, options_.weights, &dy);
  lifter_.backward(cache, dy, frames);
  nn::clip_grad_norm(params_, options_.clip_norm);
  adam_->step();
  return loss;
}

LifterLoss LifterTrainer::evaluate(const Matrix& input, const Matrix& target, int frames) const {
  if (frames <= 0 || input.cols() % frames != 0 || target.cols() != input.cols())
    throw InvalidArgument("LifterTrainer::evaluate: expected whole sequences of " + std::to_string(frames) +
                          " frames, got " + std::to_string(input.cols()) + " inputs and " +
                          std::to_string(target.cols()) + " targets");
  const Eigen::Index chunk = static_cast<Eigen::Index>(frames) * std::max(1, 8192 / frames);
  LifterLoss sum;
  for (Eigen::Index c = 0; c < input.cols(); c += chunk) {
    const Eigen::Index n = std::min(chunk, input.cols() - c);
    const LifterLoss l = lifter_loss(lifter_.forward(input.middleCols(c, n), frames, nullptr),
                                     target.middleCols(c, n), options_.weights, nullptr);
    const double share = static_cast<double>(n) / static_cast<double>(input.cols());
    sum.total += share * l.total;
    sum.joints += share * l.joints;
    sum.depth += share * l.depth;
    sum.up += share * l.up;
    sum.contacts += share * l.contacts;
    sum.joint_error += share * l.joint_error;
  }
  return sum;
}

void LifterTrainer::save_checkpoint(const std::string& path,
                                    const std::vector<std::pair<std::string, std::string>>& metadata) {
  auto meta = metadata;
  meta.push_back({"checkpoint_adam_steps", std::to_string(adam_->steps())});
  WeightFile f = lifter_.to_weight_file(meta);
  f.kind = kLifterCheckpointKind;
  for (size_t k = 0; k < params_.size(); ++k) {
    f.tensors.push_back({"adam.m." + params_[k]->name, adam_->first_moments()[k].cast<float>()});
    f.tensors.push_back({"adam.v." + params_[k]->name, adam_->second_moments()[k].cast<float>()});
  }
  write_weight_file(path, f);
}

std::vector<std::pair<std::string, std::string>> LifterTrainer::resume(const std::string& path) {
  WeightFile f = read_weight_file(path);
  if (f.kind != kLifterCheckpointKind || !f.has_meta("checkpoint_adam_steps"))
    throw FileError(path, 0, "not a lifter training checkpoint (kind '" + f.kind + "')");
  f.kind = kLifterFileKind;
  Lifter loaded = Lifter::from_weight_file(f, path);
  if (loaded.config().describe() != lifter_.config().describe())
    throw FileError(path, 0, "checkpoint is of '" + loaded.config().describe() + "', this run trains '" +
                                 lifter_.config().describe() + "'");
  nn::ParameterList src = loaded.parameters();
  for (size_t k = 0; k < params_.size(); ++k) {
    for (const char* moment : {"adam.m.", "adam.v."}) {
      const std::string name = moment + params_[k]->name;
      if (!f.has_tensor(name)) throw FileError(path, 0, "missing tensor '" + name + "'");
      const Eigen::MatrixXf& m = f.tensor(name);
      if (m.rows() != params_[k]->value.rows() || m.cols() != params_[k]->value.cols())
        throw FileError(path, 0, "tensor '" + name + "': expected the shape of " + params_[k]->name);
    }
    params_[k]->value = src[k]->value;
    adam_->first_moments()[k] = f.tensor("adam.m." + params_[k]->name).cast<Scalar>();
    adam_->second_moments()[k] = f.tensor("adam.v." + params_[k]->name).cast<Scalar>();
  }
  adam_->set_steps(std::stoll(f.meta("checkpoint_adam_steps")));
  return f.metadata;
}

}  // namespace grammar
