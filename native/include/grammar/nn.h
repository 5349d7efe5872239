// Neural-network building blocks with no framework: parameters with their gradients, dense and
// layer-normalisation layers, the SiLU activation, multilayer perceptrons with a skip input re-fed to every layer,
// Adam/Adamax and gradient clipping. A batch is a matrix with one sample per column, so every
// layer is one Eigen matrix product (both cores through Eigen's OpenMP GEMM). Backward passes
// accumulate into Parameter::grad; callers zero the gradients between steps.
//
//   nn::MlpConfig config;                               // 2 hidden layers of 256
//   config.input = 339;
//   config.output = 96;
//   nn::Mlp mlp(config, "prior");
//   std::mt19937 rng(7);
//   mlp.init(rng);
//   nn::Mlp::Cache cache;
//   nn::Matrix y = mlp.forward(x, nullptr, &cache);      // x: 339 x B
//   mlp.backward(cache, dy, &dx, nullptr);               // grads land in mlp.parameters()
//
// Scalar is float: the shipped library, its trainer and its fitter run the networks in single
// precision. A second build of the library (grammar_core_double, for the finite-difference tests
// only) defines GRAMMAR_NN_DOUBLE and runs them in double, where central differences are exact
// to about 1e-9 instead of being swamped by float rounding. Weight files stay float32.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Core>

#ifdef GRAMMAR_SCALAR_FREE
#error "this source is compiled once for both scalar flavours: it must not include nn.h (see native/CMakeLists.txt)"
#endif

namespace grammar::nn {

#ifdef GRAMMAR_NN_DOUBLE
using Scalar = double;
#else
using Scalar = float;
#endif
using Matrix = Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>;  // column-major: samples are columns
using Vector = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;
using Array = Eigen::Array<Scalar, Eigen::Dynamic, Eigen::Dynamic>;
using ArrayVector = Eigen::Array<Scalar, Eigen::Dynamic, 1>;

struct Parameter {
  std::string name;
  Matrix value;
  Matrix grad;  // same shape as value
  void resize(int rows, int cols) {
    value = Matrix::Zero(rows, cols);
    grad = Matrix::Zero(rows, cols);
  }
};
using ParameterList = std::vector<Parameter*>;

void zero_grad(const ParameterList& params);
// Scales all gradients so that their joint L2 norm is at most max_norm; returns the norm before.
Scalar clip_grad_norm(const ParameterList& params, Scalar max_norm);
int64_t count_parameters(const ParameterList& params);

// y = W x + b.
class Dense {
 public:
  Dense() = default;
  Dense(int inputs, int outputs, const std::string& name);
  // He (Kaiming) normal weights scaled by `gain`, zero bias.
  void init(std::mt19937& rng, Scalar gain = 1);
  Matrix forward(const Matrix& x) const;
  // Accumulates dW, db; writes dL/dx when dx is not null.
  void backward(const Matrix& x, const Matrix& dy, Matrix* dx);
  // dL/dx alone (the fitter's pass); the parameters' gradients are not touched.
  void input_gradient(const Matrix& dy, Matrix* dx) const;
  void accumulate_gradients(const Matrix& x, const Matrix& dy);
  int inputs() const { return static_cast<int>(weight.value.cols()); }
  int outputs() const { return static_cast<int>(weight.value.rows()); }
  ParameterList parameters() { return {&weight, &bias}; }

  Parameter weight, bias;
};

// A convolution over time of kernel 3 and dilation d: a Dense layer over each column's
// concatenated inputs [x(t - d); x(t); x(t + d)]. A batch holds sequences of `frames` columns each,
// one after another; beyond a sequence's ends its first and last columns repeat (edge padding), so
// a clip's ends see no made-up zeros.
class TemporalConv {
 public:
  TemporalConv() = default;
  TemporalConv(int inputs, int outputs, int dilation, const std::string& name);
  void init(std::mt19937& rng, Scalar gain = 1) { dense.init(rng, gain); }
  struct Cache {
    Matrix gathered;  // 3 inputs x columns: the Dense layer's input
  };
  // x: inputs x (frames * sequences). cache may be null for inference.
  Matrix forward(const Matrix& x, int frames, Cache* cache) const;
  // Accumulates the parameters' gradients; writes dL/dx when dx is not null.
  void backward(const Cache& cache, const Matrix& dy, int frames, Matrix* dx);
  int dilation() const { return dilation_; }
  ParameterList parameters() { return dense.parameters(); }

  Dense dense;

