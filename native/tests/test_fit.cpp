// The fitter on real capture (CMU 01_01 at 30 Hz): the backward passes it is built from and the
// whole rollout objective's gradient against finite differences, for both variants, with missing
// joints; the window layout; the plane frame; the initialiser's accuracy on noisy joints.
#include "grammar/fit.h"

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
using namespace grammar::fit_detail;

const std::string kPosePrior = GRAMMAR_MODELS "/pose_prior.grmw";

RowMatrix noisy(const RowMatrix& joints, double sigma, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0.0, sigma);
  RowMatrix out = joints;
  for (Eigen::Index k = 0; k < out.size(); ++k) out.data()[k] += n(rng);
  return out;
}

double mean_joint_error(const RowMatrix& a, const RowMatrix& b) {
  double sum = 0;
  for (Eigen::Index t = 0; t < a.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) sum += (a.block<1, 3>(t, 3 * j) - b.block<1, 3>(t, 3 * j)).norm();
  return sum / (a.rows() * kNumJoints);
}

TEST(Canonicalize, BackwardMatchesFiniteDifferences) {
  REQUIRE_WALK();
  const RowMatrix states = motion_states(walk()->clip, 1);  // frame t in frame t+1's canonical frame
  std::mt19937 rng(3);
  for (int t : {10, 200}) {
    const Eigen::VectorXd x_hat = states.row(t).transpose();
    const Eigen::VectorXd wx = random_matrix(rng, kMotionStateSize, 1);
    const double wpsi = 0.7;
    const Vec3 wo(0.3, -0.5, 0.9);
    auto loss = [&](const Eigen::VectorXd& v) {
      Eigen::VectorXd x(kMotionStateSize);
      double psi;
      Vec3 o;
      canonicalize(v.data(), x.data(), &psi, &o);
      return Eigen::VectorXd::Constant(1, wx.dot(x) + wpsi * psi + wo.dot(o));
    };
    Eigen::VectorXd analytic = Eigen::VectorXd::Zero(kMotionStateSize);
    double psi;
    Vec3 o;
    Eigen::VectorXd x(kMotionStateSize);
    canonicalize(x_hat.data(), x.data(), &psi, &o);
    canonicalize_backward(x_hat.data(), psi, wx.data(), wpsi, wo, analytic.data());
    const Eigen::MatrixXd numeric = numeric_jacobian(loss, x_hat);
    EXPECT_TRUE(matrices_near(analytic, Eigen::VectorXd(numeric.row(0).transpose()), 1e-6));
  }
}

TEST(ForwardKinematics, MatrixBackwardMatchesFiniteDifferences) {
  std::mt19937 rng(5);
  JointRotations aa;
  for (int j = 0; j < kNumJoints; ++j) aa.row(j) = random_axis_angle(rng, 0.8).transpose();
  const Offsets offsets = template_offsets();
  const Vec3 trans(0.1, -0.2, 0.9);
  const Eigen::MatrixXd weights = random_matrix(rng, kNumJoints, 3);
  std::array<Mat3, kNumJoints> locals;
  for (int j = 0; j < kNumJoints; ++j) locals[j] = exp_so3(aa.row(j).transpose());
  // Every input as one vector: trans 3, 22 matrices 198 (row-major), offsets 66.
  Eigen::VectorXd v(3 + 9 * kNumJoints + 66);
  v.head<3>() = trans;
  for (int j = 0; j < kNumJoints; ++j)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) v(3 + 9 * j + 3 * r + c) = locals[j](r, c);
  for (int j = 0; j < kNumJoints; ++j) v.segment<3>(3 + 9 * kNumJoints + 3 * j) = offsets.row(j).transpose();
  auto unpack = [&](const Eigen::VectorXd& u, std::array<Mat3, kNumJoints>* R, Offsets* o) {
    for (int j = 0; j < kNumJoints; ++j)
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) (*R)[j](r, c) = u(3 + 9 * j + 3 * r + c);
    for (int j = 0; j < kNumJoints; ++j) o->row(j) = u.segment<3>(3 + 9 * kNumJoints + 3 * j).transpose();
  };
  auto loss = [&](const Eigen::VectorXd& u) {
    std::array<Mat3, kNumJoints> R;
    Offsets o;
    unpack(u, &R, &o);
    const FkResult fk = forward_kinematics(Vec3(u.head<3>()), R, o);
    return Eigen::VectorXd::Constant(1, (fk.positions.array() * weights.array()).sum());
  };
  const FkResult fk = forward_kinematics(trans, locals, offsets);
  JointPositions dp = weights;
  Vec3 dtrans;
  std::array<Mat3, kNumJoints> dlocals;
  Offsets doff;
  fk_backward_matrices(fk, offsets, dp, &dtrans, &dlocals, &doff);
  Eigen::VectorXd analytic(v.size());
  analytic.head<3>() = dtrans;
  for (int j = 0; j < kNumJoints; ++j)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) analytic(3 + 9 * j + 3 * r + c) = dlocals[j](r, c);
  doff.row(0).setZero();  // the pelvis row is unused
  for (int j = 0; j < kNumJoints; ++j) analytic.segment<3>(3 + 9 * kNumJoints + 3 * j) = doff.row(j).transpose();
  const Eigen::MatrixXd numeric = numeric_jacobian(loss, v);
  EXPECT_TRUE(matrices_near(analytic, Eigen::VectorXd(numeric.row(0).transpose()), 1e-6));
}

