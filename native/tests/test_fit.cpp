// The fitter on real capture (CMU 01_01 at 30 Hz): the window layout; the plane frame; the
// initialiser's accuracy on noisy joints. The backward passes it is built from are checked beside
// their values (test_state.cpp, test_skeleton.cpp, test_rotation.cpp); the whole rollout
// objective's gradient, which runs through the networks, in double, in gradcheck_fit.cpp.
//
// Tolerances: 1e-9 and 1e-12 for double rounding of metre-sized values. Physical
// bounds: noise of 4 cm per coordinate is 5.5 cm or more per joint (its mean is
// 2 sqrt(2 / pi) x 4 cm = 6.4 cm); the initialiser removes at least 30% of it and lands within
// 4.5 cm, 15 mm of which is CMU's rig against the training data's rest pose (below); long bones
// within 4 cm of the subject's; contact cleanup puts resting toes within 4 mm of their height
// and slows their sliding below 2 mm per frame (a fifth of before), moving the rest by < 1 mm.
#include "grammar/fit.h"

#include <algorithm>
#include <fstream>
#include <numeric>
#include <memory>
#include <random>

#include <gtest/gtest.h>

#include "grammar/bvh.h"
#include "grammar/errors.h"
#include "grammar/retarget.h"
#include "grammar/train.h"
#include "grammar/weights.h"
#include "test_util.h"
#include "test_walk.h"

