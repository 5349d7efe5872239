// Network layers and optimisers in the shipped float build: layer normalisation's output, the
// optimisers on problems with known minima, and a tiny batch the MLP must overfit. The backward
// passes are checked against finite differences in double, in gradcheck_nn.cpp.
#include <gtest/gtest.h>
#include <omp.h>

#include <utility>

#include "grammar/nn.h"
#include "test_util.h"

namespace grammar::nn {
namespace {

Matrix random_matrix(int rows, int cols, std::mt19937& rng, float scale = 1.0f) {
  return test::random_normal(rng, rows, cols, scale);
}

TEST(Dense, RejectsEmptySizes) { EXPECT_THROW(Dense(0, 3, "d"), std::invalid_argument); }

// The products for a few columns (nn_small_product.h) against the same products in double, for
// every column count around their range and sizes that leave rows over after whole blocks.
TEST(Dense, ProductsWithFewColumnsMatchTheProductInDouble) {
  Dense d(45, 37, "d");
  std::mt19937 rng(3);
  d.init(rng);
  d.bias.value.setRandom();
  const Eigen::MatrixXd W = d.weight.value.cast<double>();
  for (int columns = 1; columns <= 10; ++columns) {
    const Matrix x = Matrix::Random(45, columns), dy = Matrix::Random(37, columns);
    const Eigen::MatrixXd y = (W * x.cast<double>()).colwise() + d.bias.value.col(0).cast<double>();
    const Eigen::MatrixXd dx = W.transpose() * dy.cast<double>();
    Matrix got_dx;
    d.input_gradient(dy, &got_dx);
    // float sums of 45 or 37 products, |w| about 0.2 (He), |x| < 1: rounding of about
    // sqrt(45) x 6e-8 x 8 = 3e-6, so 1e-5 leaves 3x; a wrong or skipped entry errs by 0.01 or more
    EXPECT_LT((d.forward(x).cast<double>() - y).cwiseAbs().maxCoeff(), 1e-5) << columns << " columns";
    EXPECT_LT((got_dx.cast<double>() - dx).cwiseAbs().maxCoeff(), 1e-5) << columns << " columns";
  }
}

// A large layer's W^T dy is split between two threads by W's columns (nn_small_product.h). The
// halves must land where they belong, and the sums must not depend on the split: one thread and
// two give the same floats. Each layer is above the split's threshold: 250 columns of W halve
// evenly (124 and 126), 251 leave an odd last column, and 12 (by 3,000 rows) halve into 6 and 6.
TEST(Dense, SplitTransposedProductMatchesOneThreadExactly) {
  const int threads = omp_get_max_threads();
  for (const auto& [inputs, outputs] : {std::pair{250, 300}, std::pair{251, 300}, std::pair{12, 3000}}) {
    Dense d(inputs, outputs, "d");
    std::mt19937 rng(5);
    d.init(rng);
    const Eigen::MatrixXd W = d.weight.value.cast<double>();
    for (int columns = 2; columns <= 8; ++columns) {
      const Matrix dy = Matrix::Random(outputs, columns);
      Matrix one, two;
      omp_set_num_threads(1);
      d.input_gradient(dy, &one);
      omp_set_num_threads(2);
      d.input_gradient(dy, &two);
      EXPECT_TRUE((one.array() == two.array()).all()) << inputs << " x " << columns;
      // float sums of R products (300 or 3,000), |w| about sqrt(2 / inputs) (He): 0.08 or 0.4,
      // |dy| < 1: rounding of about sqrt(R) x 6e-8 x |w| sqrt(R) = 1.5e-6 or 7e-5 (R = 3,000), so
      // 1e-3 of the largest entry leaves room; a misplaced half errs by a whole entry, 0.1 or more
      const Eigen::MatrixXd want = W.transpose() * dy.cast<double>();
      EXPECT_LT((two.cast<double>() - want).cwiseAbs().maxCoeff(), 1e-3 * want.cwiseAbs().maxCoeff())
          << inputs << " x " << columns;
    }
  }
  omp_set_num_threads(threads);
}

TEST(LayerNorm, NormalisesEachSample) {
  std::mt19937 rng(3);
  LayerNorm norm(16, "n");
  const Matrix y = norm.forward(random_matrix(16, 5, rng, 3.0f).array() + 7.0f, nullptr);
  for (int b = 0; b < 5; ++b) {
    // Float sums of 16 values of O(1): rounding ~1e-6, so 1e-5 on the mean. The variance is
    // var / (var + 1e-5) for inputs of variance ~9, 1 - 1e-6, plus rounding: 1e-3 is generous.
    EXPECT_NEAR(y.col(b).mean(), 0.0f, 1e-5f);
    EXPECT_NEAR((y.col(b).array() - y.col(b).mean()).square().mean(), 1.0f, 1e-3f);
  }
}

TEST(Silu, ValuesAndDerivative) {
  Matrix x(1, 3);
  x << -2.0f, 0.0f, 3.0f;
  const Matrix y = silu(x);
  // 1e-6: a few float ulps of values of order 1 (6e-8 each), whatever exp's vectorisation.
  EXPECT_NEAR(y(0, 0), -2.0f / (1.0f + std::exp(2.0f)), 1e-6f);
  EXPECT_EQ(y(0, 1), 0.0f);
  Matrix dy = Matrix::Ones(1, 3);
  silu_backward(x, &dy);
  EXPECT_NEAR(dy(0, 1), 0.5f, 1e-6f);  // silu'(0) = 1/2, to a few float ulps
  // The derivative elsewhere is checked against finite differences in double (gradcheck_nn.cpp).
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
  // Four unit-variance targets per sample: the loss starts near 4 per sample. 1500 Adam steps
  // on 8 samples memorise them: below 1e-3 means learned, not just fitted to the mean (~4 left).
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
    // From 2.3 away at steps of at most 0.05: 1e-3 is within a fiftieth of one step.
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
  // Float values of O(1): 1e-6 is a few ulps (6e-8); FLOAT_EQ is 4 ulps.
  EXPECT_FLOAT_EQ(clip_grad_norm({&a, &b}, 1.0f), 5.0f);
  EXPECT_NEAR(std::hypot(a.grad(0, 0), b.grad(0, 0)), 1.0f, 1e-6f);
  EXPECT_FLOAT_EQ(clip_grad_norm({&a, &b}, 10.0f), 1.0f);  // below the limit: unchanged
  EXPECT_NEAR(a.grad(0, 0), 0.6f, 1e-6f);
}

}  // namespace
}  // namespace grammar::nn
