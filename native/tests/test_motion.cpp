// Tests of motion.h: anti-aliased resampling of clips and signals, T-pose trimming, slicing, the
// floor estimate, contact labels and joint velocities, on clips made by hand with known motion.
//
// Everything is double. Tolerances: 0.0 for values copied through; 1e-15 .. 1e-12 for double
// rounding (2.2e-16) of metre-sized values after a filter or a few rotations; 1e-9 for
// velocities (differences times the frame rate) and angles from acos near 0, which amplify that
// rounding up to 1e4 times. The filter's bounds come from its Gaussian's gain, worked out beside
// each (theory, then a margin of about 1.5x); the floor's 2 mm is the toes' resting jitter of
// +-1.5 mm (walking_toes) plus margin, 4 mm for a single frame's toe (jitter plus the
// estimate's own 2 mm).
#include "grammar/motion.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "grammar/errors.h"
#include "test_clips.h"
#include "test_util.h"

namespace grammar {
namespace {

using test::kPi;
using test::make_clip;
using test::matrices_near;


// Angle of the rotation between two rotation matrices.
double angle_between(const Mat3& a, const Mat3& b) { return log_so3(a.transpose() * b).norm(); }

Mat3 joint_matrix(const MotionClip& clip, int t, int j) {
  return exp_so3(clip.rotations.block<1, 3>(t, 3 * j).transpose());
}


// The template body standing still at the origin, pelvis 0.95 m up.
MotionClip standing_clip(int frames, double fps) {
  return make_clip(frames, fps, [](double) { return Vec3(0, 0, 0.95); }, [](int, double) { return Mat3::Identity(); });
}

// Sets joint j of frame t.
void set_joint(MotionClip& clip, int t, int j, const Vec3& p) { clip.joints.block<1, 3>(t, 3 * j) = p.transpose(); }

// ---------------------------------------------------------------------------------------------
// resample

// 120 Hz test motion. x: a 1 Hz swing plus a 25 Hz component above the 15 Hz Nyquist frequency of
// 30 Hz; y: a slow 0.7 Hz swing; z: constant. Root yaw oscillates about pi, so its axis-angle
// flips sign (only quaternions interpolate that sanely); the left knee swings about x.
constexpr double kLowAmp = 0.3, kHighAmp = 0.1, kHighHz = 25.0;
double low_x(double s) { return kLowAmp * std::sin(2 * kPi * 1.0 * s); }
double high_x(double s) { return kHighAmp * std::sin(2 * kPi * kHighHz * s + 0.7); }
double slow_y(double s) { return 0.2 * std::cos(2 * kPi * 0.7 * s); }
double root_yaw(double s) { return kPi + 0.4 * std::sin(2 * kPi * 0.5 * s); }
double knee_angle(double s) { return 0.8 + 0.3 * std::sin(2 * kPi * 0.8 * s); }

Mat3 test_rotation(int j, double s) {
  if (j == kPelvis) return rot_z(root_yaw(s));
  if (j == kLeftKnee) return rot_x(knee_angle(s));
  if (j == kRightShoulder) return rot_y(0.5) * rot_x(0.2 * std::sin(2 * kPi * 0.3 * s));
  return Mat3::Identity();
}

MotionClip test_motion(int frames) {
  return make_clip(
      frames, 120.0, [](double s) { return Vec3(low_x(s) + high_x(s), slow_y(s), 0.9); }, test_rotation);
}

TEST(Resample, FrameCountCoversTheDuration) {
  for (int frames : {299, 300, 301, 2, 1}) {
    const MotionClip clip = test_motion(frames);
    const double duration = (frames - 1) / 120.0;
    const MotionClip out = resample(clip, 30.0);
    EXPECT_EQ(out.num_frames(), static_cast<int>(std::floor(duration * 30.0 + 1e-9)) + 1) << frames;
    EXPECT_EQ(out.rotations.rows(), out.num_frames());
    EXPECT_EQ(out.joints.rows(), out.num_frames());
    EXPECT_EQ(out.rotations.cols(), 3 * kNumJoints);
    EXPECT_EQ(out.joints.cols(), 3 * kNumJoints);
    EXPECT_DOUBLE_EQ(out.fps, 30.0);
    EXPECT_EQ(out.offsets, clip.offsets);
  }
  // 299 frames: 298 / 120 s = 2.483 s, so 74 whole steps of 1/30 s and 75 frames.
  EXPECT_EQ(resample(test_motion(299), 30.0).num_frames(), 75);
  EXPECT_EQ(resample(test_motion(301), 30.0).num_frames(), 76);
}

// Output frames whose filter window lies entirely inside the clip (sigma = 2 input frames,
// radius 6): at the ends the renormalised one-sided kernel biases a sloped signal.
bool interior(int k, int frames) { return 4 * k >= 8 && 4 * k <= frames - 1 - 8; }

TEST(Resample, KeepsLowFrequenciesAndFiltersAliasing) {
  const int frames = 299;
  const MotionClip clip = test_motion(frames);
  const MotionClip out = resample(clip, 30.0);
  ASSERT_EQ(out.num_frames(), 75);

  // Gain of the Gaussian (sigma = 0.5 * 4 input frames = 1/60 s) at f Hz.
  auto gain = [](double f) { return std::exp(-0.5 * std::pow(2 * kPi * f / 60.0, 2)); };
  ASSERT_GT(gain(1.0), 0.99);
  ASSERT_LT(gain(kHighHz), 0.035);

  double worst_low = 0, worst_alias = 0, worst_naive = 0;
  int checked = 0;
  for (int k = 0; k < out.num_frames(); ++k) {
    const double s = k / 30.0;
    // A constant stays exactly constant, ends included (the kernel is renormalised there).
    EXPECT_NEAR(out.trans(k, 2), 0.9, 1e-12) << k;
    if (!interior(k, frames)) continue;
    ++checked;
    // y is a pure 0.7 Hz swing: gain 0.9973, so 0.5 mm on 0.2 m.
    worst_low = std::max(worst_low, std::abs(out.trans(k, 1) - slow_y(s)));
    // x less its (slightly attenuated) 1 Hz part: what is left of the 25 Hz part.
    worst_alias = std::max(worst_alias, std::abs(out.trans(k, 0) - gain(1.0) * low_x(s)));
    // Naive frame dropping keeps every 4th frame: the 25 Hz part folds down to 5 Hz unattenuated.
    worst_naive = std::max(worst_naive, std::abs(clip.trans(4 * k, 0) - low_x(s)));
  }
  ASSERT_GT(checked, 60);
  EXPECT_LT(worst_low, 1e-3);
  EXPECT_LT(worst_alias, 0.05 * kHighAmp);   // theory: 3.3% of the amplitude
  EXPECT_GT(worst_naive, 0.6 * kHighAmp);    // dropping frames: all of it, at 5 Hz
}

TEST(Resample, HighFrequencyAloneIsStronglyAttenuated) {
  // A pure 25 Hz tone (x) and a 30 Hz tone (y): both above the new Nyquist frequency.
  const MotionClip clip = make_clip(
      241, 120.0,
      [](double s) { return Vec3(high_x(s), 0.1 * std::cos(2 * kPi * 30.0 * s), 1.0); },
      [](int, double) { return Mat3::Identity(); });
  const MotionClip out = resample(clip, 30.0);
  double peak_x = 0, peak_y = 0;
  for (int k = 0; k < out.num_frames(); ++k) {
    if (!interior(k, clip.num_frames())) continue;
    peak_x = std::max(peak_x, std::abs(out.trans(k, 0)));
    peak_y = std::max(peak_y, std::abs(out.trans(k, 1)));
  }
  EXPECT_LT(peak_x, 0.05 * kHighAmp);  // theory: 3.2%
  EXPECT_LT(peak_y, 0.002);            // theory: 0.72% of 0.1
  // Without the filter (sigma_factor 0) the 30 Hz cosine sampled at 30 Hz is a constant 0.1.
  ResampleOptions unfiltered;
  unfiltered.sigma_factor = 0.0;
  const MotionClip dropped = resample(clip, 30.0, unfiltered);
  for (int k = 0; k < dropped.num_frames(); ++k) EXPECT_NEAR(dropped.trans(k, 1), 0.1, 1e-9) << k;
}

TEST(Resample, RotationsStayValidAndClose) {
  const int frames = 299;
  const MotionClip clip = test_motion(frames);
  // The root's axis-angle really flips sign around yaw = pi in the input.
  double min_z = 1, max_z = -1;
  for (int t = 0; t < frames; ++t) {
    min_z = std::min(min_z, clip.rotations(t, 2));
    max_z = std::max(max_z, clip.rotations(t, 2));
  }
  ASSERT_LT(min_z, -2.5);
  ASSERT_GT(max_z, 2.5);

  const MotionClip out = resample(clip, 30.0);
  for (int k = 0; k < out.num_frames(); ++k) {
    const double s = k / 30.0;
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 aa = out.rotations.block<1, 3>(k, 3 * j).transpose();
      ASSERT_TRUE(aa.allFinite()) << k << " " << j;
      EXPECT_LE(aa.norm(), kPi + 1e-9);
      const Mat3 R = exp_so3(aa);
      EXPECT_LT((R.transpose() * R - Mat3::Identity()).norm(), 1e-12);
      EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
      // Slow rotations: within 5 mrad away from the ends (theory < 1.1 mrad), 50 mrad at the ends.
      const double err = angle_between(R, test_rotation(j, s));
      EXPECT_LT(err, interior(k, frames) ? 5e-3 : 5e-2) << kJointNames[j] << " frame " << k;
    }
  }
  // Joints are FK of the resampled pose.
  for (int k = 0; k < out.num_frames(); ++k) {
    const FkResult fk = forward_kinematics(out.trans.row(k).transpose(), out.rotation(k), out.offsets);
    EXPECT_TRUE(matrices_near(out.joint_positions(k), fk.positions, 1e-12));
  }
}

TEST(Resample, SameRateReturnsTheSameClip) {
  const MotionClip clip = test_motion(97);
  const MotionClip out = resample(clip, 120.0);
  ASSERT_EQ(out.num_frames(), clip.num_frames());
  EXPECT_DOUBLE_EQ(out.fps, 120.0);
  EXPECT_EQ(out.offsets, clip.offsets);
  EXPECT_TRUE(matrices_near(out.trans, clip.trans, 1e-14));
  EXPECT_TRUE(matrices_near(out.joints, clip.joints, 1e-12));
  for (int t = 0; t < clip.num_frames(); ++t)
    for (int j = 0; j < kNumJoints; ++j)
      EXPECT_LT(angle_between(joint_matrix(out, t, j), joint_matrix(clip, t, j)), 1e-9) << t << " " << j;
}

TEST(Resample, UpsamplingInterpolatesWithoutFiltering) {
  const MotionClip clip = test_motion(61);
  const MotionClip out = resample(clip, 240.0);
  ASSERT_EQ(out.num_frames(), 2 * (clip.num_frames() - 1) + 1);
  for (int k = 0; k < out.num_frames(); ++k) {
    const int i = k / 2;
    const Eigen::RowVector3d expected =
        k % 2 == 0 ? Eigen::RowVector3d(clip.trans.row(i)) : Eigen::RowVector3d(0.5 * (clip.trans.row(i) + clip.trans.row(i + 1)));
    EXPECT_LT((out.trans.row(k) - expected).norm(), 1e-12) << k;
  }
  for (int t = 0; t < clip.num_frames(); ++t)
    EXPECT_LT(angle_between(joint_matrix(out, 2 * t, kLeftKnee), joint_matrix(clip, t, kLeftKnee)), 1e-9);
}

TEST(Resample, RejectsBadRates) {
  const MotionClip clip = test_motion(10);
  EXPECT_THROW(resample(clip, 0.0), InvalidArgument);
  EXPECT_THROW(resample(clip, -30.0), InvalidArgument);
  EXPECT_THROW(resample(clip, std::numeric_limits<double>::quiet_NaN()), InvalidArgument);
  MotionClip bad_rate = clip;
  bad_rate.fps = 0.0;
  EXPECT_THROW(resample(bad_rate, 30.0), InvalidArgument);
  MotionClip empty = clip;
  empty.trans.resize(0, 3);
  empty.rotations.resize(0, 3 * kNumJoints);
  empty.joints.resize(0, 3 * kNumJoints);
  EXPECT_THROW(resample(empty, 30.0), InvalidArgument);
}

// ---------------------------------------------------------------------------------------------
// resample_signal

TEST(ResampleSignal, ConstantsAndRampsSurviveDownsampling) {
  // 120 -> 30 Hz: a constant everywhere, a ramp away from the ends (the Gaussian is symmetric).
  const int frames = 121;
  RowMatrix x(frames, 2);
  for (int t = 0; t < frames; ++t) x.row(t) << 3.5, 2.0 + 0.01 * t;
  const RowMatrix y = resample_signal(x, 120.0, 30.0);
  ASSERT_EQ(y.rows(), 31);
  ASSERT_EQ(y.cols(), 2);
  for (int k = 0; k < y.rows(); ++k) {
    EXPECT_NEAR(y(k, 0), 3.5, 1e-12) << k;
    if (interior(k, frames)) {
      EXPECT_NEAR(y(k, 1), 2.0 + 0.01 * 4 * k, 1e-12) << k;
    }
  }
  // At the ends the one-sided window pulls the ramp inwards: a visible, bounded bias.
  EXPECT_GT(y(0, 1), 2.0 + 1e-4);
  EXPECT_LT(y(0, 1), 2.0 + 0.01 * 3);
}

TEST(ResampleSignal, NonIntegerRatio) {
  // 100 -> 30 Hz over 1 s: 31 samples at input frames k * 10 / 3.
  const int frames = 101;
  RowMatrix x(frames, 1);
  for (int t = 0; t < frames; ++t) x(t, 0) = -1.0 + 0.02 * t;
  const RowMatrix y = resample_signal(x, 100.0, 30.0);
  ASSERT_EQ(y.rows(), 31);
  for (int k = 0; k < y.rows(); ++k) {
    const double at = k * 10.0 / 3.0;
    if (at >= 6 && at <= frames - 1 - 6) {
      EXPECT_NEAR(y(k, 0), -1.0 + 0.02 * at, 1e-12) << k;
    }
  }
}

TEST(ResampleSignal, UpsamplingIsLinearInterpolation) {
  RowMatrix x(11, 3);
  std::mt19937 rng(7);
  x = test::random_matrix(rng, 11, 3);
  const RowMatrix y = resample_signal(x, 30.0, 90.0);
  ASSERT_EQ(y.rows(), 31);
  for (int k = 0; k < y.rows(); ++k) {
    const int i = k / 3;
    const double a = (k % 3) / 3.0;
    const Eigen::RowVectorXd expected = i + 1 < x.rows() ? Eigen::RowVectorXd((1 - a) * x.row(i) + a * x.row(i + 1))
                                                         : Eigen::RowVectorXd(x.row(i));
    EXPECT_LT((y.row(k) - expected).norm(), 1e-12) << k;
  }
  EXPECT_TRUE(matrices_near(resample_signal(x, 30.0, 30.0), x, 0.0));
}

TEST(ResampleSignal, ChannelsAreIndependentAndLinear) {
  std::mt19937 rng(11);
  const RowMatrix a = test::random_matrix(rng, 90, 1), b = test::random_matrix(rng, 90, 1);
  RowMatrix ab(90, 2);
  ab << a, b;
  const RowMatrix y = resample_signal(ab, 60.0, 25.0);
  EXPECT_TRUE(matrices_near(RowMatrix(y.col(0)), resample_signal(a, 60.0, 25.0), 1e-14));
  EXPECT_TRUE(matrices_near(RowMatrix(y.col(1)), resample_signal(b, 60.0, 25.0), 1e-14));
  const RowMatrix sum = a + 2.0 * b;
  EXPECT_TRUE(matrices_near(resample_signal(sum, 60.0, 25.0), RowMatrix(y.col(0) + 2.0 * y.col(1)), 1e-12));
}

TEST(ResampleSignal, SingleFrameAndErrors) {
  RowMatrix one(1, 2);
  one << 4, 5;
  EXPECT_TRUE(matrices_near(resample_signal(one, 120.0, 30.0), one, 0.0));
  EXPECT_THROW(resample_signal(one, 0.0, 30.0), InvalidArgument);
  EXPECT_THROW(resample_signal(one, 30.0, -1.0), InvalidArgument);
  EXPECT_THROW(resample_signal(one, std::numeric_limits<double>::quiet_NaN(), 30.0), InvalidArgument);
  EXPECT_THROW(resample_signal(RowMatrix(0, 2), 120.0, 30.0), InvalidArgument);
}

// ---------------------------------------------------------------------------------------------
// first_motion_frame

// 40 frames of a body facing +x with arms down and legs swinging, as capture looks after its
// calibration T-pose.
Mat3 walking_rotation(int j, double s) {
  const double swing = 0.4 * std::sin(2 * kPi * 1.0 * s);
  switch (j) {
    case kPelvis: return rot_z(-kPi / 2);
    case kLeftShoulder: return rot_y(-1.2);
    case kRightShoulder: return rot_y(1.2);
    case kLeftHip: return rot_x(swing);
    case kRightHip: return rot_x(-swing);
    case kLeftKnee: return rot_x(0.3 + 0.3 * std::sin(2 * kPi * s));
    case kRightKnee: return rot_x(0.3 - 0.3 * std::sin(2 * kPi * s));
    default: return Mat3::Identity();
  }
}

MotionClip walking_clip(int frames = 40) {
  return make_clip(frames, 30.0, [](double s) { return Vec3(1.2 * s, 0.3, 0.93); }, walking_rotation);
}

// Prepends `count` rest-pose (T-pose) frames at the first frame's position.
RowMatrix with_tpose(const MotionClip& clip, int count) {
  const FkResult tpose = forward_kinematics(clip.trans.row(0).transpose(), JointRotations::Zero(), clip.offsets);
  RowMatrix joints(clip.num_frames() + count, 3 * kNumJoints);
  for (int t = 0; t < count; ++t) joints.row(t) = Eigen::Map<const Eigen::RowVectorXd>(tpose.positions.data(), 3 * kNumJoints);
  joints.bottomRows(clip.num_frames()) = clip.joints;
  return joints;
}

TEST(FirstMotionFrame, NormalClipStartsAtZero) {
  EXPECT_EQ(first_motion_frame(walking_clip().joints), 0);
  EXPECT_EQ(first_motion_frame(standing_clip(5, 30.0).joints), 0);
  EXPECT_EQ(first_motion_frame(walking_clip(1).joints), 0);
}

TEST(FirstMotionFrame, AddedTPoseIsSkipped) {
  const MotionClip clip = walking_clip();
  EXPECT_EQ(first_motion_frame(with_tpose(clip, 1)), 1);
  EXPECT_EQ(first_motion_frame(with_tpose(clip, 2)), 2);
  EXPECT_EQ(first_motion_frame(with_tpose(clip, 3)), 3);
  // A threshold above the T-pose's jump keeps it.
  EXPECT_EQ(first_motion_frame(with_tpose(clip, 1), 10.0), 0);
}

TEST(FirstMotionFrame, OnlyTheStartIsExamined) {
  // The same T-pose jump at frame 20 is motion in the middle of the clip, not an added frame.
  const MotionClip clip = walking_clip();
  RowMatrix joints = with_tpose(clip, 1);
  RowMatrix late(joints.rows(), joints.cols());
  late << clip.joints.topRows(20), joints.topRows(1), clip.joints.bottomRows(clip.num_frames() - 20);
  EXPECT_EQ(first_motion_frame(late), 0);
  // Root translation alone is not a jump: the test is on root-relative joints.
  RowMatrix moved = clip.joints;
  for (int j = 0; j < kNumJoints; ++j) moved.block(0, 3 * j, 1, 3) += Eigen::RowVector3d(2.0, -1.0, 0.5);
  EXPECT_EQ(first_motion_frame(moved), 0);
}

// ---------------------------------------------------------------------------------------------
// slice and shift_vertically

TEST(Slice, KeepsFramesAndMetadata) {
  const MotionClip clip = walking_clip(10);
  const MotionClip part = slice(clip, 3, 7);
  ASSERT_EQ(part.num_frames(), 4);
  EXPECT_DOUBLE_EQ(part.fps, clip.fps);
  EXPECT_EQ(part.offsets, clip.offsets);
  EXPECT_EQ(part.trans, clip.trans.middleRows(3, 4));
  EXPECT_EQ(part.rotations, clip.rotations.middleRows(3, 4));
  EXPECT_EQ(part.joints, clip.joints.middleRows(3, 4));
  EXPECT_EQ(slice(clip, 0, 10).joints, clip.joints);
  EXPECT_EQ(slice(clip, 9, 10).num_frames(), 1);
}

TEST(Slice, RejectsRangesOutsideTheClip) {
  const MotionClip clip = walking_clip(10);
  EXPECT_THROW(slice(clip, -1, 3), InvalidArgument);
  EXPECT_THROW(slice(clip, 3, 11), InvalidArgument);
  EXPECT_THROW(slice(clip, 5, 5), InvalidArgument);
  EXPECT_THROW(slice(clip, 6, 4), InvalidArgument);
  EXPECT_THROW(slice(clip, 10, 12), InvalidArgument);
  try {
    slice(clip, 3, 11);
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("10 frames"), std::string::npos) << e.what();
  }
}

