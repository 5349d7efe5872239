// The initialisers' internal least-squares terms (native/src): the pose prior split into row
// blocks against PosePrior::cost, on the shipped prior; one joint's analytic costs against
// autodiff and finite differences.
#include <algorithm>
#include <array>
#include <random>

#include <gtest/gtest.h>

#include "../src/joint_costs.h"
#include "../src/pose_prior_rows.h"
#include "grammar/weights.h"

namespace grammar {
namespace {

using init_terms::FramePosePriors;
using init_terms::JointCost;

const std::string kPosePrior = GRAMMAR_MODELS "/pose_prior.grmw";

const PosePrior& shipped_prior() {
  static const PosePrior prior = PosePrior::from_weight_file(read_weight_file(kPosePrior), kPosePrior);
  return prior;
}

// Poses a little off the components' means, one for each distinct nearest component.
std::vector<Eigen::VectorXd> poses_of_distinct_components(const PosePrior& prior) {
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 0.01);
  std::vector<Eigen::VectorXd> poses;
  std::vector<int> seen;
  for (int k = 0; k < prior.components(); ++k) {
    Eigen::VectorXd x = prior.mean(k);
    for (int i = 0; i < x.size(); ++i) x(i) += noise(rng);
    if (std::find(seen.begin(), seen.end(), prior.nearest(x)) != seen.end()) continue;
    seen.push_back(prior.nearest(x));
    poses.push_back(x);
  }
  return poses;
}

// The problem's cost and gradient against weight * (PosePrior::cost - min log_norm) per frame.
void expect_prior_cost(ceres::Problem* problem, const PosePrior& prior, double weight,
                       const std::vector<Eigen::VectorXd>& frames) {
  double cost = 0.0;
  std::vector<double> gradient;
  ASSERT_TRUE(problem->Evaluate(ceres::Problem::EvaluateOptions(), &cost, nullptr, &gradient, nullptr));
  double expected = 0.0;
  Eigen::VectorXd expected_gradient(63 * frames.size());
  for (size_t f = 0; f < frames.size(); ++f) {
    Eigen::VectorXd g;
    expected += weight * (prior.cost(frames[f], &g) - prior.min_log_norm());
    expected_gradient.segment(63 * f, 63) = weight * g;
  }
  // The same sums of squares in another order: rounding, some 1e-15 of the cost, whatever the CPU.
  EXPECT_NEAR(cost, expected, 1e-9 * expected);
  ASSERT_EQ(gradient.size(), static_cast<size_t>(expected_gradient.size()));
  for (int i = 0; i < expected_gradient.size(); ++i)
    EXPECT_NEAR(gradient[i], expected_gradient(i), 1e-9 * expected_gradient.norm()) << "coordinate " << i;
}

TEST(PosePriorRows, SumToThePriorsCostAndGradientWhicheverComponentIsNearest) {
  const PosePrior& prior = shipped_prior();
  const std::vector<Eigen::VectorXd> poses = poses_of_distinct_components(prior);
  ASSERT_GE(poses.size(), 3u);
  std::vector<Eigen::VectorXd> frames = {poses[0], poses[1]};
  const double weight = 2.5;
  FramePosePriors priors(prior, weight);
  ceres::Problem problem(priors.problem_options());
  for (Eigen::VectorXd& x : frames) priors.add(&problem, x.data());
  expect_prior_cost(&problem, prior, weight, frames);

  // Each frame's nearest component is picked anew at a new point.
  frames[0] = poses[2];
  frames[1] = poses[0];
  expect_prior_cost(&problem, prior, weight, frames);
}

TEST(PosePriorRows, ASolveEndsAtThePriorsCostOfWhereItEnds) {
  // Through ceres::Solve (trial points, rejected steps): the final cost is the prior's at the
  // final poses, and lower than at the start.
  const PosePrior& prior = shipped_prior();
  std::vector<Eigen::VectorXd> frames = poses_of_distinct_components(prior);
  for (Eigen::VectorXd& x : frames) x = 0.5 * (x + frames.front()) + Eigen::VectorXd::Constant(63, 0.3);
  const std::vector<Eigen::VectorXd> start = frames;
  FramePosePriors priors(prior, 1.0);
  ceres::Problem problem(priors.problem_options());
  for (Eigen::VectorXd& x : frames) priors.add(&problem, x.data());
  ceres::Solver::Options options;
  options.max_num_iterations = 5;
  options.num_threads = 2;
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  ASSERT_TRUE(summary.IsSolutionUsable()) << summary.BriefReport();
  double at_end = 0.0, at_start = 0.0;
  for (size_t f = 0; f < frames.size(); ++f) {
    at_end += prior.cost(frames[f]) - prior.min_log_norm();
    at_start += prior.cost(start[f]) - prior.min_log_norm();
  }
  EXPECT_NEAR(summary.final_cost, at_end, 1e-9 * at_start);  // rounding, as above
  EXPECT_LT(at_end, 0.5 * at_start);  // Gauss-Newton on near-quadratic costs: far below half in 5 steps
}

TEST(PosePriorRows, RefuseToEvaluateBeforeTheCallbackPickedAComponent) {
  const PosePrior& prior = shipped_prior();
  Eigen::VectorXd x = prior.mean(0);
  FramePosePriors priors(prior, 1.0);
  ceres::Problem problem(priors.problem_options());
  priors.add(&problem, x.data());
  std::vector<ceres::ResidualBlockId> blocks;
  problem.GetResidualBlocks(&blocks);
  double residuals[4];
  EXPECT_FALSE(problem.EvaluateResidualBlockAssumingParametersUnchanged(blocks[0], false, nullptr, residuals, nullptr));
}

TEST(PosePriorRows, EachRowBlockReadsOnlyTheRotationsItsRowsDependOn) {
  // The whitening is triangular, so the Jacobian holds about half of the 63 x 63 entries a
  // single block on all 21 rotations would.
  const PosePrior& prior = shipped_prior();
  Eigen::VectorXd x = prior.mean(0);
  FramePosePriors priors(prior, 1.0);
  ceres::Problem problem(priors.problem_options());
  priors.add(&problem, x.data());
  EXPECT_EQ(problem.NumResidualBlocks(), 21);
  EXPECT_EQ(problem.NumResiduals(), 64);
  ceres::CRSMatrix jacobian;
  ASSERT_TRUE(problem.Evaluate(ceres::Problem::EvaluateOptions(), nullptr, nullptr, nullptr, &jacobian));
  EXPECT_EQ(jacobian.num_cols, 63);
  EXPECT_EQ(jacobian.values.size(), 9u * (21 * 22 / 2) + 3u);  // 231 blocks of 3 x 3, the constant's row
}

// A frame's blocks at random, with rotations up to 2.5 rad, one of them all but zero; the skeleton
// is the template's.
struct RandomFrame {
  init_terms::FramePose pose;
  double bones[init_terms::kBones];
  explicit RandomFrame(unsigned seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(-1.4, 1.4);
    for (double& x : pose.trans) x = u(rng);
    pose.trans[2] += 4.0;  // in front of the camera
    for (double& x : pose.root) x = u(rng);
    for (double& x : pose.body) x = u(rng);
    for (int k = 0; k < 3; ++k) pose.body[3 * 4 + k] = 1e-10 * (k + 1);
    init_terms::to_bones(template_offsets(), bones);
  }
};

// chain_position on Jets, for autodiff's derivatives.
struct ChainPositionFunctor {
  int joint;
  std::vector<int> chain;
  const double* bones;
  template <typename T>
  bool operator()(T const* const* blocks, T* p) const {
    init_terms::chain_position(blocks, chain, bones, joint, p);
    return true;
  }
};

TEST(JointCosts, ChainDerivativesMatchAutodiffForEveryJoint) {
  for (unsigned seed = 1; seed <= 3; ++seed) {
    RandomFrame f(seed);
    for (int j = 0; j < kNumJoints; ++j) {
      const std::vector<int> chain = init_terms::ancestors(j);
      std::vector<double*> blocks = init_terms::chain_blocks(f.pose, chain);
      std::array<Mat3, kNumJoints + 1> analytic;
      const Vec3 p = init_terms::chain_position_jacobian(blocks.data(), chain, f.bones, j, analytic.data());
      auto* autodiff = init_terms::dynamic_cost(new ChainPositionFunctor{j, chain, f.bones},
                                                static_cast<int>(blocks.size()), 3);
      std::vector<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> expected(blocks.size());
      std::vector<double*> jacobians;
      for (auto& J : expected) jacobians.push_back(J.data());
      Vec3 q;
      ASSERT_TRUE(autodiff->Evaluate(blocks.data(), q.data(), jacobians.data()));
      delete autodiff;
      EXPECT_LT((p - q).norm(), 1e-12) << kJointNames[j];  // two Rodrigues' formulas: rounding on metres
      // Ceres's rotation takes I + hat(w) under 1.5e-8 rad, whose derivative is off by O(|w|)
      // at the all-but-zero rotation: 1e-9, where ours is exact.
      for (size_t b = 0; b < blocks.size(); ++b)
        EXPECT_LT((analytic[b] - expected[b]).norm(), 1e-9) << kJointNames[j] << ", block " << b << ", seed " << seed;
    }
  }
}

// The cost's Jacobians against central differences (step 1e-6), to 1e-6 of the largest entry.
void expect_derivatives_hold(const ceres::CostFunction& cost, const std::vector<double*>& blocks) {
  const int n = cost.num_residuals();
  const std::vector<int32_t>& sizes = cost.parameter_block_sizes();
  ASSERT_EQ(sizes.size(), blocks.size());
  std::vector<std::vector<double>> jacobians;
  std::vector<double*> pointers;
  for (int32_t size : sizes) jacobians.emplace_back(size * n);
  for (auto& J : jacobians) pointers.push_back(J.data());
  std::vector<double> r(n), plus(n), minus(n);
  ASSERT_TRUE(cost.Evaluate(blocks.data(), r.data(), pointers.data()));
  double largest = 0.0;
  for (const auto& J : jacobians)
    for (double x : J) largest = std::max(largest, std::abs(x));
  const double h = 1e-6;
  for (size_t b = 0; b < blocks.size(); ++b)
    for (int c = 0; c < sizes[b]; ++c) {
      const double x = blocks[b][c];
      blocks[b][c] = x + h;
      ASSERT_TRUE(cost.Evaluate(blocks.data(), plus.data(), nullptr));
      blocks[b][c] = x - h;
      ASSERT_TRUE(cost.Evaluate(blocks.data(), minus.data(), nullptr));
      blocks[b][c] = x;
      for (int i = 0; i < n; ++i)
        EXPECT_NEAR(jacobians[b][sizes[b] * i + c], (plus[i] - minus[i]) / (2 * h), 1e-6 * largest)
            << "block " << b << ", coordinate " << c << ", residual " << i;
    }
}

TEST(JointCosts, ReprojectionAndPelvisOffsetDerivativesHold) {
  RandomFrame f(11);
  RandomFrame behind(13);  // behind the lens: its depths are held at 5 cm
  behind.pose.trans[2] = -6.0;
  for (int j : {kPelvis, kLeftKnee, kHead, kRightWrist}) {
    const std::vector<int> chain = init_terms::ancestors(j);
    const std::vector<double*> blocks = init_terms::chain_blocks(f.pose, chain);
    expect_derivatives_hold(JointCost<init_terms::Reprojection>({1400, 1300, 960, 540, 900, 500}, j, chain, f.bones),
                            blocks);
    expect_derivatives_hold(JointCost<init_terms::Reprojection>({1400, 1300, 960, 540, 900, 500}, j, chain, f.bones),
                            init_terms::chain_blocks(behind.pose, chain));
    expect_derivatives_hold(JointCost<init_terms::PelvisOffset>({Vec3(0.1, -0.2, 0.3), 700.0}, j, chain, f.bones),
                            blocks);
  }
}

TEST(JointCosts, PositionDerivativesHoldWithTheSkeletonVariable) {
  RandomFrame f(12);
  for (int j : {kPelvis, kRightFoot, kLeftWrist}) {
    const std::vector<int> chain = init_terms::ancestors(j);
    std::vector<double*> blocks = init_terms::chain_blocks(f.pose, chain);
    const JointCost<init_terms::JointPosition> constant({Vec3(0.2, 0.1, 3.0), 50.0}, j, chain, f.bones);
    expect_derivatives_hold(constant, blocks);
    blocks.push_back(f.bones);
    const JointCost<init_terms::JointPosition> variable({Vec3(0.2, 0.1, 3.0), 50.0}, j, chain, f.bones,
                                                        init_terms::Skeleton::kVariable);
    expect_derivatives_hold(variable, blocks);
  }
}

}  // namespace
}  // namespace grammar
