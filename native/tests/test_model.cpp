// The motion model on real capture (CMU 01_01 at 30 Hz): residual targets and their inverse,
// re-canonicalisation, the baseline's missing branch, the weight file round trip and its refusals,
// and the trainer (a tiny set it must fit, and resume = uninterrupted). The gradients of the
// training loss and of the fitter's decoder and prior passes are checked against finite
// differences in double, in gradcheck_model.cpp.
#include "grammar/model.h"

#include <filesystem>
#include <fstream>
#include <memory>

#include <gtest/gtest.h>

#include "grammar/errors.h"
#include "grammar/retarget.h"
#include "grammar/train.h"
#include "test_util.h"
#include "test_walk.h"

namespace grammar {
namespace {

using nn::Matrix;
using test::kCmu0101;
using test::tiny;
using test::walk;
using test::Walk;

TEST(Residuals, ApplyingTheTargetsGivesTheNextState) {
  REQUIRE_WALK();
  const Transitions t = walk()->set.gather({0, 40, 200});
  const Matrix x = apply_residuals(t.x_prev, residual_targets(t.x_prev, t.x_next));
  // States are float: 1e-5 is about 100 float ulps (1.2e-7) of values up to a few units, through
  // a log and an exp of each rotation.
  EXPECT_LT((x - t.x_next).cwiseAbs().maxCoeff(), 1e-5f);
}

TEST(Recanonicalize, TurnsAPredictionIntoTheNextStepsInput) {
  REQUIRE_WALK();
  // x_next of transition t is x_{t+1} in frame t; in its own frame it is x_prev of t + 1.
  const Transitions t = walk()->set.gather({10, 100, 300});
  const Transitions u = walk()->set.gather({11, 101, 301});
  Matrix x = t.x_next;
  std::vector<Mat3> yaw;
  std::vector<Vec3> origin;
  recanonicalize(&x, &yaw, &origin);
  // Float states of a walk a few metres long: 1e-4 is a few hundred float ulps of values up to
  // 5, after two frame changes.
  EXPECT_LT((x - u.x_prev).cwiseAbs().maxCoeff(), 1e-4f);
  // The frame change moves the pelvis back where it was in the previous frame (float rounding
  // of metre-sized values: 1e-5).
  for (int b = 0; b < 3; ++b) {
    const Vec3 back = yaw[b] * x.block<3, 1>(0, b).cast<double>() + origin[b];
    EXPECT_LT((back - t.x_next.block<3, 1>(0, b).cast<double>()).norm(), 1e-5);
  }
}

TEST(Normalization, StandardDeviationsAreFlooredAndFinite) {
  REQUIRE_WALK();
  const Normalization n = compute_normalization(walk()->set.all());
  EXPECT_EQ(n.x_mean.size(), kMotionStateSize);
  EXPECT_EQ(n.dx_std.size(), kResidualSize);
  EXPECT_GE(n.x_std.minCoeff(), 1e-2f);  // the floors compute_normalization applies (model.h)
  EXPECT_GE(n.dx_std.minCoeff(), 1e-4f);
  EXPECT_TRUE(n.g_std.allFinite());
  // The pelvis rises and falls about a centimetre per frame in a walk, not metres.
  EXPECT_LT(n.dx_std[2], 0.05f);  // 5 cm per frame would be 1.5 m/s up and down
}

TEST(MotionModel, TheBaselineHasNoInteractionBranch) {
  REQUIRE_WALK();
  const Normalization n = compute_normalization(walk()->set.all());
  MotionModel grammar_model(tiny(true), n), humor(tiny(false), n);
  EXPECT_LT(humor.parameter_count(), grammar_model.parameter_count());
  EXPECT_EQ(humor.latent_size(), 4);
  EXPECT_THROW(humor.prior_interaction(Matrix::Zero(44, 1)), std::invalid_argument);
  humor.init(1);
  const Transitions t = walk()->set.gather({7});
  const Prediction p = humor.decode(Matrix::Zero(4, 1), t.x_prev, Matrix());
  for (int j = 0; j < kNumJoints; ++j) EXPECT_EQ(p.g(2 * j, 0), p.x(207 + 3 * j + 2, 0));  // heights
  const LossTerms l = humor.evaluate(t, LossWeights());
  EXPECT_EQ(l.reconstruction_g, 0.0);
  EXPECT_EQ(l.kl_interaction, 0.0);
}

TEST(MotionModel, WeightFileRoundTripGivesTheSameOutputs) {
  REQUIRE_WALK();
  MotionModel model(tiny(true), compute_normalization(walk()->set.all()));
  model.init(4);
  const std::string path = (std::filesystem::temp_directory_path() / "grammar_test_model.grmw").string();
  write_weight_file(path, model.to_weight_file({{"note", "test"}}));
  const WeightFile f = read_weight_file(path);
  EXPECT_EQ(f.meta("note"), "test");
  const MotionModel loaded = MotionModel::from_weight_file(f, path);
  const Transitions t = walk()->set.gather({3, 30});
  const Matrix z = Matrix::Constant(model.latent_size(), 2, 0.3f);
  EXPECT_EQ(model.decode(z, t.x_prev, t.g_prev).x, loaded.decode(z, t.x_prev, t.g_prev).x);
  EXPECT_EQ(model.prior_interaction(t.g_prev).mean, loaded.prior_interaction(t.g_prev).mean);
  std::filesystem::remove(path);
}

TEST(MotionModel, RefusesWeightFilesThatDoNotFit) {
  REQUIRE_WALK();
  MotionModel model(tiny(true), compute_normalization(walk()->set.all()));
  const WeightFile good = model.to_weight_file({});
  auto message = [](const WeightFile& f) {
    try {
      MotionModel::from_weight_file(f, "m.grmw");
    } catch (const FileError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  WeightFile kind = good;
  kind.kind = "something-else";
  EXPECT_NE(message(kind).find("kind 'something-else'"), std::string::npos);
  WeightFile missing = good;
  missing.tensors.pop_back();
  EXPECT_NE(message(missing).find("missing tensor 'decoder.out.bias'"), std::string::npos);
  WeightFile shape = good;
  shape.tensors.back().second = Matrix::Zero(3, 1);
  EXPECT_NE(message(shape).find("expected"), std::string::npos);
  WeightFile arch = good;
  for (auto& kv : arch.metadata)
    if (kv.first == "hidden") kv.second = "lots";
  EXPECT_NE(message(arch).find("'hidden'"), std::string::npos);
  // Architecture keys within their ranges that ask for far more weights than the file holds
  // (8192 wide, 64 deep: 17 GB) are refused before anything is allocated (it was std::bad_alloc).
  WeightFile huge = good;
  for (auto& kv : huge.metadata) {
    if (kv.first == "hidden") kv.second = "8192";
    if (kv.first == "depth") kv.second = "64";
  }
  const std::string huge_message = message(huge);
  for (const char* part : {"m.grmw", "hidden 8192", "depth 64", "do not match the tensors"})
    EXPECT_NE(huge_message.find(part), std::string::npos) << part << " not in: " << huge_message;
}

TrainOptions short_run() {
  TrainOptions o;
  o.epochs = 3;
  o.teacher_forcing_epochs = 1;
  o.scheduled_sampling_epochs = 1;
  o.rollout_steps = 10;
  o.batch_sequences = 8;
  o.windows_per_epoch = 64;
  o.kl_anneal_epochs = 2;
  o.validation_transitions = 200;
  o.seed = 5;
  return o;
}

TEST(Trainer, FitsAShortClipAndKeepsTheBest) {
  REQUIRE_WALK();
  MotionModel model(tiny(true), compute_normalization(walk()->set.all()));
  model.init(1);
  TrainOptions o = short_run();
  o.epochs = 6;
  o.windows_per_epoch = 512;
  o.best_path = (std::filesystem::temp_directory_path() / "grammar_test_best.grmw").string();
  Trainer trainer(std::move(model), walk()->set, walk()->set, o);
  const double before = trainer.validate().total;
  int calls = 0;
  const std::vector<EpochReport> reports = trainer.run([&](const TrainProgress& p) {
    ++calls;
    EXPECT_GE(p.eta, 0.0);
    return true;
  });
  ASSERT_EQ(reports.size(), 6u);
  EXPECT_EQ(calls, 6 * 64);
  EXPECT_EQ(reports[0].sampling_probability, 0.0);
  EXPECT_EQ(reports[2].sampling_probability, 1.0);
  // Six epochs on the walk itself must cut the loss well below its start; a trainer that does
  // not learn (a wrong gradient, a step that does nothing) stays near 1x.
  EXPECT_LT(reports.back().validation.total, 0.6 * before) << "before " << before;
  const MotionModel best = MotionModel::from_weight_file(read_weight_file(o.best_path), o.best_path);
  EXPECT_EQ(best.config().hidden, 16);
  std::filesystem::remove(o.best_path);
}

TEST(Trainer, ResumingFromACheckpointRepeatsTheUninterruptedRun) {
  REQUIRE_WALK();
  const Normalization n = compute_normalization(walk()->set.all());
  const std::string ckpt = (std::filesystem::temp_directory_path() / "grammar_test_ckpt.grmw").string();
  TrainOptions o = short_run();
  MotionModel a(tiny(true), n);
  a.init(2);
  test::expect_resuming_repeats_the_run(
      [&](const TrainOptions& options) { return Trainer(a, walk()->set, walk()->set, options); }, o, ckpt);
  std::filesystem::remove(ckpt);
}

}  // namespace
}  // namespace grammar
