// The fitter's whole rollout objective against central finite differences over every parameter,
// with the networks in double (built against grammar_core_double, GRAMMAR_NN_DOUBLE), on real
// capture (CMU 01_01 at 30 Hz): both model variants and the 2D keypoint variant with its camera.
// In float the differences scatter with the CPU's rounding (AMD EPYC and AVX-512 Xeons disagreed
// at 5e-2); in double they are exact to far below the tolerance everywhere. Every loss term's
// gradient is also removed in turn, and the check must then fail: it cannot pass by accident.
#include "grammar/fit.h"

#include <memory>
#include <random>

#include <gtest/gtest.h>

#include "grammar/train.h"
#include "test_util.h"
#include "test_walk.h"

static_assert(std::is_same_v<grammar::nn::Scalar, double>, "gradcheck tests need the double flavour");

namespace grammar {
namespace {

using namespace grammar::test;

// Step 1e-5 per parameter. The objective is O(10 .. 1000) and its third derivatives reach about
// 1e3 (latents through the 5-step rollout, state dimensions normalised by standard deviations
// floored at 1e-2): truncation 1e-10 * 1e3 / 6 ~ 2e-8, rounding 1e-16 * 1e3 / 1e-5 = 1e-8.
// The tolerance 1e-6 leaves over 30x; removing any one term's gradient errs by 1e-3 or more.
constexpr double kStep = 1e-5;
constexpr double kTolerance = 1e-6;

// Two windows of real motion with noise, some joints missing, and the initialiser's motion moved
// off the truth so that every term is active.
struct Problem {
  std::vector<RowMatrix> windows, points, point_weights;
  std::vector<MotionClip> inits;
  Camera camera;
  LiftedOffsets lifted;  // 2D: the observed offsets from the pelvis, bent a little
};
constexpr int kFrames = 5;

Problem make_problem(const PosePrior& prior, bool keypoints) {
  Problem pr;
  for (int start : {40, 300}) {
    MotionClip c = slice(walk()->clip, start, start + kFrames);
    RowMatrix obs = noisy(c.joints, 0.03, start);
    obs.block<1, 3>(2, 3 * kLeftWrist).setConstant(std::nan(""));
    pr.windows.push_back(obs);
    c.offsets = prior.bone_directions();
    for (int j = 1; j < kNumJoints; ++j) c.offsets.row(j) *= walk()->clip.offsets.row(j).norm();
    update_joints(c);
    pr.inits.push_back(c);
  }
  if (!keypoints) return pr;
  // The windows seen by a camera 4 m away (world to camera: x right, y down, z forward), with a
  // keypoint missing, one at half weight and one far off (where Geman-McClure flattens).
  pr.camera.K << 1000, 0, 640, 0, 1000, 360, 0, 0, 1;
  pr.camera.R << 1, 0, 0, 0, 0, -1, 0, 1, 0;
  pr.camera.t = Vec3(-0.5, 1.0, 4.0);
  for (const RowMatrix& win : pr.windows) {
    RowMatrix uv(kFrames, 44), wt = RowMatrix::Ones(kFrames, 22);
    for (int t = 0; t < kFrames; ++t)
      for (int j = 0; j < kNumJoints; ++j) {
        const Vec3 p = win.block<1, 3>(t, 3 * j).transpose();
        const Eigen::Vector2d q = std::isnan(p(0)) ? Eigen::Vector2d(640, 360) : pr.camera.project(p);
        uv(t, 2 * j) = q(0);
        uv(t, 2 * j + 1) = q(1);
      }
    wt(1, kLeftKnee) = 0.0;
    wt(2, kRightElbow) = 0.5;
    uv(3, 2 * kHead) += 500.0;
    pr.points.push_back(uv);
    pr.point_weights.push_back(wt);
    RowMatrix offsets = noisy(win, 0.05, 7);
    for (int t = 0; t < kFrames; ++t)
      for (int j = 0; j < kNumJoints; ++j)
        offsets.block<1, 3>(t, 3 * j) -= win.block<1, 3>(t, 0);
    offsets = offsets.unaryExpr([](double v) { return std::isnan(v) ? 0.1 : v; });
    pr.lifted.offsets.push_back(offsets);
    pr.lifted.per_metre.push_back(Eigen::VectorXd::LinSpaced(kFrames, 200.0, 260.0));
  }
  pr.lifted.weight = 2.0;
  return pr;
}

std::unique_ptr<RolloutObjective> make_objective(MotionModel* model, const PosePrior& prior, const Problem& pr,
                                                 const FitWeights& w, bool keypoints) {
  auto objective = std::make_unique<RolloutObjective>(model, prior, pr.windows, w);
  // The camera's tilt and height are parameters too (the last three); the lifted pose joins the
  // keypoints.
  if (keypoints)
    objective->set_data_term(
        std::make_unique<Keypoints2DTerm>(pr.points, pr.point_weights, pr.camera, 100.0, true, pr.lifted));
  return objective;
}

// max_k |numeric_k - analytic_k| / max(1, |numeric_k|), and k in *where.
double worst_error(const Eigen::VectorXd& numeric, const Eigen::VectorXd& analytic, Eigen::Index* where) {
  double worst = 0.0;
  for (Eigen::Index k = 0; k < numeric.size(); ++k) {
    const double err = std::abs(numeric(k) - analytic(k)) / std::max(1.0, std::abs(numeric(k)));
    if (err > worst) worst = err, *where = k;
  }
  return worst;
}

void check_objective_gradient(bool interaction, bool keypoints = false) {
  MotionModel model(tiny(interaction), compute_normalization(walk()->set.all()));
  model.init(11);
  for (nn::Parameter* p : model.parameters())
    if (p->name.find(".out.") != std::string::npos) p->value *= 5.0;
  const PosePrior prior = PosePrior::standard_normal();
  const Problem pr = make_problem(prior, keypoints);
  FitWeights w;
  w.motion_prior = 0.05;  // large enough to matter against the data term in this check
  w.initial_prior = 0.01;
  if (keypoints) {
    w.data = 1e-3;          // DESIGN.md's weight for squared pixels
    w.camera_tilt = 50.0;   // the tilt prior, against the perturbed tilt's 0.05 rad
  }
  std::unique_ptr<RolloutObjective> objective = make_objective(&model, prior, pr, w, keypoints);
  if (keypoints) {
    ASSERT_EQ(objective->data_term().num_parameters(), 3);
  }
  Eigen::VectorXd params = objective->initial_parameters(pr.inits);
  std::mt19937 rng(13);
  std::normal_distribution<double> n(0.0, 0.05);
  for (Eigen::Index k = 0; k < params.size(); ++k) params(k) += n(rng);

  Eigen::VectorXd analytic(params.size());
  const double value = objective->evaluate(params.data(), analytic.data());
  ASSERT_TRUE(std::isfinite(value));
  const FitTerms terms = objective->last_terms();
  EXPECT_GT(terms.contact_velocity, 0.0);
  EXPECT_GT(terms.bone_length, 0.0);
  if (interaction) {
    EXPECT_GT(terms.prior_consistency, 0.0);
  }
  if (keypoints) {
    EXPECT_GT(terms.camera_tilt, 0.0);
  }
  Eigen::VectorXd numeric(params.size());
  for (Eigen::Index k = 0; k < params.size(); ++k) {
    const double v = params(k);
    params(k) = v + kStep;
    const double up = objective->evaluate(params.data(), nullptr);
    params(k) = v - kStep;
    const double down = objective->evaluate(params.data(), nullptr);
    params(k) = v;
    numeric(k) = (up - down) / (2 * kStep);
  }
  const std::string variant = std::string(interaction ? "GraMMaR" : "baseline") + (keypoints ? ", 2D keypoints" : "");
  Eigen::Index where = -1;
  const double worst = worst_error(numeric, analytic, &where);
  test::expect_fd_error_below(worst, kTolerance,
                              "rollout objective (" + variant + ", worst at " + std::to_string(where) + " of " +
                                  std::to_string(params.size()) + ")");
  if (keypoints) {
    EXPECT_GT(analytic.tail(3).cwiseAbs().minCoeff(), 1.0);  // the camera's tilt and height matter
  }

  // The check catches a missing term: the analytic gradient of the objective without it, against
  // the differences of the objective with it, must fail by far.
  for (const auto& [name, term] : kFitWeightFields) {
    if (!interaction && term == &FitWeights::prior_consistency) continue;  // the baseline has no g
    if (!keypoints && term == &FitWeights::camera_tilt) continue;          // 3D joints: no camera
    FitWeights without = w;
    without.*term = 0.0;
    std::unique_ptr<RolloutObjective> broken = make_objective(&model, prior, pr, without, keypoints);
    Eigen::VectorXd wrong(params.size());
    broken->evaluate(params.data(), wrong.data());
    Eigen::Index at = -1;
    const double err = worst_error(numeric, wrong, &at);
    std::printf("[ fd error ] %-52s worst %.2e (must exceed %.1e)\n",
                ("  without " + std::string(name) + "'s gradient").c_str(), err, 100 * kTolerance);
    EXPECT_GT(err, 100 * kTolerance) << variant << ": the check does not see " << name << "'s gradient";
  }

  // Only the first frames: later latents get no gradient. The timings count the window-steps
  // each pass ran (bench/fit_speed.py's FLOP rates): 2 windows, 2 steps after the first frame.
  Eigen::VectorXd partial(params.size());
  const FitTimings before = objective->timings();
  objective->evaluate(params.data(), partial.data(), 3);
  EXPECT_EQ(objective->timings().forward_steps - before.forward_steps, 2 * 2);
  EXPECT_EQ(objective->timings().backward_steps - before.backward_steps, 2 * 2);
  objective->evaluate(params.data(), nullptr);  // value only: forward over all frames
  EXPECT_EQ(objective->timings().forward_steps - before.forward_steps, 2 * 2 + 2 * (kFrames - 1));
  EXPECT_EQ(objective->timings().backward_steps - before.backward_steps, 2 * 2);
  const int P = objective->parameters_per_window();
  const int last_latent = RolloutObjective::kStateParameters + RolloutObjective::kBoneParameters + 3 * model.latent_size();
  EXPECT_EQ(partial.segment(last_latent, P - last_latent).norm(), 0.0);
  EXPECT_GT(partial.head(last_latent).norm(), 0.0);
}

TEST(RolloutObjective, GradientMatchesFiniteDifferences) {
  REQUIRE_WALK();
  check_objective_gradient(true);
}

TEST(RolloutObjective, BaselineGradientMatchesFiniteDifferences) {
  REQUIRE_WALK();
  check_objective_gradient(false);
}

TEST(RolloutObjective, KeypointGradientMatchesFiniteDifferences) {
  REQUIRE_WALK();
  check_objective_gradient(true, true);
}

// A rollout step's prior and decoder run side by side on two threads (set_step_threads): they
// share inputs only, so the value and the gradient are the same to the bit as on one thread. A
// race between the halves, or a half left out, shows here.
TEST(RolloutObjective, TwoThreadsPerStepGiveTheSameNumbersAsOne) {
  REQUIRE_WALK();
  MotionModel model(tiny(true), compute_normalization(walk()->set.all()));
  model.init(11);
  const PosePrior prior = PosePrior::standard_normal();
  const Problem pr = make_problem(prior, false);
  FitWeights w;
  w.motion_prior = 0.05;
  std::unique_ptr<RolloutObjective> objective = make_objective(&model, prior, pr, w, false);
  const Eigen::VectorXd params = objective->initial_parameters(pr.inits);
  Eigen::VectorXd one(params.size()), two(params.size());
  objective->set_step_threads(1);
  const double value_one = objective->evaluate(params.data(), one.data());
  const double prior_one = objective->last_terms().motion_prior;
  objective->set_step_threads(2);
  const double value_two = objective->evaluate(params.data(), two.data());
  EXPECT_GT(prior_one, 0.0);
  EXPECT_EQ(objective->last_terms().motion_prior, prior_one);
  EXPECT_EQ(value_two, value_one);
  EXPECT_EQ((two - one).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_GT(one.norm(), 0.0);
}

}  // namespace
}  // namespace grammar
