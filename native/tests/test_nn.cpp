// Network layers and optimisers: every backward pass against central finite differences, the
// optimisers on problems with known minima, and a tiny batch the MLP must overfit.
#include <gtest/gtest.h>

#include <functional>

#include "grammar/nn.h"
#include "test_util.h"

namespace grammar::nn {
namespace {

Matrix random_matrix(int rows, int cols, std::mt19937& rng, float scale = 1.0f) {
  return test::random_normal(rng, rows, cols, scale);
}

// Checks d loss / d m (analytic, in `grad`) against central differences of loss() over every
// entry of m, in double precision arithmetic on float storage.
void expect_gradient(Matrix* m, const Matrix& grad, const std::function<double()>& loss, const char* what,
                     float h = 1e-2f, double tol = 2e-3) {
  EXPECT_LT(test::worst_gradient_error(m, grad, loss, h), tol) << what;
}

// A scalar loss of a layer output: sum(y .* weights), so dL/dy = weights.
double weighted_sum(const Matrix& y, const Matrix& weights) { return (y.cast<double>().array() * weights.cast<double>().array()).sum(); }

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
  expect_gradient(&layer.weight.value, layer.weight.grad, loss, "weight");
  expect_gradient(&layer.bias.value, layer.bias.grad, loss, "bias");
  expect_gradient(&x, dx, loss, "input");
}

TEST(Dense, RejectsEmptySizes) { EXPECT_THROW(Dense(0, 3, "d"), std::invalid_argument); }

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
  expect_gradient(&norm.gain.value, norm.gain.grad, loss, "gain");
  expect_gradient(&norm.bias.value, norm.bias.grad, loss, "bias");
  expect_gradient(&x, dx, loss, "input", 1e-2f, 5e-3);
}

TEST(LayerNorm, NormalisesEachSample) {
  std::mt19937 rng(3);
  LayerNorm norm(16, "n");
  const Matrix y = norm.forward(random_matrix(16, 5, rng, 3.0f).array() + 7.0f, nullptr);
  for (int b = 0; b < 5; ++b) {
    EXPECT_NEAR(y.col(b).mean(), 0.0f, 1e-5f);
    EXPECT_NEAR((y.col(b).array() - y.col(b).mean()).square().mean(), 1.0f, 1e-3f);
  }
}

TEST(Silu, ValuesAndDerivative) {
  Matrix x(1, 3);
  x << -2.0f, 0.0f, 3.0f;
  const Matrix y = silu(x);
  EXPECT_NEAR(y(0, 0), -2.0f / (1.0f + std::exp(2.0f)), 1e-6f);
  EXPECT_EQ(y(0, 1), 0.0f);
  Matrix dy = Matrix::Ones(1, 3);
  silu_backward(x, &dy);
  EXPECT_NEAR(dy(0, 1), 0.5f, 1e-6f);  // silu'(0) = 1/2
  for (int k = 0; k < 3; ++k) {
    Matrix up = x, down = x;
    up(0, k) += 1e-3f;
    down(0, k) -= 1e-3f;
    EXPECT_NEAR(dy(0, k), (silu(up)(0, k) - silu(down)(0, k)) / 2e-3f, 1e-3f);
  }
}

TEST(Mlp, GradientsMatchFiniteDifferencesWithSkipInput) {
  std::mt19937 rng(4);
  Mlp mlp({7, 3, 8, 2, 5}, "m");
  mlp.init(rng, 0.5f);
  Matrix x = random_matrix(7, 4, rng), s = random_matrix(3, 4, rng);
  const Matrix w = random_matrix(5, 4, rng);
  Mlp::Cache cache;
  mlp.forward(x, &s, &cache);
  Matrix dx, ds;
  mlp.backward(cache, w, &dx, &ds);
  auto loss = [&] { return weighted_sum(mlp.forward(x, &s, nullptr), w); };
  for (Parameter* p : mlp.parameters()) expect_gradient(&p->value, p->grad, loss, p->name.c_str(), 1e-2f, 5e-3);
  expect_gradient(&x, dx, loss, "input", 1e-2f, 5e-3);
  expect_gradient(&s, ds, loss, "skip", 1e-2f, 5e-3);
}

TEST(Mlp, InitialisationIsReproducibleFromTheSeed) {
  Mlp a({10, 0, 16, 2, 3}, "m"), b({10, 0, 16, 2, 3}, "m");
  std::mt19937 r1(9), r2(9), r3(10);
  a.init(r1);
  b.init(r2);
  for (size_t k = 0; k < a.parameters().size(); ++k)
    EXPECT_EQ(a.parameters()[k]->value, b.parameters()[k]->value);
  b.init(r3);
  EXPECT_NE(a.parameters()[0]->value, b.parameters()[0]->value);
}

TEST(Mlp, RejectsInputsOfTheWrongShape) {
  Mlp mlp({4, 2, 8, 1, 3}, "m");
  const Matrix x = Matrix::Zero(5, 2), s = Matrix::Zero(2, 2);
  EXPECT_THROW(mlp.forward(x, &s, nullptr), std::invalid_argument);
  EXPECT_THROW(mlp.forward(Matrix::Zero(4, 2), nullptr, nullptr), std::invalid_argument);
}

TEST(Mlp, OverfitsATinyBatch) {
  std::mt19937 rng(5);
  Mlp mlp({6, 0, 32, 2, 4}, "m");
  mlp.init(rng);
  const Matrix x = random_matrix(6, 8, rng), target = random_matrix(4, 8, rng);
  Adam adam(mlp.parameters(), {});
  double first = 0, last = 0;
  for (int it = 0; it < 1500; ++it) {
    zero_grad(mlp.parameters());
    Mlp::Cache cache;
    const Matrix y = mlp.forward(x, nullptr, &cache);
    const Matrix d = y - target;
    last = d.squaredNorm() / 8.0;
    if (it == 0) first = last;
    mlp.backward(cache, 2.0f * d / 8.0f, nullptr, nullptr);
    adam.step();
  }
  EXPECT_GT(first, 1.0);
  EXPECT_LT(last, 1e-3);
}

TEST(Adam, BothVariantsFindTheMinimumOfAQuadratic) {
  for (bool adamax : {false, true}) {
    Parameter p;
    p.resize(3, 1);
    const Eigen::Vector3f target(1.0f, -2.0f, 0.5f);
    Adam adam({&p}, {0.05f, 0.9f, 0.999f, 1e-8f, adamax});
    for (int it = 0; it < 2000; ++it) {
      p.grad = 2.0f * (p.value - target);
      adam.step();
    }
    EXPECT_LT((p.value.col(0) - target).norm(), 1e-3f) << (adamax ? "adamax" : "adam");
    EXPECT_EQ(adam.steps(), 2000);
  }
}

TEST(ClipGradNorm, ScalesToTheLimitAndReportsTheNormBefore) {
  Parameter a, b;
  a.resize(1, 1);
  b.resize(1, 1);
  a.grad(0, 0) = 3.0f;
  b.grad(0, 0) = 4.0f;
  EXPECT_FLOAT_EQ(clip_grad_norm({&a, &b}, 1.0f), 5.0f);
  EXPECT_NEAR(std::hypot(a.grad(0, 0), b.grad(0, 0)), 1.0f, 1e-6f);
  EXPECT_FLOAT_EQ(clip_grad_norm({&a, &b}, 10.0f), 1.0f);  // below the limit: unchanged
  EXPECT_NEAR(a.grad(0, 0), 0.6f, 1e-6f);
}

}  // namespace
}  // namespace grammar::nn
