// The lifter's backward pass and its loss's gradient against central finite differences, in double
// (grammar_core_double; see gradcheck_nn.cpp for the step and the tolerance).
#include <gtest/gtest.h>

#include "grammar/lifter.h"
#include "test_util.h"

static_assert(std::is_same_v<grammar::nn::Scalar, double>, "gradcheck tests need the double flavour");

namespace grammar {
namespace {

constexpr double kStep = 1e-5;
constexpr double kTolerance = 1e-7;

nn::Matrix random_matrix(int rows, int cols, std::mt19937& rng, float scale = 1.0f) {
  return test::random_normal(rng, rows, cols, scale).cast<nn::Scalar>();
}

// A target like the real ones: contacts 0 or 1, the rest anywhere.
nn::Matrix random_target(int cols, std::mt19937& rng) {
  nn::Matrix target = random_matrix(kLifterOutputSize, cols, rng, 0.5f);
  std::bernoulli_distribution contact(0.5);
  for (int c = 0; c < cols; ++c)
    for (int k = 0; k < kNumContactJoints; ++k) target(kLifterContactRow + k, c) = contact(rng) ? 1 : 0;
  return target;
}

// Two sequences of 5 frames through a lifter with two blocks (dilations 3 and 9, so most taps
// fall past the ends), the weighted loss back to every parameter.
TEST(Lifter, GradientsMatchFiniteDifferences) {
  std::mt19937 rng(11);
  Lifter lifter(LifterConfig{6, 2});
  lifter.init(3);
  for (nn::Parameter* p : lifter.parameters())  // norm gains and biases away from 1 and 0
    if (p->value.cols() == 1) p->value += random_matrix(static_cast<int>(p->value.rows()), 1, rng, 0.3f);
  const nn::Matrix input = random_matrix(kLifterInputSize, 10, rng);
  const nn::Matrix target = random_target(10, rng);
  const LifterLossWeights weights{1.0, 2.0, 3.0, 0.5};
  Lifter::Cache cache;
  nn::Matrix dy;
  lifter_loss(lifter.forward(input, 5, &cache), target, weights, &dy);
  nn::zero_grad(lifter.parameters());
  lifter.backward(cache, dy, 5);
  auto loss = [&] { return lifter_loss(lifter.forward(input, 5, nullptr), target, weights, nullptr).total; };
  for (nn::Parameter* p : lifter.parameters())
    test::expect_fd_error_below(test::worst_gradient_error(&p->value, p->grad, loss, kStep), kTolerance, p->name);
}

TEST(LifterLoss, GradientMatchesFiniteDifferences) {
  std::mt19937 rng(12);
  nn::Matrix output = random_matrix(kLifterOutputSize, 3, rng, 2.0f);
  const nn::Matrix target = random_target(3, rng);
  nn::Matrix dy;
  const LifterLossWeights weights{1.5, 2.0, 0.7, 1.3};
  lifter_loss(output, target, weights, &dy);
  auto loss = [&] { return lifter_loss(output, target, weights, nullptr).total; };
  test::expect_fd_error_below(test::worst_gradient_error(&output, dy, loss, kStep), kTolerance, "lifter loss");
}

}  // namespace
}  // namespace grammar
