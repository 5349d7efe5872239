// Network layers' backward passes against central finite differences, with the networks in double
// (built against grammar_core_double, GRAMMAR_NN_DOUBLE): the differences are then exact to far
// below the tolerances, on any CPU and SIMD width, and a wrong gradient is off by order 1.
#include <gtest/gtest.h>

#include <functional>

#include "grammar/nn.h"
#include "test_util.h"

static_assert(std::is_same_v<grammar::nn::Scalar, double>, "gradcheck tests need the double flavour");

namespace grammar::nn {
namespace {

// Drawn in float, as the float tests draw them, then widened.
Matrix random_matrix(int rows, int cols, std::mt19937& rng, float scale = 1.0f) {
  return test::random_normal(rng, rows, cols, scale).cast<Scalar>();
}

// Step 1e-5: the losses below are O(10) with third derivatives O(10) (SiLU, LayerNorm of O(1)
// inputs), so the truncation h^2 |f'''| / 6 is about 2e-10 and the rounding 1e-16 * 10 / h is
// 1e-10. The tolerance 1e-7 is over 100x both; a wrong factor, sign or path gives 1e-2 or more.
constexpr double kStep = 1e-5;
constexpr double kTolerance = 1e-7;

// Checks d loss / d m (analytic, in `grad`) against central differences of loss() over every entry.
void expect_gradient(Matrix* m, const Matrix& grad, const std::function<double()>& loss, const std::string& what) {
  test::expect_fd_error_below(test::worst_gradient_error(m, grad, loss, kStep), kTolerance, what);
}

// A scalar loss of a layer output: sum(y .* weights), so dL/dy = weights.
double weighted_sum(const Matrix& y, const Matrix& weights) { return (y.array() * weights.array()).sum(); }

TEST(Dense, GradientsMatchFiniteDifferences) {
  std::mt19937 rng(1);
  Dense layer(5, 4, "d");
  layer.init(rng);
  layer.bias.value = random_matrix(4, 1, rng);
  Matrix x = random_matrix(5, 3, rng);
  const Matrix w = random_matrix(4, 3, rng);
  Matrix dx;
  layer.backward(x, w, &dx);
  auto loss = [&] { return weighted_sum(layer.forward(x), w); };
  expect_gradient(&layer.weight.value, layer.weight.grad, loss, "dense weight");
  expect_gradient(&layer.bias.value, layer.bias.grad, loss, "dense bias");
  expect_gradient(&x, dx, loss, "dense input");
}

TEST(LayerNorm, GradientsMatchFiniteDifferences) {
  std::mt19937 rng(2);
  LayerNorm norm(6, "n");
  norm.gain.value = random_matrix(6, 1, rng);
  norm.bias.value = random_matrix(6, 1, rng);
  Matrix x = random_matrix(6, 4, rng, 2.0f);
  const Matrix w = random_matrix(6, 4, rng);
  LayerNorm::Cache cache;
  norm.forward(x, &cache);
  Matrix dx;
  norm.backward(cache, w, &dx);
  auto loss = [&] { return weighted_sum(norm.forward(x, nullptr), w); };
  expect_gradient(&norm.gain.value, norm.gain.grad, loss, "layer norm gain");
  expect_gradient(&norm.bias.value, norm.bias.grad, loss, "layer norm bias");
  expect_gradient(&x, dx, loss, "layer norm input");
}

TEST(Silu, DerivativeMatchesFiniteDifferences) {
  Matrix x(1, 5);
  x << -6.0, -2.0, 0.0, 0.7, 3.0;
  Matrix dy = Matrix::Ones(1, 5);
  silu_backward(x, &dy);
  for (int k = 0; k < 5; ++k) {
    Matrix v = x.col(k);
    auto loss = [&] { return silu(v)(0, 0); };
    expect_gradient(&v, dy.col(k), loss, "silu at " + std::to_string(x(0, k)));
  }
}

TEST(Mlp, GradientsMatchFiniteDifferencesWithSkipInput) {
  std::mt19937 rng(4);
  Mlp mlp({7, 3, 8, 2, 5}, "m");
  mlp.init(rng, 0.5);
  Matrix x = random_matrix(7, 4, rng), s = random_matrix(3, 4, rng);
  const Matrix w = random_matrix(5, 4, rng);
  Mlp::Cache cache;
  mlp.forward(x, &s, &cache);
  Matrix dx, ds;
  mlp.backward(cache, w, &dx, &ds);
  auto loss = [&] { return weighted_sum(mlp.forward(x, &s, nullptr), w); };
  for (Parameter* p : mlp.parameters()) expect_gradient(&p->value, p->grad, loss, "mlp " + p->name);
  expect_gradient(&x, dx, loss, "mlp input");
  expect_gradient(&s, ds, loss, "mlp skip input");
}

// Two sequences of 4 frames with dilation 2: columns near both ends read repeated edge frames,
// so the backward pass's scatter-add of several taps onto one column is exercised.
TEST(TemporalConv, GradientsMatchFiniteDifferences) {
  std::mt19937 rng(6);
  TemporalConv conv(3, 4, 2, "c");
  conv.init(rng);
  conv.dense.bias.value = random_matrix(4, 1, rng);
  Matrix x = random_matrix(3, 8, rng);
  const Matrix w = random_matrix(4, 8, rng);
  TemporalConv::Cache cache;
  conv.forward(x, 4, &cache);
  Matrix dx;
  conv.backward(cache, w, 4, &dx);
  auto loss = [&] { return weighted_sum(conv.forward(x, 4, nullptr), w); };
  expect_gradient(&conv.dense.weight.value, conv.dense.weight.grad, loss, "temporal conv weight");
  expect_gradient(&conv.dense.bias.value, conv.dense.bias.grad, loss, "temporal conv bias");
  expect_gradient(&x, dx, loss, "temporal conv input");
}

// The checker itself: a gradient with one entry off by 1% of its scale must fail it.
TEST(GradientCheck, CatchesAWrongEntry) {
  std::mt19937 rng(5);
  Dense layer(5, 4, "d");
  layer.init(rng);
  Matrix x = random_matrix(5, 3, rng);
  const Matrix w = random_matrix(4, 3, rng);
  layer.backward(x, w, nullptr);
  auto loss = [&] { return weighted_sum(layer.forward(x), w); };
  Matrix wrong = layer.weight.grad;
  wrong(2, 3) += 0.01 * std::max(1.0, std::abs(wrong(2, 3)));
  Eigen::Index where = -1;
  EXPECT_GT(test::worst_gradient_error(&layer.weight.value, wrong, loss, kStep, &where), 100 * kTolerance);
  EXPECT_EQ(where, 3 * 4 + 2);  // column-major (2, 3)
  EXPECT_LT(test::worst_gradient_error(&layer.weight.value, layer.weight.grad, loss, kStep), kTolerance);
}

}  // namespace
}  // namespace grammar::nn