namespace grammar {
namespace {

using namespace grammar::test;

const std::string kPosePrior = GRAMMAR_MODELS "/pose_prior.grmw";

double mean_joint_error(const RowMatrix& a, const RowMatrix& b) {
  double sum = 0;
  for (Eigen::Index t = 0; t < a.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) sum += (a.block<1, 3>(t, 3 * j) - b.block<1, 3>(t, 3 * j)).norm();
  return sum / (a.rows() * kNumJoints);
}

TEST(FitOptions, ValidateNamesTheFieldItsValueAndItsRange) {
  EXPECT_NO_THROW(FitOptions().validate());
  auto message = [](FitOptions o) {
    try {
      o.validate();
    } catch (const InvalidArgument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  FitOptions o;
  o.window = 1;
  EXPECT_EQ(message(o), "fit options: window must be in [2, 1e+06], got 1");
  o = FitOptions();
  o.overlap = o.window;
  EXPECT_EQ(message(o), "fit options: overlap must be in [0, 29], got 30");
  o = FitOptions();
  o.weights.contact_height = -1;
  EXPECT_EQ(message(o), "fit options: weights.contact_height must be in [0, 1e+12], got -1");
  o = FitOptions();
  o.fallback_ratio = std::nan("");
  EXPECT_EQ(message(o), "fit options: fallback_ratio must be in [0, 1e+12], got nan");
  o = FitOptions();
  o.lbfgs_rank = 0;
  EXPECT_EQ(message(o), "fit options: lbfgs_rank must be in [1, 1000], got 0");
}

TEST(Windows, CoverTheTrackWithTheGivenOverlap) {
  EXPECT_EQ(window_starts(50, 90, 10), std::vector<int>({0}));
  EXPECT_EQ(window_starts(90, 90, 10), std::vector<int>({0}));
  EXPECT_EQ(window_starts(250, 90, 10), std::vector<int>({0, 80, 160}));
  EXPECT_EQ(window_starts(251, 90, 10), std::vector<int>({0, 80, 160, 161}));
  EXPECT_THROW(window_starts(100, 90, 90), InvalidArgument);
}

TEST(PlaneFrame, TakesThePlaneToZEqualsZero) {
  const Vec3 n = Vec3(0.1, -0.2, 1.0).normalized();
  const Plane plane(n.x(), n.y(), n.z(), -0.3);
  const Eigen::Isometry3d A = plane_frame(plane);
  std::mt19937 rng(2);
  for (int k = 0; k < 5; ++k) {
    const Vec3 p = random_matrix(rng, 3, 1);
    EXPECT_NEAR((A * p).z(), n.dot(p) + plane(3), 1e-12);
  }
  EXPECT_THROW(plane_frame(Plane(0, 0, 2, 0)), InvalidArgument);
}

const PosePrior& shipped_prior() {
  static const PosePrior prior = PosePrior::from_weight_file(read_weight_file(kPosePrior), kPosePrior);
  return prior;
}

// CMU's rig places joints differently from the training data's rest pose (mostly Bandai Namco),
// which the fitted skeleton keeps: about 15 mm of the error below is that, not noise.
TEST(Initialiser, RemovesMostOfTheNoiseOfNoisyJoints) {
  REQUIRE_WALK();
  const MotionClip truth = slice(walk()->clip, 100, 190);
  const RowMatrix obs = noisy(truth.joints, 0.04, 1);
  const double noise_error = mean_joint_error(obs, truth.joints);
  const InitResult init = fit_initial(obs, 30.0, shipped_prior());
  const double error = mean_joint_error(init.clip.joints, truth.joints);
  EXPECT_GT(noise_error, 0.055);
  EXPECT_LT(error, 0.7 * noise_error) << "initialiser " << error << " m, noise " << noise_error << " m";
  // Long bones come out near the subject's.
  for (int j : {kLeftKnee, kLeftAnkle, kRightElbow})
    EXPECT_NEAR(init.clip.offsets.row(j).norm(), truth.offsets.row(j).norm(), 0.04) << kJointNames[j];
}

TEST(Initialiser, MasksMissingJoints) {
  REQUIRE_WALK();
  const MotionClip truth = slice(walk()->clip, 100, 190);
  RowMatrix obs = noisy(truth.joints, 0.04, 1);
  // The left wrist is never seen and the right knee is missing for a third of the clip.
  obs.middleCols(3 * kLeftWrist, 3).setConstant(std::nan(""));
  obs.block(30, 3 * kRightKnee, 30, 3).setConstant(std::nan(""));
  const InitResult init = fit_initial(obs, 30.0, shipped_prior());
  ASSERT_TRUE(init.clip.joints.allFinite());
  // The joints that are seen are fitted as well as before; the wrist sits somewhere plausible.
  RowMatrix seen = init.clip.joints, seen_truth = truth.joints;
  seen.middleCols(3 * kLeftWrist, 3).setZero();
  seen_truth.middleCols(3 * kLeftWrist, 3).setZero();
  EXPECT_LT(mean_joint_error(seen, seen_truth), 0.045);
  for (int t = 0; t < 90; ++t) {
    const double forearm = (init.clip.joints.block<1, 3>(t, 3 * kLeftWrist) -
                            init.clip.joints.block<1, 3>(t, 3 * kLeftElbow)).norm();
    EXPECT_NEAR(forearm, init.clip.offsets.row(kLeftWrist).norm(), 1e-9);
  }
}

TEST(Initialiser, LongTracksAreSolvedInChunksWithoutAJump) {
  REQUIRE_WALK();
  const MotionClip truth = slice(walk()->clip, 0, 400);
  const RowMatrix obs = noisy(truth.joints, 0.04, 2);
  InitOptions o;
  o.chunk_frames = 120;
  const InitResult init = fit_initial(obs, 30.0, shipped_prior(), o);
  EXPECT_LT(mean_joint_error(init.clip.joints, truth.joints), 0.045);
  // The pelvis' acceleration across chunk boundaries is like anywhere else.
  auto accel = [&](int t) {
    return (init.clip.trans.row(t + 1) - 2 * init.clip.trans.row(t) + init.clip.trans.row(t - 1)).norm();
  };
  double worst_inside = 0;
  for (int t = 1; t + 1 < 400; ++t)
    if (t % 120 > 2 && t % 120 < 118) worst_inside = std::max(worst_inside, accel(t));
  for (int b : {120, 240, 360})
    for (int t = b - 1; t <= b + 1; ++t) EXPECT_LT(accel(t), 1.5 * worst_inside) << "frame " << t;
}

TEST(Initialiser, OneFrameAndBadInput) {
  REQUIRE_WALK();
  const RowMatrix one = noisy(walk()->clip.joints.topRows(1), 0.01, 3);
  const InitResult init = fit_initial(one, 30.0, PosePrior::standard_normal());
  EXPECT_LT(mean_joint_error(init.clip.joints, walk()->clip.joints.topRows(1)), 0.05);
  EXPECT_THROW(fit_initial(RowMatrix(10, 63), 30.0, PosePrior::standard_normal()), InvalidArgument);
  EXPECT_THROW(fit_initial(RowMatrix(0, 66), 30.0, PosePrior::standard_normal()), InvalidArgument);
  RowMatrix nan = RowMatrix::Constant(5, 66, std::nan(""));
  EXPECT_THROW(fit_initial(nan, 30.0, PosePrior::standard_normal()), InvalidArgument);
  RowMatrix inf = one;
  inf(0, 4) = std::numeric_limits<double>::infinity();
  EXPECT_THROW(fit_initial(inf, 30.0, PosePrior::standard_normal()), InvalidArgument);
  // Ceres refuses max_iterations < 0 ("Invalid configuration") and the first guess came back.
  InitOptions negative;
  negative.max_iterations = -1;
  try {
    fit_initial(one, 30.0, PosePrior::standard_normal(), negative);
    ADD_FAILURE() << "no InvalidArgument for max_iterations -1";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("max_iterations must be >= 0, got -1"), std::string::npos) << e.what();
  }
}

TEST(Initialiser, StopsWhenTheCallbackSaysSo) {
  REQUIRE_WALK();
  const RowMatrix obs = noisy(slice(walk()->clip, 0, 400).joints, 0.04, 4);
  InitOptions o;
  o.chunk_frames = 100;  // four chunks after the skeleton: five solves
  int calls = 0, solves = 0;
  const InitResult init = fit_initial(obs, 30.0, shipped_prior(), o, [&](int, int n) {
    solves = n;
    return ++calls < 3;
  });
  EXPECT_TRUE(init.cancelled);
  EXPECT_EQ(calls, 3);
  EXPECT_EQ(solves, 5);
  EXPECT_EQ(init.clip.num_frames(), 400);
}

// The heights (z) of the toes in the frames where they are in contact, and their displacement
// (m per frame) between consecutive such frames.
struct Toes {
  std::vector<double> heights, slides;
};
Toes toes(const MotionClip& clip, const RowMatrix& contacts) {
  Toes out;
  for (int c = 0; c < kNumContactJoints; ++c) {
    const int j = kContactJoints[c];
    if (j != kLeftFoot && j != kRightFoot) continue;
    for (int t = 0; t < clip.num_frames(); ++t) {
      if (contacts(t, c) <= 0.5) continue;
      out.heights.push_back(clip.joints(t, 3 * j + 2));
      if (t > 0 && contacts(t - 1, c) > 0.5)
        out.slides.push_back((clip.joints.block<1, 3>(t, 3 * j) - clip.joints.block<1, 3>(t - 1, 3 * j)).norm());
    }
  }
  return out;
}
double mean(const std::vector<double>& v) { return std::accumulate(v.begin(), v.end(), 0.0) / v.size(); }

TEST(ContactCleanup, PutsTheFeetOnTheFloorAndStopsTheirSliding) {
  REQUIRE_WALK();
  const MotionClip truth = slice(walk()->clip, 100, 190);
  const RowMatrix contacts = walk()->contacts.middleRows(100, 90);
  const MotionClip fitted = fit_initial(noisy(truth.joints, 0.04, 1), 30.0, shipped_prior()).clip;
  const MotionClip clean = clean_contacts(fitted, contacts);
  const Toes before = toes(fitted, contacts), after = toes(clean, contacts);
  ASSERT_GT(after.heights.size(), 60u);
  for (double z : after.heights) EXPECT_NEAR(z, ContactCleanupOptions().toe_height, 0.004);
  EXPECT_LT(mean(after.slides), 0.2 * mean(before.slides)) << "before " << mean(before.slides) << " m/frame";
  EXPECT_LT(mean(after.slides), 0.002);
  // The rest of the motion stays: no further from the truth than before.
  EXPECT_LT(mean_joint_error(clean.joints, truth.joints), mean_joint_error(fitted.joints, truth.joints) + 0.001);
  EXPECT_TRUE(clean.offsets == fitted.offsets);
}

TEST(ContactCleanup, KeepsCleanMotionThroughHalfTurnsAndWithoutContactsLeavesItAlone) {
  REQUIRE_WALK();
  // The walk's root turns through a half-turn, where axis-angle jumps by 2 pi.
  const MotionClip truth = slice(walk()->clip, 0, 150);
  const MotionClip clean = clean_contacts(truth, walk()->contacts.topRows(150));
  EXPECT_LT(mean_joint_error(clean.joints, truth.joints), 0.004);
  const MotionClip same = clean_contacts(truth, RowMatrix::Zero(150, kNumContactJoints));
  EXPECT_LT((same.joints - truth.joints).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_THROW(clean_contacts(truth, RowMatrix::Zero(149, kNumContactJoints)), InvalidArgument);
  ContactCleanupOptions bad;
  bad.slide_sigma = 0;
  EXPECT_THROW(clean_contacts(truth, walk()->contacts.topRows(150), bad), InvalidArgument);
  ContactCleanupOptions negative;
  negative.max_iterations = -1;
  EXPECT_THROW(clean_contacts(truth, walk()->contacts.topRows(150), negative), InvalidArgument);
}

// The per-window record of whole fits (FitResult::window_reports) and the model check every fit
// runs first (check_rollout), on the shipped GraMMaR model.
const std::string kShippedModel = GRAMMAR_MODELS "/grammar.grmw";

MotionModel shipped_model() { return MotionModel::from_weight_file(read_weight_file(kShippedModel), kShippedModel); }

// A fit short enough for a test (on 100 frames: two windows, starting at 0 and 10).
FitOptions quick_fit() {
  FitOptions o;
  o.iterations = 5;
  o.warmup_iterations = 0;
  o.init.max_iterations = 3;
  return o;
}

int not_kept(const FitResult& r) {
  return static_cast<int>(std::count_if(r.window_reports.begin(), r.window_reports.end(),
                                        [](const WindowReport& w) { return !w.kept(); }));
}

TEST(FitWindows, EveryWindowReportsWhetherItsRolloutWasKeptAndWhy) {
  REQUIRE_WALK();
  MotionModel model = shipped_model();
  const RowMatrix obs = noisy(slice(walk()->clip, 100, 200).joints, 0.04, 5);
  // 90-frame windows overlapping by 10, whatever the default: two windows on these 100 frames.
  auto two_windows = [] {
    FitOptions f = quick_fit();
    f.window = 90;
    f.overlap = 10;
    return f;
  };
  FitOptions o = two_windows();
  const FitResult fit = fit_joints3d(&model, shipped_prior(), obs, Plane(0, 0, 1, 0), o);
  ASSERT_EQ(fit.windows, 2);
  ASSERT_EQ(fit.window_reports.size(), 2u);
  EXPECT_EQ(not_kept(fit), fit.fallbacks);
  double initial_cost = 0, final_cost = 0;
  for (const WindowReport& w : fit.window_reports) {
    ASSERT_TRUE(std::isfinite(w.error_ratio));
    // Kept exactly when the data error stayed within fallback_ratio times the initialiser's.
    EXPECT_EQ(w.kept(), w.error_ratio <= o.fallback_ratio) << describe(w);
    EXPECT_EQ(describe(w) == "kept", w.kept());
    // The solver's summary: the full stage ran (quick_fit has no warm-up iterations), and it says
    // how it stopped.
    EXPECT_EQ(w.summary.stages, 1);
    EXPECT_GT(w.summary.iterations, 0);
    EXPECT_NE(w.summary.termination.find(':'), std::string::npos) << w.summary.termination;
    initial_cost += w.summary.initial_cost;
    final_cost += w.summary.final_cost;
  }
  // L-BFGS lowers the batch's loss, the sum of its windows' (each window alone may rise a little).
  EXPECT_LT(final_cost, initial_cost);

  // No rollout can match noisy observations exactly: with a ratio of 0 every window falls back,
  // saying by how much it missed.
  o.fallback_ratio = 0.0;
  const FitResult forced = fit_joints3d(&model, shipped_prior(), obs, Plane(0, 0, 1, 0), o);
  EXPECT_EQ(forced.fallbacks, 2);
  for (const WindowReport& w : forced.window_reports) {
    EXPECT_EQ(w.outcome, WindowOutcome::kRanAway);
    EXPECT_GT(w.error_ratio, 0.0);
    EXPECT_EQ(describe(w).rfind("ran away: data error ", 0), 0u) << describe(w);
  }

  // Cancelled in the rollout stage: every window says so.
  const FitResult cancelled = fit_joints3d(&model, shipped_prior(), obs, Plane(0, 0, 1, 0), two_windows(),
                                           [](const FitReport& r) { return r.stage < 2; });
  EXPECT_TRUE(cancelled.cancelled);
  EXPECT_EQ(cancelled.fallbacks, 2);
  for (const WindowReport& w : cancelled.window_reports) EXPECT_EQ(describe(w), "cancelled");

  o = two_windows();
  o.iterations = 0;
  const FitResult unfitted = fit_joints3d(&model, shipped_prior(), obs, Plane(0, 0, 1, 0), o);
  ASSERT_EQ(unfitted.window_reports.size(), 2u);
  for (const WindowReport& w : unfitted.window_reports) {
    EXPECT_EQ(describe(w), "not fitted");
    EXPECT_EQ(w.summary.termination, "not solved");
    EXPECT_EQ(w.summary.iterations, 0);
  }

  // No model, no prior: no windows.
  const FitResult none = fit_joints3d(nullptr, shipped_prior(), obs, Plane(0, 0, 1, 0), quick_fit());
  EXPECT_EQ(none.windows, 0);
  EXPECT_TRUE(none.window_reports.empty());
}

TEST(FitWindows, AModelWithGarbageWeightsIsRefusedBeforeTheFit) {
  REQUIRE_WALK();
  MotionModel good = shipped_model();
  const RolloutCheck sound = check_rollout(&good, shipped_prior());
  EXPECT_TRUE(sound.ok()) << sound.problem;
  // Measured: 0.085 m and 0.36 m/s against limits of 0.5 m and 3 m/s; half the limits leaves
  // room for rounding and still fails if the check or the model changes much.
  EXPECT_LT(sound.max_distance, 0.5 * sound.distance_limit);
  EXPECT_LT(sound.max_speed, 0.5 * sound.speed_limit);

  // The decoder's output weights scaled by 1e30: the file is valid (the checksum is the
  // writer's), the model is not. (A weight before a layer norm may be scaled freely: the norm
  // takes the scale out again.)
  WeightFile file = read_weight_file(kShippedModel);
  bool scaled = false;
  for (auto& [name, tensor] : file.tensors)
    if (name == "decoder.out.weight") {
      tensor *= 1e30f;
      scaled = true;
    }
  ASSERT_TRUE(scaled);
  MotionModel broken = MotionModel::from_weight_file(file, "broken.grmw");
  const RolloutCheck check = check_rollout(&broken, shipped_prior());
  EXPECT_FALSE(check.ok());
  EXPECT_NE(check.problem.find("the weights are broken"), std::string::npos) << check.problem;
  const RowMatrix obs = noisy(slice(walk()->clip, 100, 130).joints, 0.04, 6);
  try {
    fit_joints3d(&broken, shipped_prior(), obs, Plane(0, 0, 1, 0), quick_fit());
    ADD_FAILURE() << "the broken model was not refused";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("motion model refused: "), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace grammar
