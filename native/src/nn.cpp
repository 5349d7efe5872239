#include "grammar/nn.h"

#include <algorithm>
#include <cmath>

#include "grammar/errors.h"
#include "nn_small_product.h"

namespace grammar::nn {

void zero_grad(const ParameterList& params) {
  for (Parameter* p : params) p->grad.setZero();
}

Scalar clip_grad_norm(const ParameterList& params, Scalar max_norm) {
  double sum = 0.0;
  for (const Parameter* p : params) sum += static_cast<double>(p->grad.squaredNorm());
  const Scalar norm = static_cast<Scalar>(std::sqrt(sum));
  if (max_norm > 0 && norm > max_norm) {
    const Scalar scale = max_norm / norm;
    for (Parameter* p : params) p->grad *= scale;
  }
  return norm;
}

int64_t count_parameters(const ParameterList& params) {
  int64_t n = 0;
  for (const Parameter* p : params) n += p->value.size();
  return n;
}

// ---- Dense ----

Dense::Dense(int inputs, int outputs, const std::string& name) {
  if (inputs <= 0 || outputs <= 0)
    throw InvalidArgument("dense layer " + name + ": expected positive sizes, got " + std::to_string(inputs) +
                          " -> " + std::to_string(outputs));
  weight.name = name + ".weight";
  bias.name = name + ".bias";
  weight.resize(outputs, inputs);
  bias.resize(outputs, 1);
}

void Dense::init(std::mt19937& rng, Scalar gain) {
  // Drawn in float in both flavours, so that a seed gives the same weights.
  const float sd = static_cast<float>(gain) * std::sqrt(2.0f / static_cast<float>(inputs()));
  std::normal_distribution<float> normal(0.0f, sd);
  for (Eigen::Index k = 0; k < weight.value.size(); ++k) weight.value.data()[k] = static_cast<Scalar>(normal(rng));
  bias.value.setZero();
}

Matrix Dense::forward(const Matrix& x) const {
  GRAMMAR_ASSERT(x.rows() == inputs());
  Matrix y(outputs(), x.cols());
  if (small_product::applies(x.cols())) small_product::times(weight.value, x, &y);
  else y.noalias() = weight.value * x;
  y.colwise() += bias.value.col(0);
  return y;
}

void Dense::accumulate_gradients(const Matrix& x, const Matrix& dy) {
  GRAMMAR_ASSERT(dy.rows() == outputs() && dy.cols() == x.cols());
  weight.grad.noalias() += dy * x.transpose();
  bias.grad.col(0) += dy.rowwise().sum();
}

void Dense::input_gradient(const Matrix& dy, Matrix* dx) const {
  GRAMMAR_ASSERT(dy.rows() == outputs());
  dx->resize(inputs(), dy.cols());
  if (small_product::applies(dy.cols())) small_product::transposed_times(weight.value, dy, dx);
  else dx->noalias() = weight.value.transpose() * dy;
}

void Dense::backward(const Matrix& x, const Matrix& dy, Matrix* dx) {
  accumulate_gradients(x, dy);
  if (dx) input_gradient(dy, dx);
}

// ---- TemporalConv ----

TemporalConv::TemporalConv(int inputs, int outputs, int dilation, const std::string& name)
    : dense(3 * inputs, outputs, name), dilation_(dilation) {
  if (dilation <= 0)
    throw InvalidArgument("temporal convolution " + name + ": expected a positive dilation, got " +
                          std::to_string(dilation));
}

Eigen::Index TemporalConv::tap(Eigen::Index c, int k, int frames, int dilation) {
  const Eigen::Index start = c / frames * frames, t = c - start;
  const Eigen::Index s = std::clamp<Eigen::Index>(t + (k - 1) * dilation, 0, frames - 1);
  return start + s;
}

Matrix TemporalConv::forward(const Matrix& x, int frames, Cache* cache) const {
  const Eigen::Index n = x.rows(), columns = x.cols();
  GRAMMAR_ASSERT(3 * n == dense.inputs() && frames > 0 && columns % frames == 0);
  Matrix gathered(3 * n, columns);
#pragma omp parallel for schedule(static) if (columns >= 1024)
  for (Eigen::Index c = 0; c < columns; ++c)
    for (int k = 0; k < 3; ++k) gathered.block(k * n, c, n, 1) = x.col(tap(c, k, frames, dilation_));
  Matrix y = dense.forward(gathered);
  if (cache) cache->gathered = std::move(gathered);
  return y;
}

void TemporalConv::backward(const Cache& cache, const Matrix& dy, int frames, Matrix* dx) {
  dense.accumulate_gradients(cache.gathered, dy);
  if (!dx) return;
  Matrix dgathered;
  dense.input_gradient(dy, &dgathered);
  const Eigen::Index n = dgathered.rows() / 3, columns = dgathered.cols();
  dx->setZero(n, columns);
  // Serial: taps of different columns land on the same column at a clip's ends.
  for (Eigen::Index c = 0; c < columns; ++c)
    for (int k = 0; k < 3; ++k) dx->col(tap(c, k, frames, dilation_)) += dgathered.block(k * n, c, n, 1);
}

// ---- LayerNorm ----

LayerNorm::LayerNorm(int features, const std::string& name) {
  gain.name = name + ".gain";
  bias.name = name + ".bias";
  gain.resize(features, 1);
  bias.resize(features, 1);
  gain.value.setOnes();
}

Matrix LayerNorm::forward(const Matrix& x, Cache* cache) const {
  const Eigen::Index n = x.rows(), B = x.cols();
  Matrix xhat(n, B);
  Vector inv(B);
#pragma omp parallel for schedule(static) if (B >= 256)
  for (Eigen::Index b = 0; b < B; ++b) {
    const Scalar mean = x.col(b).mean();
    const Scalar var = (x.col(b).array() - mean).square().mean();
    inv[b] = Scalar(1) / std::sqrt(var + kEpsilon);
    xhat.col(b) = (x.col(b).array() - mean) * inv[b];
  }
  Matrix y = (xhat.array().colwise() * gain.value.col(0).array()).colwise() + bias.value.col(0).array();
  if (cache) {
    cache->normalised = std::move(xhat);
    cache->inverse_std = std::move(inv);
  }
  return y;
}

void LayerNorm::accumulate_gradients(const Cache& cache, const Matrix& dy) {
  gain.grad.col(0) += (dy.array() * cache.normalised.array()).rowwise().sum().matrix();
  bias.grad.col(0) += dy.rowwise().sum();
}

void LayerNorm::input_gradient(const Cache& cache, const Matrix& dy, Matrix* dx) const {
  const Matrix& xhat = cache.normalised;
  const Eigen::Index n = dy.rows(), B = dy.cols();
  dx->resize(n, B);
#pragma omp parallel for schedule(static) if (B >= 256)
  for (Eigen::Index b = 0; b < B; ++b) {
    const ArrayVector g = dy.col(b).array() * gain.value.col(0).array();
    const Scalar mean_g = g.mean();
    const Scalar mean_gx = (g * xhat.col(b).array()).mean();
    dx->col(b) = ((g - mean_g - xhat.col(b).array() * mean_gx) * cache.inverse_std[b]).matrix();
  }
}

void LayerNorm::backward(const Cache& cache, const Matrix& dy, Matrix* dx) {
  accumulate_gradients(cache, dy);
  if (dx) input_gradient(cache, dy, dx);
}

// ---- SiLU ----

Matrix silu(const Matrix& x) { return (x.array() / (Scalar(1) + (-x.array()).exp())).matrix(); }

void silu_backward(const Matrix& x, Matrix* dy) {
  const Array s = Scalar(1) / (Scalar(1) + (-x.array()).exp());
  dy->array() *= s * (Scalar(1) + x.array() * (Scalar(1) - s));
}

// ---- Mlp ----

Mlp::Mlp(const MlpConfig& config, const std::string& name) : config_(config) {
  if (config.input <= 0 || config.output <= 0 || config.hidden <= 0 || config.depth < 0 || config.skip < 0)
    throw InvalidArgument("mlp " + name + ": expected positive input, output and hidden sizes and depth >= 0, got input " +
                          std::to_string(config.input) + ", hidden " + std::to_string(config.hidden) + ", depth " +
                          std::to_string(config.depth) + ", output " + std::to_string(config.output));
  int width = config.input;
  for (int i = 0; i < config.depth; ++i) {
    dense_.emplace_back(width + config.skip, config.hidden, name + ".layer" + std::to_string(i));
    norm_.emplace_back(config.hidden, name + ".norm" + std::to_string(i));
    width = config.hidden;
  }
  dense_.emplace_back(width + config.skip, config.output, name + ".out");
}

std::int64_t Mlp::parameter_count(const MlpConfig& c) {
  std::int64_t count = 0;
  std::int64_t width = c.input;
  for (int i = 0; i < c.depth; ++i) {
    count += (width + c.skip) * c.hidden + c.hidden + 2 * static_cast<std::int64_t>(c.hidden);  // dense, norm
    width = c.hidden;
  }
  return count + (width + c.skip) * c.output + c.output;
}

void Mlp::init(std::mt19937& rng, Scalar output_gain) {
  for (size_t i = 0; i + 1 < dense_.size(); ++i) dense_[i].init(rng);
  dense_.back().init(rng, output_gain);
}

ParameterList Mlp::parameters() {
  ParameterList list;
  for (size_t i = 0; i < dense_.size(); ++i) {
    for (Parameter* p : dense_[i].parameters()) list.push_back(p);
    if (i < norm_.size())
      for (Parameter* p : norm_[i].parameters()) list.push_back(p);
  }
  return list;
}

namespace {
Matrix stack(const Matrix& h, const Matrix* skip) {
  if (!skip || skip->rows() == 0) return h;
  Matrix out(h.rows() + skip->rows(), h.cols());
  out.topRows(h.rows()) = h;
  out.bottomRows(skip->rows()) = *skip;
  return out;
}
}  // namespace

Matrix Mlp::forward(const Matrix& x, const Matrix* skip, Cache* cache) const {
  if (x.rows() != config_.input)
    throw InvalidArgument("mlp input: expected " + std::to_string(config_.input) + " rows, got " +
                          std::to_string(x.rows()));
  if (config_.skip > 0 && (!skip || skip->rows() != config_.skip || skip->cols() != x.cols()))
    throw InvalidArgument("mlp skip input: expected " + std::to_string(config_.skip) + " x " +
                          std::to_string(x.cols()));
  if (cache) {
    cache->inputs.clear();
    cache->norms.assign(norm_.size(), {});
    cache->normalised.clear();
  }
  Matrix h = x;
  for (size_t i = 0; i < norm_.size(); ++i) {
    Matrix in = stack(h, config_.skip ? skip : nullptr);
    Matrix a = dense_[i].forward(in);
    Matrix n = norm_[i].forward(a, cache ? &cache->norms[i] : nullptr);
    h = silu(n);
    if (cache) {
      cache->inputs.push_back(std::move(in));
      cache->normalised.push_back(std::move(n));
    }
  }
  Matrix in = stack(h, config_.skip ? skip : nullptr);
  Matrix y = dense_.back().forward(in);
  if (cache) cache->inputs.push_back(std::move(in));
  return y;
}

void Mlp::backward(const Cache& cache, const Matrix& dy, Matrix* dx, Matrix* dskip) {
  propagate(cache, dy, dx, dskip, this);
}

void Mlp::input_gradient(const Cache& cache, const Matrix& dy, Matrix* dx, Matrix* dskip) const {
  propagate(cache, dy, dx, dskip, nullptr);
}

void Mlp::propagate(const Cache& cache, const Matrix& dy, Matrix* dx, Matrix* dskip, Mlp* gradients) const {
  GRAMMAR_ASSERT(cache.inputs.size() == dense_.size());
  const int depth = static_cast<int>(norm_.size());
  const Eigen::Index B = dy.cols();
  if (dskip) *dskip = Matrix::Zero(config_.skip, B);
  auto dense = [&](int i, const Matrix& d, Matrix* din) {
    if (gradients) gradients->dense_[i].accumulate_gradients(cache.inputs[i], d);
    if (din) dense_[i].input_gradient(d, din);
  };
  Matrix din;
  dense(depth, dy, &din);
  for (int i = depth - 1; i >= -1; --i) {
    const Eigen::Index width = din.rows() - config_.skip;
    if (dskip && config_.skip) *dskip += din.bottomRows(config_.skip);
    if (i < 0) {
      if (dx) *dx = din.topRows(width);
      break;
    }
    Matrix dh = din.topRows(width);
    silu_backward(cache.normalised[i], &dh);
    Matrix da;
    if (gradients) gradients->norm_[i].accumulate_gradients(cache.norms[i], dh);
    norm_[i].input_gradient(cache.norms[i], dh, &da);
    const bool need_input = i > 0 || dx || (dskip && config_.skip);
    dense(i, da, need_input ? &din : nullptr);
    if (!need_input) break;
  }
}

// ---- Adam ----

Adam::Adam(ParameterList params, AdamOptions options) : params_(std::move(params)), options_(options) {
  for (const Parameter* p : params_) {
    m_.push_back(Matrix::Zero(p->value.rows(), p->value.cols()));
    v_.push_back(Matrix::Zero(p->value.rows(), p->value.cols()));
  }
}

void Adam::step() {
  ++t_;
  const Scalar b1 = options_.beta1, b2 = options_.beta2;
  const Scalar correction1 = Scalar(1) - std::pow(b1, static_cast<Scalar>(t_));
  const Scalar step = options_.learning_rate / correction1;
  for (size_t k = 0; k < params_.size(); ++k) {
    Parameter& p = *params_[k];
    m_[k] = b1 * m_[k] + (Scalar(1) - b1) * p.grad;
    if (options_.adamax) {
      v_[k] = (b2 * v_[k].array()).max(p.grad.array().abs());
      p.value.array() -= step * m_[k].array() / (v_[k].array() + options_.epsilon);
    } else {
      v_[k] = b2 * v_[k] + (Scalar(1) - b2) * p.grad.cwiseAbs2();
      const Scalar correction2 = Scalar(1) - std::pow(b2, static_cast<Scalar>(t_));
      p.value.array() -= step * m_[k].array() / ((v_[k].array() / correction2).sqrt() + options_.epsilon);
    }
  }
}

}  // namespace grammar::nn