TEST(AxisAngle, GradientFromMatrixGradientMatchesFiniteDifferences) {
  std::mt19937 rng(7);
  for (double angle : {1e-4, 0.5, 2.5}) {
    const Vec3 w = random_axis_angle(rng, angle);
    const Mat3 G = random_matrix(rng, 3, 3);
    auto loss = [&](const Eigen::VectorXd& u) {
      return Eigen::VectorXd::Constant(1, (exp_so3(Vec3(u)).array() * G.array()).sum());
    };
    const Eigen::MatrixXd numeric = numeric_jacobian(loss, Eigen::VectorXd(w));
    EXPECT_TRUE(matrices_near(axis_angle_gradient(w, G), Vec3(numeric.row(0).transpose()), 1e-6)) << angle;
  }
}

// The whole objective: analytic gradient against central differences over every parameter, on
// two windows of real motion with noise, some joints missing, and the initialiser's motion moved
// off the truth so that every term is active.
void check_objective_gradient(bool interaction, bool keypoints = false) {
  MotionModel model(tiny(interaction), compute_normalization(walk()->set.all()));
  model.init(11);
  for (nn::Parameter* p : model.parameters())
    if (p->name.find(".out.") != std::string::npos) p->value *= 5.0f;
  const PosePrior prior = PosePrior::standard_normal();
  constexpr int T = 5;
  std::vector<RowMatrix> windows;
  std::vector<MotionClip> inits;
  for (int start : {40, 300}) {
    MotionClip c = slice(walk()->clip, start, start + T);
    RowMatrix obs = noisy(c.joints, 0.03, start);
    obs.block<1, 3>(2, 3 * kLeftWrist).setConstant(std::nan(""));
    windows.push_back(obs);
    c.offsets = prior.bone_directions();
    for (int j = 1; j < kNumJoints; ++j) c.offsets.row(j) *= walk()->clip.offsets.row(j).norm();
    update_joints(c);
    inits.push_back(c);
  }
  FitWeights w;
  w.motion_prior = 0.05;  // large enough to matter against the data term in this check
  w.initial_prior = 0.01;
  // Squared pixels are large: DESIGN.md's 2D weight keeps the value where float rounding in the
  // networks does not swamp the finite differences.
  if (keypoints) w.data = 1e-3;
  RolloutObjective objective(&model, prior, windows, w);
  if (keypoints) {
    // The windows seen by a camera 4 m away (world to camera: x right, y down, z forward), with
    // a keypoint missing, one at half weight and one far off (where Geman-McClure flattens).
    Camera cam;
    cam.K << 1000, 0, 640, 0, 1000, 360, 0, 0, 1;
    cam.R << 1, 0, 0, 0, 0, -1, 0, 1, 0;
    cam.t = Vec3(-0.5, 1.0, 4.0);
    std::vector<RowMatrix> points, weights;
    for (const RowMatrix& win : windows) {
      RowMatrix uv(T, 44), wt = RowMatrix::Ones(T, 22);
      for (int t = 0; t < T; ++t)
        for (int j = 0; j < kNumJoints; ++j) {
          const Vec3 p = win.block<1, 3>(t, 3 * j).transpose();
          const Eigen::Vector2d q = std::isnan(p(0)) ? Eigen::Vector2d(640, 360) : cam.project(p);
          uv(t, 2 * j) = q(0);
          uv(t, 2 * j + 1) = q(1);
        }
      wt(1, kLeftKnee) = 0.0;
      wt(2, kRightElbow) = 0.5;
      uv(3, 2 * kHead) += 500.0;
      points.push_back(uv);
      weights.push_back(wt);
    }
    // The camera's tilt and height are parameters too (the last three).
    objective.set_keypoints(points, weights, cam, 100.0, true);
    ASSERT_EQ(objective.camera_parameters(), 3);
  }
  Eigen::VectorXd params = objective.initial_parameters(inits);
  std::mt19937 rng(13);
  std::normal_distribution<double> n(0.0, 0.05);
  for (Eigen::Index k = 0; k < params.size(); ++k) params(k) += n(rng);

  Eigen::VectorXd analytic(params.size());
  const double value = objective.evaluate(params.data(), analytic.data());
  ASSERT_TRUE(std::isfinite(value));
  const FitTerms terms = objective.last_terms();
  EXPECT_GT(terms.contact_velocity, 0.0);
  EXPECT_GT(terms.bone_length, 0.0);
  if (interaction) {
    EXPECT_GT(terms.prior_consistency, 0.0);
  }
  double worst = 0.0;
  Eigen::Index where = -1;
  for (Eigen::Index k = 0; k < params.size(); ++k) {
    const double h = 2e-3, v = params(k);
    params(k) = v + h;
    const double up = objective.evaluate(params.data(), nullptr);
    params(k) = v - h;
    const double down = objective.evaluate(params.data(), nullptr);
    params(k) = v;
    const double numeric = (up - down) / (2 * h);
    const double err = std::abs(numeric - analytic(k)) / std::max(1.0, std::abs(numeric));
    if (err > worst) worst = err, where = k;
  }
  // The networks run in float: central differences of step 2e-3 agree to about 3e-3 (smaller
  // steps are noisier, larger ones less exact); a wrong term gives errors of order 1.
  // With pixels the value is larger and so is its float rounding: derivatives near 1 scatter by
  // up to 0.06 with the step (0.79 to 0.91 against an analytic 0.85) while those near 300 agree
  // to 1e-4; 0.05 still tells a wrong term apart.
  EXPECT_LT(worst, keypoints ? 5e-2 : 1e-2) << "parameter " << where << " of " << params.size() << " (per window "
                         << objective.parameters_per_window() << ")";
  if (keypoints) {
    EXPECT_GT(analytic.tail(3).cwiseAbs().minCoeff(), 1.0);  // the camera's tilt and height matter
  }
  // Only the first frames: later latents get no gradient.
  Eigen::VectorXd partial(params.size());
  objective.evaluate(params.data(), partial.data(), 3);
  const int P = objective.parameters_per_window();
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

}  // namespace
}  // namespace grammar