TEST(ShiftVertically, MovesTransAndJointsTogether) {
  MotionClip clip = walking_clip(8);
  const MotionClip before = clip;
  shift_vertically(clip, -0.25);
  EXPECT_TRUE(matrices_near(RowMatrix(clip.trans.leftCols(2)), RowMatrix(before.trans.leftCols(2)), 0.0));
  for (int t = 0; t < clip.num_frames(); ++t) {
    EXPECT_NEAR(clip.trans(t, 2), before.trans(t, 2) - 0.25, 1e-15);
    const FkResult fk = forward_kinematics(clip.trans.row(t).transpose(), clip.rotation(t), clip.offsets);
    EXPECT_TRUE(matrices_near(clip.joint_positions(t), fk.positions, 1e-14));
  }
}

// ---------------------------------------------------------------------------------------------
// estimate_floor

// Toes walking on a floor where the resting toe joint is at `toe_z`: each toe rests 25 of every 40
// frames (with +-1.5 mm of jitter) and swings forward at 1.2 m/s for 15. The right toe is half a
// cycle behind.
MotionClip walking_toes(double toe_z, int frames = 240) {
  MotionClip clip = standing_clip(frames, 30.0);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> jitter(-0.0015, 0.0015);
  for (int toe : {kLeftFoot, kRightFoot}) {
    const int phase = toe == kLeftFoot ? 0 : 20;
    const double x = toe == kLeftFoot ? -0.12 : 0.12;
    double y = 0;
    for (int t = 0; t < frames; ++t) {
      const int c = (t + phase) % 40;
      double z = toe_z + jitter(rng);
      if (c >= 25) {
        y += 1.2 / 30.0;
        z = toe_z + 0.08 * std::sin(kPi * (c - 24) / 16.0);
      }
      set_joint(clip, t, toe, Vec3(x, y, z));
    }
  }
  return clip;
}

