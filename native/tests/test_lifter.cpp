// The lifter in the shipped float build: its input encoding, its receptive field, its weight file's
// round trip and refusals, and a trainer that learns and resumes to the same step.
#include "grammar/lifter.h"

#include <filesystem>
#include <limits>

#include <unistd.h>

#include <gtest/gtest.h>

#include "grammar/errors.h"
#include "test_util.h"

namespace grammar {
namespace {

namespace fs = std::filesystem;

Mat3 intrinsics() {
  Mat3 K;
  K << 1000, 0, 960, 0, 800, 540, 0, 0, 1;
  return K;
}

TEST(LifterInput, EncodesOffsetsFromTheConfidenceWeightedCentre) {
  RowMatrix points = RowMatrix::Constant(1, 44, std::numeric_limits<double>::quiet_NaN());
  RowMatrix confidence = RowMatrix::Zero(1, 22);
  points.row(0).segment(0, 2) << 1060, 540;  // joint 0: (0.1, 0) normalised
  points.row(0).segment(2, 2) << 960, 620;   // joint 1: (0, 0.1)
  confidence(0, 0) = 1.0;
  confidence(0, 1) = 0.25;
  confidence(0, 2) = 0.9;  // no point: missing despite its confidence
  const nn::Matrix x = lifter_input(points, confidence, intrinsics());
  ASSERT_EQ(x.rows(), kLifterInputSize);
  ASSERT_EQ(x.cols(), 1);
  const double cx = 0.1 * 1.0 / 1.25, cy = 0.1 * 0.25 / 1.25;
  EXPECT_NEAR(x(88, 0), cx, 1e-6);
  EXPECT_NEAR(x(89, 0), cy, 1e-6);
  EXPECT_NEAR(x(0, 0), kLifterOffsetScale * (0.1 - cx), 1e-6);
  EXPECT_NEAR(x(1, 0), kLifterOffsetScale * (0.0 - cy), 1e-6);
  EXPECT_NEAR(x(2, 0), 1.0, 1e-6);
  EXPECT_EQ(x(3, 0), 0);
  EXPECT_NEAR(x(5, 0), kLifterOffsetScale * (0.1 - cy), 1e-6);
  EXPECT_NEAR(x(6, 0), 0.25, 1e-6);
  for (int r = 8; r < 12; ++r) EXPECT_EQ(x(r, 0), r == 11 ? 1 : 0) << "joint 2, row " << r;
}

TEST(LifterInput, RefusesWrongShapesAndFocalLengths) {
  const RowMatrix points = RowMatrix::Zero(3, 44), confidence = RowMatrix::Ones(3, 22);
  EXPECT_THROW(lifter_input(RowMatrix::Zero(3, 42), confidence, intrinsics()), InvalidArgument);
  EXPECT_THROW(lifter_input(points, RowMatrix::Ones(2, 22), intrinsics()), InvalidArgument);
  Mat3 K = intrinsics();
  K(1, 1) = 0;
  EXPECT_THROW(lifter_input(points, confidence, K), InvalidArgument);
}

// A frame's output depends on the frames within receptive_field() / 2 of it, and on no other.
TEST(Lifter, SeesExactlyItsReceptiveField) {
  Lifter lifter(LifterConfig{16, 3});
  lifter.init(1);
  ASSERT_EQ(lifter.receptive_field(), 81);
  std::mt19937 rng(2);
  const int T = 120, t = 60, reach = 40;
  const nn::Matrix input = test::random_normal(rng, kLifterInputSize, T);
  const nn::Matrix y = lifter.forward(input, T, nullptr);
  for (int s : {t - reach - 1, t + reach + 1, t - reach, t + reach}) {
    nn::Matrix changed = input;
    changed.col(s).array() += 1.0f;
    const double moved = (lifter.forward(changed, T, nullptr).col(t) - y.col(t)).norm();
    if (std::abs(s - t) > reach)
      EXPECT_EQ(moved, 0.0) << "frame " << s << " is outside the receptive field";
    else
      EXPECT_GT(moved, 1e-6) << "frame " << s << " is inside the receptive field";
  }
}

TEST(Lifter, LiftDecodesUnitUpAndProbabilities) {
  Lifter lifter(LifterConfig{8, 1});
  lifter.init(4);
  std::mt19937 rng(5);
  const LiftedTrack out = lifter.lift(test::random_normal(rng, kLifterInputSize, 7));
  ASSERT_EQ(out.joints.rows(), 7);
  EXPECT_EQ(out.joints.leftCols(3).norm(), 0.0);  // the root is the origin
  for (int t = 0; t < 7; ++t) EXPECT_NEAR(out.up.row(t).norm(), 1.0, 1e-9);
  EXPECT_TRUE((out.depth.array() > 0).all());
  EXPECT_TRUE((out.contacts.array() > 0).all() && (out.contacts.array() < 1).all());
  EXPECT_THROW(lifter.lift(nn::Matrix(kLifterInputSize, 0)), InvalidArgument);
}

std::string temp_path(const std::string& name) {
  return (fs::temp_directory_path() / (name + "_" + std::to_string(::getpid()) + ".grmw")).string();
}

TEST(LifterWeights, RoundTripGivesTheSameOutputs) {
  Lifter lifter(LifterConfig{12, 2});
  lifter.init(6);
  const std::string path = temp_path("lifter_roundtrip");
  write_weight_file(path, lifter.to_weight_file({{"seed", "6"}}));
  const WeightFile f = read_weight_file(path);
  EXPECT_EQ(f.meta("seed"), "6");
  const Lifter loaded = Lifter::from_weight_file(f, path);
  std::mt19937 rng(7);
  const nn::Matrix x = test::random_normal(rng, kLifterInputSize, 30);
  EXPECT_EQ((loaded.forward(x, 30, nullptr) - lifter.forward(x, 30, nullptr)).norm(), 0.0);
  fs::remove(path);
}

TEST(LifterWeights, RefusesOtherKindsKeysAndTensors) {
  Lifter lifter(LifterConfig{4, 1});
  const WeightFile good = lifter.to_weight_file();
  auto refused = [&](WeightFile f, const std::string& needle) {
    try {
      Lifter::from_weight_file(f, "bad.grmw");
    } catch (const FileError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("bad.grmw"), std::string::npos) << what;
      EXPECT_NE(what.find(needle), std::string::npos) << what;
      return;
    }
    ADD_FAILURE() << "accepted a file that should fail with '" << needle << "'";
  };
  WeightFile f = good;
  f.kind = "grammar-motion-model";
  refused(f, "kind 'grammar-motion-model'");
  f = good;
  f.metadata.erase(f.metadata.begin() + 1);  // channels
  refused(f, "missing architecture key 'channels'");
  f = good;
  f.metadata[2].second = "9";  // blocks
  refused(f, "'blocks': expected an integer in [0, 6], got '9'");
  f = good;
  f.metadata[1].second = "4096";  // would need 50 M weights
  refused(f, "the keys do not match the tensors");
  f = good;
  f.tensors.back().first = "lift.tail.bias";
  refused(f, "missing tensor 'lift.head.bias'");
  f = good;
  f.tensors.front().second.transposeInPlace();
  refused(f, "tensor 'lift.in.weight': expected 4 x 270, got 270 x 4");
  f = good;
  f.tensors.pop_back();
  refused(f, "need 1560 weights, but the file's tensors hold only 1484");
}

// A batch whose targets are a fixed linear function of the inputs: 60 updates cut the loss by
// more than half, and a run resumed from a checkpoint takes the same next step.
TEST(LifterTrainer, LearnsAndResumesToTheSameStep) {
  std::mt19937 rng(8);
  const int frames = 9, sequences = 4;
  const nn::Matrix input = test::random_normal(rng, kLifterInputSize, frames * sequences);
  const nn::Matrix map = test::random_normal(rng, kLifterOutputSize, kLifterInputSize, 0.05f);
  nn::Matrix target = map * input;
  for (int c = 0; c < target.cols(); ++c)
    for (int k = 0; k < kNumContactJoints; ++k) target(kLifterContactRow + k, c) = target(kLifterContactRow + k, c) > 0;
  Lifter lifter(LifterConfig{32, 1});
  lifter.init(9);
  LifterTrainer trainer(lifter, {});
  const double first = trainer.evaluate(input, target, frames).total;
  for (int k = 0; k < 60; ++k) trainer.step(input, target, frames);
  EXPECT_LT(trainer.evaluate(input, target, frames).total, 0.5 * first);

  const std::string path = temp_path("lifter_checkpoint");
  trainer.save_checkpoint(path, {{"epoch", "3"}});
  LifterTrainer resumed(Lifter(LifterConfig{32, 1}), {});
  const auto meta = resumed.resume(path);
  EXPECT_EQ(resumed.steps(), 60);
  EXPECT_NE(std::find(meta.begin(), meta.end(), std::pair<std::string, std::string>{"epoch", "3"}), meta.end());
  trainer.step(input, target, frames);
  resumed.step(input, target, frames);
  EXPECT_EQ(trainer.evaluate(input, target, frames).total, resumed.evaluate(input, target, frames).total);
  EXPECT_THROW(LifterTrainer(Lifter(LifterConfig{16, 1}), {}).resume(path), FileError);
  WeightFile f = read_weight_file(path);  // a checkpoint that lost a moment tensor
  f.tensors.pop_back();
  write_weight_file(path, f);
  EXPECT_THROW(LifterTrainer(Lifter(LifterConfig{32, 1}), {}).resume(path), FileError);
  fs::remove(path);
}

}  // namespace
}  // namespace grammar
