// Training-data augmentation on real capture (CMU 01_01): mirroring is exact, sampled skeletons
// stay in their ranges and keep the walk on the floor with its feet planted, speed changes scale
// time, and an augmented training run is reproducible from its seed across a resume.
#include <gtest/gtest.h>

#include <filesystem>

#include "grammar/augment.h"
#include "grammar/errors.h"
#include "test_walk.h"

namespace grammar {
namespace {

using test::walk;

AugmentOptions all_on() {
  AugmentOptions o;
  o.mirror_probability = 0.5;
  o.skeleton_probability = 1.0;
  o.speed_probability = 0.5;
  return o;
}

double bone(const Offsets& o, int j) { return o.row(j).norm(); }

TEST(Augment, MirrorIsTheExactMirrorImageAndUndoesItself) {
  REQUIRE_WALK();
  const MotionClip& c = walk()->clip;
  const MotionClip m = mirror(c);
  // Joint j of the mirror is the partner of j in the original, x negated.
  const std::array<int, 4> left = {kLeftHip, kLeftAnkle, kLeftShoulder, kLeftWrist};
  const std::array<int, 4> right = {kRightHip, kRightAnkle, kRightShoulder, kRightWrist};
  for (int t = 0; t < c.num_frames(); t += 17)
    for (size_t k = 0; k < left.size(); ++k) {
      const int l = left[k], r = right[k];
      EXPECT_NEAR(m.joints(t, 3 * l), -c.joints(t, 3 * r), 1e-9);
      EXPECT_NEAR(m.joints(t, 3 * l + 1), c.joints(t, 3 * r + 1), 1e-9);
      EXPECT_NEAR(m.joints(t, 3 * l + 2), c.joints(t, 3 * r + 2), 1e-9);
    }
  const MotionClip back = mirror(m);
  EXPECT_LT((back.joints - c.joints).cwiseAbs().maxCoeff(), 1e-9);
  // The re-derived labels of the mirror are the original's with left and right swapped.
  // (Exact up to rounding at the thresholds: allow one label in a thousand to differ.)
  const ContactLabels swapped = mirror_contacts(walk()->contacts), relabelled = contact_labels(m);
  EXPECT_LE((swapped - relabelled).cwiseAbs().sum(), 1e-3 * swapped.size());
}

TEST(Augment, SampledSkeletonsStayInTheirRanges) {
  REQUIRE_WALK();
  const Offsets base = walk()->clip.offsets;
  AugmentOptions o = all_on();
  o.keep_leg_length = false;
  std::mt19937_64 rng(3);
  double shortest = 10, tallest = 0, min_neck = 10, max_neck = 0;
  for (int k = 0; k < 200; ++k) {
    const Offsets s = sample_skeleton(base, o, rng);
    const double h = skeleton_height(s);
    shortest = std::min(shortest, h);
    tallest = std::max(tallest, h);
    EXPECT_GE(h, o.stature_min - 1e-9);
    EXPECT_LE(h, o.stature_max + 1e-9);
    // A left bone and its right partner are scaled alike (the captured body is not symmetric).
    for (auto [l, r] : {std::pair{kLeftKnee, kRightKnee}, std::pair{kLeftElbow, kRightElbow}})
      EXPECT_NEAR(bone(s, l) / bone(s, r), bone(base, l) / bone(base, r), 1e-9);
    min_neck = std::min(min_neck, bone(s, kNeck) / h);
    max_neck = std::max(max_neck, bone(s, kNeck) / h);
  }
  // The draws cover the ranges, not one corner of them.
  EXPECT_LT(shortest, 1.5);
  EXPECT_GT(tallest, 1.95);
  EXPECT_GT(max_neck, 2.5 * min_neck) << "spine3's placement should vary the neck bone several-fold";
  std::mt19937_64 a(9), b(9);
  EXPECT_EQ(sample_skeleton(base, o, a), sample_skeleton(base, o, b));
  // By default the proportions vary and the leg length stays the base's.
  o.keep_leg_length = true;
  const Offsets kept = sample_skeleton(base, o, rng);
  EXPECT_NEAR(leg_length(kept), leg_length(base), 1e-9);
  EXPECT_GT((kept - base).norm(), 0.02);
}

TEST(Augment, ASampledBodyWalksOnTheFloorWithItsFeetPlanted) {
  REQUIRE_WALK();
  const MotionClip& c = walk()->clip;
  AugmentOptions o = all_on();
  std::mt19937_64 rng(4);
  for (int k = 0; k < 6; ++k) {
    const MotionClip s = with_skeleton(c, sample_skeleton(c.offsets, o, rng));
    EXPECT_NEAR(estimate_floor(s), 0.0, 1e-9);
    // A stance foot stays planted: the share of frames labelled in contact stays near the
    // original's (0.71 for the left toe here; the sampled bodies measured 0.66 to 0.70). Without
    // the per-frame root correction the feet skate and it fell to 0.56.
    const ContactLabels before = walk()->contacts, after = contact_labels(s);
    for (int col : {5, 6})
      EXPECT_NEAR(after.col(col).mean(), before.col(col).mean(), 0.12) << "skeleton " << k << " toe " << col;
  }
}

TEST(Augment, ChangingSpeedScalesTime) {
  REQUIRE_WALK();
  const MotionClip& c = walk()->clip;
  const MotionClip fast = change_speed(c, 1.25), slow = change_speed(c, 0.8);
  EXPECT_NEAR(fast.num_frames(), c.num_frames() / 1.25, 2);
  EXPECT_NEAR(slow.num_frames(), c.num_frames() / 0.8, 2);
  EXPECT_EQ(fast.fps, c.fps);
  // The pelvis covers the same path in less time.
  const double path = (c.trans.row(c.num_frames() - 1) - c.trans.row(0)).norm();
  EXPECT_NEAR((fast.trans.row(fast.num_frames() - 1) - fast.trans.row(0)).norm(), path, 0.05 * path);
  EXPECT_THROW(change_speed(c, 0.0), InvalidArgument);
}

TEST(Augment, OptionsOutOfRangeAreRefusedByName) {
  AugmentOptions o;
  o.stature_min = 2.5;  // above stature_max
  try {
    o.validate();
    FAIL() << "expected InvalidArgument";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("stature_max"), std::string::npos) << e.what();
  }
  o = AugmentOptions();
  o.mirror_probability = 1.5;
  EXPECT_THROW(o.validate(), InvalidArgument);
}

TEST(TrainingClips, WeightsSetCopiesPerEpochAndDrawsRepeatFromTheSeed) {
  REQUIRE_WALK();
  TrainingClips clips;
  clips.add(walk()->clip, walk()->contacts, 2.0);
  const AugmentOptions o = all_on();
  const TransitionSet a = clips.sample(o, 7), b = clips.sample(o, 7), c = clips.sample(o, 8);
  EXPECT_EQ(a.num_clips(), 2);
  EXPECT_EQ(a.all().x_next, b.all().x_next);
  EXPECT_NE(a.size() == c.size() ? (a.all().offsets - c.all().offsets).norm() : 1.0, 0.0);
  TrainingClips plain;
  plain.add(walk()->clip, walk()->contacts, 1.0);
  EXPECT_EQ(plain.sample(AugmentOptions(), 1).all().x_next, walk()->set.all().x_next);
  EXPECT_THROW(plain.add(walk()->clip, walk()->contacts, -1.0), InvalidArgument);
}

TEST(ConditioningNoise, MovesTheInputsByTheirPerFrameChangeAndKeepsRotationsRotations) {
  REQUIRE_WALK();
  Normalization n = compute_normalization(walk()->set.all());
  const Transitions clean = walk()->set.gather({10, 200, 400});
  Transitions noisy = clean;
  perturb_conditioning(&noisy, n, 0.5, 1);
  EXPECT_EQ(noisy.x_next, clean.x_next);  // the targets stay
  for (int b = 0; b < 3; ++b) {
    // Joints (x 207..272) move by at most the scale (0.5) times 5 standard deviations of their
    // per-frame change: a 5-sigma draw among these 198 is a 1-in-10,000 event, and the seed is fixed.
    const nn::Vector d = (noisy.x_prev.col(b) - clean.x_prev.col(b)).segment(207, 66);
    const nn::Vector unit = n.dx_std.segment(75, 66);
    EXPECT_LT((d.array().abs() / unit.array()).maxCoeff(), 0.5 * 5);
    // The root orientation (x 6..14) is still a rotation.
    Eigen::Matrix<nn::Scalar, 3, 3, Eigen::RowMajor> R;
    for (int k = 0; k < 9; ++k) R.data()[k] = noisy.x_prev(6 + k, b);
    EXPECT_LT((R * R.transpose() - decltype(R)::Identity()).norm(), 1e-5);
  }
  EXPECT_GT((noisy.x_prev - clean.x_prev).norm(), 0);
  EXPECT_GT((noisy.g_prev - clean.g_prev).norm(), 0);
  // The baseline's weight files hold no statistics of g: its g stays as it is.
  n.dg_std.resize(0);
  Transitions baseline = clean;
  perturb_conditioning(&baseline, n, 0.5, 1);
  EXPECT_EQ(baseline.g_prev, clean.g_prev);
}

TEST(Trainer, AnAugmentedRunResumedFromItsCheckpointRepeatsTheUninterruptedOne) {
  REQUIRE_WALK();
  TrainingClips clips;
  clips.add(walk()->clip, walk()->contacts, 1.5);
  TrainOptions o;
  o.epochs = 3;
  o.teacher_forcing_epochs = 1;
  o.scheduled_sampling_epochs = 1;
  o.batch_sequences = 8;
  o.windows_per_epoch = 32;
  o.validation_transitions = 100;
  o.augment = all_on();
  o.conditioning_noise = 1.0;
  o.seed = 3;
  MotionModel model(test::tiny(true), compute_normalization(walk()->set.all()));
  model.init(2);
  const std::string ckpt = (std::filesystem::temp_directory_path() / "grammar_test_aug_ckpt.grmw").string();
  test::expect_resuming_repeats_the_run(
      [&](const TrainOptions& options) { return Trainer(model, clips, walk()->set, options); }, o, ckpt);
  std::filesystem::remove(ckpt);
}

}  // namespace
}  // namespace grammar