TEST(EstimateFloor, RestingToesGiveTheFloor) {
  const double toe_z = 0.137;
  const MotionClip clip = walking_toes(toe_z);
  const double floor = estimate_floor(clip);
  EXPECT_NEAR(floor, toe_z - 0.02, 0.002);
  FloorOptions options;
  options.toe_clearance = 0.05;
  EXPECT_NEAR(estimate_floor(clip, options), toe_z - 0.05, 0.002);
}

TEST(EstimateFloor, IgnoresARareLowCluster) {
  const double toe_z = 0.137;
  MotionClip clip = walking_toes(toe_z);
  // A glitch: the left toe sinks 9 cm for frames 85..90 of a rest phase (80..104); its inner 4
  // frames are static, so they count as resting, but they are far below 5% of the resting frames.
  for (int t = 85; t <= 90; ++t) set_joint(clip, t, kLeftFoot, Vec3(-0.12, clip.joints(t, 3 * kLeftFoot + 1), toe_z - 0.09));
  EXPECT_NEAR(estimate_floor(clip), toe_z - 0.02, 0.002);
  // Without min_share the glitch is the lowest cluster and wins: the share rule is what saves us.
  FloorOptions any;
  any.min_share = 0.0;
  EXPECT_NEAR(estimate_floor(clip, any), toe_z - 0.09 - 0.02, 0.001);
  // The plain minimum would be fooled too.
  double lowest = 1e9;
  for (int t = 0; t < clip.num_frames(); ++t)
    for (int toe : {kLeftFoot, kRightFoot}) lowest = std::min(lowest, clip.joints(t, 3 * toe + 2));
  EXPECT_LT(lowest, toe_z - 0.08);
}

