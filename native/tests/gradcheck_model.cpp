// The motion model's gradients against central finite differences, with the networks in double
// (built against grammar_core_double, GRAMMAR_NN_DOUBLE), on real capture (CMU 01_01 at 30 Hz):
// the training loss, each of its terms and both variants; the fitter's backward passes through
// one decoder step and through the dual prior. In double the differences are exact to far below
// the tolerances on any CPU; a wrong factor, sign or missing path is off by 1e-3 or more.
#include "grammar/model.h"

#include <gtest/gtest.h>

#include "grammar/train.h"
#include "test_util.h"
#include "test_walk.h"

static_assert(std::is_same_v<grammar::nn::Scalar, double>, "gradcheck tests need the double flavour");

namespace grammar {
namespace {

using nn::Matrix;
using nn::Scalar;
using test::tiny;
using test::walk;

// A tiny model for the gradient checks, with output weights larger than init() gives, so that
// every term has a gradient worth checking.
MotionModel checked_model(bool interaction, uint64_t seed) {
  MotionModel model(tiny(interaction), compute_normalization(walk()->set.all()));
  model.init(seed);
  for (nn::Parameter* p : model.parameters())
    if (p->name.find(".out.") != std::string::npos) p->value *= 5.0;
  return model;
}

// Central differences of the training loss over a spread of parameter entries, step
// 1e-5 * max(1, |v|). The loss is O(100) with parameter third derivatives O(100) (the output
// layers are scaled up): truncation about 1e-10 * 100 / 6 ~ 2e-9, rounding 1e-16 * 100 / 1e-5 =
// 1e-9. The tolerance 1e-6 leaves over 100x.
constexpr double kParameterStep = 1e-5;
constexpr double kParameterTolerance = 1e-6;

void check_loss_gradient(bool interaction, const LossWeights& w, const std::string& what) {
  const Transitions batch = walk()->set.gather({5, 60, 120, 250});
  MotionModel model = checked_model(interaction, 3);
  nn::zero_grad(model.parameters());
  const LossTerms base = model.train_step(batch, w, 11);
  ASSERT_TRUE(std::isfinite(base.total));
  double worst = 0.0;
  std::string where;
  int checked = 0;
  for (nn::Parameter* p : model.parameters()) {
    const Eigen::Index n = p->value.size();
    for (Eigen::Index k = 0; k < n; k += std::max<Eigen::Index>(1, n / 6)) {
      const Scalar v = p->value.data()[k];
      const Scalar h = kParameterStep * std::max(1.0, std::abs(v));
      auto loss_at = [&](Scalar value) {
        p->value.data()[k] = value;
        nn::ParameterList ps = model.parameters();
        std::vector<Matrix> saved;
        for (nn::Parameter* q : ps) saved.push_back(q->grad);
        const double l = model.train_step(batch, w, 11).total;
        for (size_t i = 0; i < ps.size(); ++i) ps[i]->grad = saved[i];
        return l;
      };
      const double numeric = (loss_at(v + h) - loss_at(v - h)) / (2.0 * h);
      p->value.data()[k] = v;
      const double analytic = p->grad.data()[k];
      const double err = std::abs(numeric - analytic) / std::max(1.0, std::abs(numeric));
      if (err > worst) {
        worst = err;
        where = p->name + "[" + std::to_string(k) + "]";
      }
      ++checked;
    }
  }
  EXPECT_GT(checked, 50);
  test::expect_fd_error_below(worst, kParameterTolerance, what + " (worst at " + where + ")");
}

LossWeights only(Scalar LossWeights::*term) {
  LossWeights w{0, 0, 0, 0, 0, 0};
  w.*term = 1.0;
  return w;
}

TEST(MotionModel, EachLossTermsGradientMatchesFiniteDifferences) {
  REQUIRE_WALK();
  check_loss_gradient(true, only(&LossWeights::reconstruction_x), "reconstruction of x");
  check_loss_gradient(true, only(&LossWeights::reconstruction_g), "reconstruction of g");
  check_loss_gradient(true, only(&LossWeights::kl), "KL");
  check_loss_gradient(true, only(&LossWeights::consistency), "consistency");
  check_loss_gradient(true, only(&LossWeights::contact), "contacts");
  check_loss_gradient(true, only(&LossWeights::joint_consistency), "joint consistency");
}

TEST(MotionModel, FullLossGradientMatchesFiniteDifferencesForBothVariants) {
  REQUIRE_WALK();
  LossWeights w;
  w.kl = 0.5;
  check_loss_gradient(true, w, "GraMMaR loss");
  check_loss_gradient(false, w, "HuMoR baseline loss");
}

// Inputs: a state dimension whose standard deviation is floored at 1e-2 amplifies a step 100x at
// the network's input, so its third derivative is up to 1e6 times the network's: step 1e-6 keeps
// the truncation near 1e-12 * 1e6 / 6 ~ 2e-7 and the rounding at 1e-16 * 100 / 1e-6 = 1e-8.
// The tolerance 1e-5 leaves 50x.
constexpr double kInputStep = 1e-6;
constexpr double kInputTolerance = 1e-5;

// The fitter's backward pass through one decoder step: d(sum W .* outputs) / d(z, x_prev, g_prev).
void check_decode_gradient(bool interaction) {
  const Transitions t = walk()->set.gather({8, 90, 210});
  MotionModel model = checked_model(interaction, 6);
  std::mt19937 rng(3);
  auto random = [&](int rows) { return Matrix(test::random_normal(rng, rows, 3).cast<Scalar>()); };
  Matrix z = 0.5 * random(model.latent_size()), x = t.x_prev, g = t.g_prev;
  const Matrix wx = random(kMotionStateSize), wg = random(kInteractionStateSize), wc = random(kNumContactJoints);
  auto loss = [&] {
    const Prediction p = model.decode(z, x, g);
    return (p.x.array() * wx.array()).sum() + (p.g.array() * wg.array()).sum() +
           (p.contact_logits.array() * wc.array()).sum();
  };
  MotionModel::DecodeCache cache;
  model.decode(z, x, g, &cache);
  nn::zero_grad(model.parameters());
  const MotionModel::DecodeGradient grad = model.decode_backward(cache, wx, wg, wc);
  for (nn::Parameter* p : model.parameters()) EXPECT_EQ(p->grad.squaredNorm(), 0.0) << p->name;
  const std::string variant = interaction ? " (GraMMaR)" : " (baseline)";
  auto check = [&](Matrix* m, const Matrix& analytic, const char* what) {
    test::expect_fd_error_below(test::worst_gradient_error(m, analytic, loss, kInputStep), kInputTolerance,
                                std::string("decode ") + what + variant);
  };
  check(&z, grad.z, "z");
  check(&x, grad.x_prev, "x_prev");
  if (interaction) check(&g, grad.g_prev, "g_prev");
}

TEST(MotionModel, DecoderInputGradientsMatchFiniteDifferences) {
  REQUIRE_WALK();
  check_decode_gradient(true);
  check_decode_gradient(false);
}

TEST(MotionModel, PriorLikelihoodGradientsMatchFiniteDifferences) {
  REQUIRE_WALK();
  for (bool interaction : {true, false}) {
    const Transitions t = walk()->set.gather({12, 70});
    MotionModel model = checked_model(interaction, 8);
    Matrix z = Matrix::Constant(model.latent_size(), 2, 0.3), x = t.x_prev, g = t.g_prev;
    z(1, 0) = -0.7;
    const MotionModel::PriorTerm term = model.prior_nll(z, x, g);
    ASSERT_EQ(term.nll.size(), 2);
    auto loss = [&] { return model.prior_nll(z, x, g).nll.sum(); };
    const std::string variant = interaction ? " (GraMMaR)" : " (baseline)";
    auto check = [&](Matrix* m, const Matrix& analytic, const char* what) {
      test::expect_fd_error_below(test::worst_gradient_error(m, analytic, loss, kInputStep), kInputTolerance,
                                  std::string("prior ") + what + variant);
    };
    check(&z, term.z, "z");
    check(&x, term.x_prev, "x_prev");
    if (interaction) check(&g, term.g_prev, "g_prev");
    // The prior's mean is its most likely latent.
    Matrix at_mean(model.latent_size(), 2);
    at_mean.topRows(4) = model.prior_motion(x).mean;
    if (interaction) at_mean.bottomRows(3) = model.prior_interaction(g).mean;
    EXPECT_TRUE((model.prior_nll(at_mean, x, g).nll.array() < term.nll.array()).all());
  }
}

}  // namespace
}  // namespace grammar