 private:
  // The column that tap k (0, 1, 2: t - d, t, t + d) of column c reads.
  static Eigen::Index tap(Eigen::Index c, int k, int frames, int dilation);
  int dilation_ = 1;
};

// Per-sample normalisation over the features (GroupNorm with one group), then gain and bias.
class LayerNorm {
 public:
  LayerNorm() = default;
  LayerNorm(int features, const std::string& name);
  struct Cache {
    Matrix normalised;    // (x - mean) / std
    Vector inverse_std;   // one per sample
  };
  Matrix forward(const Matrix& x, Cache* cache) const;
  // Accumulates the gain's and bias's gradients; writes dL/dx when dx is not null.
  void backward(const Cache& cache, const Matrix& dy, Matrix* dx);
  void input_gradient(const Cache& cache, const Matrix& dy, Matrix* dx) const;
  void accumulate_gradients(const Cache& cache, const Matrix& dy);
  ParameterList parameters() { return {&gain, &bias}; }

  Parameter gain, bias;
  static constexpr Scalar kEpsilon = Scalar(1e-5f);
};

// SiLU (swish), x * sigmoid(x): smooth, so that finite-difference checks and the test-time
// optimiser's L-BFGS see no kinks.
Matrix silu(const Matrix& x);
// In place: dy = dy * silu'(x), x the activation's input.
void silu_backward(const Matrix& x, Matrix* dy);

struct MlpConfig {
  int input = 0;   // width of the main input
  int skip = 0;    // width of an input concatenated to every layer's input (0: none)
  int hidden = 256;
  int depth = 2;   // hidden layers, each Dense -> LayerNorm -> SiLU
  int output = 0;
};

// h_0 = x; h_{i+1} = silu(norm(W_i [h_i; s] + b_i)); y = W_out [h_depth; s] + b_out.
class Mlp {
 public:
  Mlp() = default;
  Mlp(const MlpConfig& config, const std::string& name);
  // How many numbers (weights, biases, norm gains) an Mlp of this configuration holds.
  static std::int64_t parameter_count(const MlpConfig& config);
  // He initialisation; the output layer's weights are scaled by output_gain.
  void init(std::mt19937& rng, Scalar output_gain = 1);

  struct Cache {
    std::vector<Matrix> inputs;   // [h_i; s] for each dense layer, depth + 1 of them
    std::vector<LayerNorm::Cache> norms;
    std::vector<Matrix> normalised;   // norm(W_i [h_i; s] + b_i), the activations' inputs
  };
  // skip may be null when config.skip == 0. cache may be null for inference.
  Matrix forward(const Matrix& x, const Matrix* skip, Cache* cache) const;
  // Accumulates parameter gradients; writes dL/dx and dL/ds where not null.
  void backward(const Cache& cache, const Matrix& dy, Matrix* dx, Matrix* dskip);
  // dL/dx and dL/ds alone (the fitter's pass); the parameters' gradients are not touched.
  void input_gradient(const Cache& cache, const Matrix& dy, Matrix* dx, Matrix* dskip) const;

  const MlpConfig& config() const { return config_; }
  ParameterList parameters();

 private:
  // The backward pass of both: parameter gradients accumulate into *gradients unless it is null.
  void propagate(const Cache& cache, const Matrix& dy, Matrix* dx, Matrix* dskip, Mlp* gradients) const;

  MlpConfig config_;
  std::vector<Dense> dense_;   // depth + 1
  std::vector<LayerNorm> norm_;  // depth
};

struct AdamOptions {
  Scalar learning_rate = Scalar(1e-3f);
  Scalar beta1 = Scalar(0.9f);
  Scalar beta2 = Scalar(0.999f);
  Scalar epsilon = Scalar(1e-8f);
  bool adamax = false;  // Kingma & Ba's infinity-norm variant (HuMoR trains with it)
};

// Adam / Adamax over a fixed list of parameters; its moments can be saved and restored.
class Adam {
 public:
  Adam(ParameterList params, AdamOptions options);
  void step();  // one update from the current gradients
  void set_learning_rate(Scalar lr) { options_.learning_rate = lr; }
  const AdamOptions& options() const { return options_; }
  int64_t steps() const { return t_; }
  // State for checkpoints: first and second moments per parameter, and the step count.
  std::vector<Matrix>& first_moments() { return m_; }
  std::vector<Matrix>& second_moments() { return v_; }
  void set_steps(int64_t t) { t_ = t; }

 private:
  ParameterList params_;
  AdamOptions options_;
  std::vector<Matrix> m_, v_;
  int64_t t_ = 0;
};

}  // namespace grammar::nn