TEST(EstimateFloor, FallsBackToTheLowestToeWhenNothingRests) {
  // Both toes always move at 1 m/s, descending from 0.5 m to 0.2 m.
  MotionClip clip = standing_clip(31, 30.0);
  for (int t = 0; t < 31; ++t) {
    set_joint(clip, t, kLeftFoot, Vec3(-0.1, t / 30.0, 0.5 - 0.01 * t));
    set_joint(clip, t, kRightFoot, Vec3(0.1, t / 30.0, 0.55 - 0.01 * t));
  }
  EXPECT_NEAR(estimate_floor(clip), 0.2 - 0.02, 1e-12);
}

TEST(EstimateFloor, EmptyClipThrows) {
  MotionClip empty = slice(standing_clip(2, 30.0), 0, 1);
  empty.trans.resize(0, 3);
  empty.rotations.resize(0, 3 * kNumJoints);
  empty.joints.resize(0, 3 * kNumJoints);
  EXPECT_THROW(estimate_floor(empty), InvalidArgument);
}

TEST(EstimateFloor, ShiftingByItPutsRestingToesAtTheClearance) {
  MotionClip clip = walking_toes(0.4);
  shift_vertically(clip, -estimate_floor(clip));
  EXPECT_NEAR(estimate_floor(clip), 0.0, 1e-12);
  for (int t = 0; t < 25; ++t) EXPECT_NEAR(clip.joints(t, 3 * kLeftFoot + 2), 0.02, 0.004) << t;
}

// ---------------------------------------------------------------------------------------------
// contact_labels

// Column of joint j in the contact labels.
int contact_column(int j) {
  for (int c = 0; c < kNumContactJoints; ++c)
    if (kContactJoints[c] == j) return c;
  return -1;
}

TEST(ContactLabels, StaticLowJointsAreInContact) {
  const int frames = 40;
  const double fps = 30.0;
  MotionClip clip = standing_clip(frames, fps);
  for (int t = 0; t < frames; ++t) {
    const double s = t / fps;
    const bool first_half = t < 20;
    // Toes: the left rests on the floor, then stands still 30 cm up; the right slides at 0.5 m/s.
    set_joint(clip, t, kLeftFoot, Vec3(-0.1, 0.1, first_half ? 0.02 : 0.3));
    set_joint(clip, t, kRightFoot, Vec3(0.1, 0.5 * s, 0.02));
    // Ankles: static at 7 cm; creeping at 0.1 m/s (under max_speed) at 7 cm.
    set_joint(clip, t, kLeftAnkle, Vec3(-0.1, 0.0, 0.07));
    set_joint(clip, t, kRightAnkle, Vec3(0.1, 0.1 * s, 0.07));
    // Knees: static at 9 cm (above other_height); at 5 cm but moving at 0.2 m/s.
    set_joint(clip, t, kLeftKnee, Vec3(-0.1, 0.0, 0.09));
    set_joint(clip, t, kRightKnee, Vec3(0.1, 0.2 * s, 0.05));
    // Pelvis: sitting on the floor at 0.12 m, then standing at 0.9 m.
    set_joint(clip, t, kPelvis, Vec3(0, 0, first_half ? 0.12 : 0.9));
    // Wrists: one on the floor, one in the air.
    set_joint(clip, t, kLeftWrist, Vec3(-0.5, 0.0, 0.03));
    set_joint(clip, t, kRightWrist, Vec3(0.5, 0.0, 0.5));
  }
  const auto labels = contact_labels(clip);
  ASSERT_EQ(labels.rows(), frames);
  ASSERT_EQ(labels.cols(), kNumContactJoints);
  EXPECT_TRUE(((labels.array() == 0.0) || (labels.array() == 1.0)).all());
  auto label = [&](int t, int j) { return labels(t, contact_column(j)); };
  for (int t = 0; t < frames; ++t) {
    // Frames 19 and 20 are the jumps between the halves: fast, so never in contact.
    EXPECT_EQ(label(t, kLeftFoot), t <= 18 ? 1.0 : 0.0) << t;
    EXPECT_EQ(label(t, kPelvis), t <= 18 ? 1.0 : 0.0) << t;
    EXPECT_EQ(label(t, kRightFoot), 0.0) << t;
    EXPECT_EQ(label(t, kLeftAnkle), 1.0) << t;
    EXPECT_EQ(label(t, kRightAnkle), 1.0) << t;
    EXPECT_EQ(label(t, kLeftKnee), 0.0) << t;
    EXPECT_EQ(label(t, kRightKnee), 0.0) << t;
    EXPECT_EQ(label(t, kLeftWrist), 1.0) << t;
    EXPECT_EQ(label(t, kRightWrist), 0.0) << t;
  }
  // The thresholds are the options'.
  ContactOptions strict;
  strict.toe_height = 0.01;
  strict.other_height = 0.06;
  strict.pelvis_height = 0.1;
  strict.max_speed = 0.05;
  const auto tight = contact_labels(clip, strict);
  EXPECT_EQ(tight(5, contact_column(kLeftFoot)), 0.0);
  EXPECT_EQ(tight(5, contact_column(kPelvis)), 0.0);
  EXPECT_EQ(tight(5, contact_column(kLeftAnkle)), 0.0);
  EXPECT_EQ(tight(5, contact_column(kRightAnkle)), 0.0);
  EXPECT_EQ(tight(5, contact_column(kLeftWrist)), 1.0);
}

TEST(ContactLabels, ThresholdsScaleWithFrameRate) {
  // The same 4 mm-per-frame creep is 0.12 m/s at 30 Hz (contact) and 0.48 m/s at 120 Hz (none).
  for (double fps : {30.0, 120.0}) {
    MotionClip clip = standing_clip(10, fps);
    for (int t = 0; t < 10; ++t) set_joint(clip, t, kLeftFoot, Vec3(-0.1, 0.004 * t, 0.02));
    const auto labels = contact_labels(clip);
    EXPECT_EQ(labels(5, contact_column(kLeftFoot)), fps == 30.0 ? 1.0 : 0.0) << fps;
    // The rule on the joints alone (no skeleton: noisy tracks) gives the same labels.
    EXPECT_EQ(contact_labels(clip.joints, fps), labels) << fps;
  }
  EXPECT_THROW(contact_labels(RowMatrix::Zero(10, 65), 30.0), InvalidArgument);
}

// ---------------------------------------------------------------------------------------------
// joint_velocities

TEST(JointVelocities, CentralDifferencesAndOneSidedEnds) {
  const int frames = 9;
  const double fps = 25.0, h = 1.0 / fps;
  std::mt19937 rng(5);
  const Eigen::MatrixXd a = test::random_matrix(rng, 1, 66), b = test::random_matrix(rng, 1, 66, 2.0),
                        c = test::random_matrix(rng, 1, 66, 3.0);
  MotionClip clip = standing_clip(frames, fps);
  for (int t = 0; t < frames; ++t) {
    const double s = t * h;
    clip.joints.row(t) = a + b * s + c * s * s;
  }
  const RowMatrix v = joint_velocities(clip);
  ASSERT_EQ(v.rows(), frames);
  ASSERT_EQ(v.cols(), 66);
  for (int t = 0; t < frames; ++t) {
    const double s = t * h;
    // Central differences are exact for a quadratic: b + 2 c s. One-sided at the ends: the
    // velocity at the middle of the first or last step.
    const double at = t == 0 ? 0.5 * h : t == frames - 1 ? s - 0.5 * h : s;
    const Eigen::RowVectorXd expected = b + 2.0 * c * at;
    EXPECT_LT((v.row(t) - expected).cwiseAbs().maxCoeff(), 1e-9) << t;
  }
}

TEST(JointVelocities, ConstantVelocityAndSingleFrame) {
  const MotionClip clip = make_clip(
      6, 60.0, [](double s) { return Vec3(0.3 * s, -0.4 * s, 0.9); },
      [](int j, double) { return walking_rotation(j, 0.3); });  // a fixed pose, moving rigidly
  const RowMatrix v = joint_velocities(clip);
  for (int t = 0; t < clip.num_frames(); ++t)
    for (int j = 0; j < kNumJoints; ++j)
      EXPECT_LT((v.block<1, 3>(t, 3 * j) - Eigen::RowVector3d(0.3, -0.4, 0.0)).norm(), 1e-9) << t << " " << j;
  const RowMatrix one = joint_velocities(walking_clip(1));
  ASSERT_EQ(one.rows(), 1);
  ASSERT_EQ(one.cols(), 66);
  EXPECT_EQ(one.cwiseAbs().maxCoeff(), 0.0);
}

}  // namespace
}  // namespace grammar
