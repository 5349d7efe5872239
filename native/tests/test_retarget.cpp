// Tests of retarget.h on real capture: CMU 01_01 (MotionBuilder rig, as assimp's test models ship
// it) and the Bandai Namco fixture in native/tests/data, plus an unknown rig. Each file is read and
// retargeted once for the whole suite.
//
// Tolerances: 1e-12 for double rounding (2.2e-16) of metre-sized positions through FK; 1e-9 for
// bone lengths and values that went through a solve or an angle (acos/log lose digits), and 1e-7
// rad for angles of a rotation compared with itself after a round trip (log near 0). Physical
// bounds: the fitted rig reproduces the source's joints to 1 cm on average and 5 cm at worst (a
// joint mapped to the wrong bone is off by a bone length, 10 cm or more); thigh and shin 0.3 to
// 0.55 m, heights 1.1 to 1.9 m, toes 4 cm ahead of the ankles: adult anatomy with wide margins;
// resting toes 2 +- 0.5 cm above the floor (the toe clearance of FloorOptions, and the cluster
// gap's spread); a unit ratio within 0.02 of the scale asked for (the fit adjusts bone lengths
// by up to a few per cent). Shares of frames (0.3, 0.8, 0.95) are the walk's own, with margin.
#include "grammar/retarget.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "grammar/errors.h"
#include "grammar/state.h"
#include "test_util.h"

namespace grammar {
namespace {

using test::matrices_near;

const std::string kCmu0101 = "/usr/share/assimp/models/BVH/01_01.bvh";
constexpr double kCmuUnit = 2.54 / 45.0;  // metres per CMU unit: the ASF "length 0.45", 1/0.45 inch

struct Retargeted {
  BvhMotion motion;
  RetargetResult result;
};

std::unique_ptr<Retargeted> load(const std::string& path) {
  if (!std::ifstream(path)) return nullptr;
  auto r = std::make_unique<Retargeted>();
  r->motion = read_bvh(path);
  r->result = retarget_bvh(r->motion);
  return r;
}

const Retargeted* cmu() {
  static const std::unique_ptr<Retargeted> data = load(kCmu0101);
  return data.get();
}

// The first *.bvh in the test data folder whose name mentions Bandai, or "".
std::string bandai_fixture() {
  namespace fs = std::filesystem;
  std::error_code ec;
  std::vector<std::string> found;
  for (const auto& entry : fs::directory_iterator(GRAMMAR_TEST_DATA, ec)) {
    std::string name = entry.path().filename().string();
    std::transform(name.begin(), name.end(), name.begin(), [](unsigned char c) { return std::tolower(c); });
    if (entry.is_regular_file() && name.find("bandai") != std::string::npos && entry.path().extension() == ".bvh")
      found.push_back(entry.path().string());
  }
  std::sort(found.begin(), found.end());
  return found.empty() ? std::string() : found.front();
}

const Retargeted* bandai() {
  static const std::unique_ptr<Retargeted> data = [] {
    const std::string path = bandai_fixture();
    return path.empty() ? nullptr : load(path);
  }();
  return data.get();
}

#define REQUIRE_CMU()                                                                           \
  const Retargeted* data = cmu();                                                               \
  if (!data) GTEST_SKIP() << kCmu0101 << " is absent (Debian package assimp-testmodels)";      \
  const MotionClip& clip = data->result.clip;                                                   \
  (void)clip

#define REQUIRE_BANDAI()                                                                        \
  const Retargeted* data = bandai();                                                            \
  if (!data) GTEST_SKIP() << "no Bandai Namco fixture (*bandai*.bvh) in " GRAMMAR_TEST_DATA;    \
  const MotionClip& clip = data->result.clip;                                                   \
  (void)clip

Vec3 joint(const MotionClip& clip, int t, int j) { return clip.joints.block<1, 3>(t, 3 * j).transpose(); }

// Errors of the retargeted joints against the source rig's points: mean and max, metres.
std::pair<double, double> fit_error(const RetargetResult& r) {
  const MotionClip& clip = r.clip;
  double sum = 0, worst = 0;
  for (int t = 0; t < clip.num_frames(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const double e = (joint(clip, t, j) - r.source_joints.block<1, 3>(t, 3 * j).transpose()).norm();
      sum += e;
      worst = std::max(worst, e);
    }
  return {sum / (clip.num_frames() * kNumJoints), worst};
}

void expect_fk_reproduces_joints(const MotionClip& clip) {
  ASSERT_GT(clip.num_frames(), 0);
  EXPECT_EQ(clip.offsets.row(0).norm(), 0.0);
  for (int t = 0; t < clip.num_frames(); ++t) {
    const FkResult fk = forward_kinematics(clip.trans.row(t).transpose(), clip.rotation(t), clip.offsets);
    ASSERT_TRUE(matrices_near(clip.joint_positions(t), fk.positions, 1e-12)) << "frame " << t;
    ASSERT_LT((joint(clip, t, kPelvis) - clip.trans.row(t).transpose()).norm(), 1e-12);
    // Rigid bones: every bone keeps its offset's length in every frame.
    for (int j = 1; j < kNumJoints; ++j)
      ASSERT_NEAR((joint(clip, t, j) - joint(clip, t, kParents[j])).norm(), clip.offsets.row(j).norm(), 1e-9)
          << kJointNames[j] << " frame " << t;
  }
  // Plausible human bones, metres.
  for (int j : {kLeftKnee, kRightKnee, kLeftAnkle, kRightAnkle}) {
    EXPECT_GT(clip.offsets.row(j).norm(), 0.3) << kJointNames[j];
    EXPECT_LT(clip.offsets.row(j).norm(), 0.55) << kJointNames[j];
  }
}

void expect_upright(const MotionClip& clip) {
  int bad = 0;
  for (int t = 0; t < clip.num_frames(); ++t) {
    const double head = joint(clip, t, kHead).z(), pelvis = joint(clip, t, kPelvis).z();
    const double ankles = std::max(joint(clip, t, kLeftAnkle).z(), joint(clip, t, kRightAnkle).z());
    if (!(head > pelvis && pelvis > ankles)) ++bad;
  }
  EXPECT_EQ(bad, 0) << "of " << clip.num_frames() << " frames";
}

// In each frame's canonical frame (facing +y, right at +x): left joints at -x, right at +x, and
// the toes ahead of the ankles.
void expect_left_is_left(const MotionClip& clip, double min_share) {
  const RowMatrix x = motion_states(clip);
  auto p = [&](int t, int j) { return Vec3(x.block<1, 3>(t, 207 + 3 * j).transpose()); };
  const int T = clip.num_frames();
  int hips = 0, shoulders = 0, knees = 0;
  double toe_ahead = 0;
  for (int t = 0; t < T; ++t) {
    hips += p(t, kLeftHip).x() < 0 && p(t, kRightHip).x() > 0;
    shoulders += p(t, kLeftShoulder).x() < 0 && p(t, kRightShoulder).x() > 0;
    knees += p(t, kLeftKnee).x() < p(t, kRightKnee).x();
    toe_ahead += 0.5 * (p(t, kLeftFoot).y() - p(t, kLeftAnkle).y() + p(t, kRightFoot).y() - p(t, kRightAnkle).y());
  }
  EXPECT_GE(hips, min_share * T) << "hips the right way round, of " << T;
  EXPECT_GE(shoulders, min_share * T) << "shoulders the right way round, of " << T;
  EXPECT_GE(knees, 0.8 * T) << "knees the right way round, of " << T;
  EXPECT_GT(toe_ahead / T, 0.04) << "toes ahead of the ankles on average (m)";
  // canonical_frame itself agrees with the state's positions.
  for (int t = 0; t < T; t += std::max(1, T / 7)) {
    const CanonicalFrame c = canonical_frame(exp_so3(clip.rotations.block<1, 3>(t, 0).transpose()), clip.trans.row(t).transpose());
    const Vec3 hip = c.yaw.transpose() * (joint(clip, t, kLeftHip) - c.origin);
    EXPECT_LT((hip - p(t, kLeftHip)).norm(), 1e-12);
  }
}

// ---------------------------------------------------------------------------------------------
// CMU 01_01, MotionBuilder rig

TEST(RetargetCmu, DetectsTheRig) {
  REQUIRE_CMU();
  EXPECT_EQ(detect_rig(data->motion), Rig::kCmuMotionBuilder);
  EXPECT_EQ(data->result.rig, Rig::kCmuMotionBuilder);
  EXPECT_STREQ(rig_name(Rig::kCmuMotionBuilder), "cmu_motionbuilder");
}

TEST(RetargetCmu, DetectsCmuUnitAndRate) {
  REQUIRE_CMU();
  EXPECT_DOUBLE_EQ(data->result.unit, kCmuUnit);
  EXPECT_DOUBLE_EQ(clip.fps, 120.0);  // the header says .0083333
}

TEST(RetargetCmu, TrimsTheAddedTPose) {
  REQUIRE_CMU();
  EXPECT_EQ(data->result.trimmed_frames, 1);
  EXPECT_EQ(clip.num_frames(), data->motion.num_frames() - 1);
  EXPECT_EQ(data->result.source_joints.rows(), clip.num_frames());
  EXPECT_EQ(data->result.source_joints.cols(), 3 * kNumJoints);

  // On an excerpt, without trimming the T-pose stays, and the trimmed result starts one later.
  BvhMotion head = data->motion;
  head.frames = data->motion.frames.topRows(20).eval();
  RetargetOptions keep;
  keep.trim_tpose = false;
  const RetargetResult kept = retarget_bvh(head, keep);
  const RetargetResult trimmed = retarget_bvh(head);
  EXPECT_EQ(kept.trimmed_frames, 0);
  EXPECT_EQ(kept.clip.num_frames(), 20);
  EXPECT_EQ(trimmed.trimmed_frames, 1);
  EXPECT_EQ(trimmed.clip.num_frames(), 19);
  EXPECT_TRUE(matrices_near(trimmed.source_joints, RowMatrix(kept.source_joints.bottomRows(19)), 1e-12));
  EXPECT_EQ(first_motion_frame(kept.source_joints), 1);
}

TEST(RetargetCmu, OptionsOverrideUnitAndRate) {
  REQUIRE_CMU();
  BvhMotion head = data->motion;
  head.frames = data->motion.frames.topRows(12).eval();
  RetargetOptions options;
  options.unit = 0.05;
  options.fps = 60.0;
  const RetargetResult r = retarget_bvh(head, options);
  EXPECT_DOUBLE_EQ(r.unit, 0.05);
  EXPECT_DOUBLE_EQ(r.clip.fps, 60.0);
  // The body scales with the unit.
  const double ratio = r.clip.offsets.row(kLeftKnee).norm() / clip.offsets.row(kLeftKnee).norm();
  EXPECT_NEAR(ratio, 0.05 / kCmuUnit, 0.02);
}

TEST(RetargetCmu, FkMatchesTheSourceRig) {
  REQUIRE_CMU();
  const auto [mean, worst] = fit_error(data->result);
  EXPECT_LT(mean, 0.01) << "mean error (m)";
  EXPECT_LT(worst, 0.05) << "max error (m)";
}

TEST(RetargetCmu, BonesAreRigidAndFkReproducesTheClip) {
  REQUIRE_CMU();
  expect_fk_reproduces_joints(clip);
}

TEST(RetargetCmu, BodyIsUpright) {
  REQUIRE_CMU();
  expect_upright(clip);
}

TEST(RetargetCmu, LeftIsLeft) {
  REQUIRE_CMU();
  expect_left_is_left(clip, 0.98);
}

TEST(RetargetCmu, FloorPutsRestingToesAtTheirClearance) {
  REQUIRE_CMU();
  MotionClip shifted = clip;
  const double floor = estimate_floor(shifted);
  shift_vertically(shifted, -floor);
  EXPECT_NEAR(estimate_floor(shifted), 0.0, 1e-12);

  const RowMatrix vel = joint_velocities(shifted);
  std::vector<double> resting, all;
  for (int t = 0; t < shifted.num_frames(); ++t)
    for (int toe : {kLeftFoot, kRightFoot}) {
      const double z = shifted.joints(t, 3 * toe + 2);
      all.push_back(z);
      if (vel.block<1, 3>(t, 3 * toe).norm() < 0.15) resting.push_back(z);
    }
  ASSERT_GT(resting.size(), 500u);
  std::sort(resting.begin(), resting.end());
  std::sort(all.begin(), all.end());
  const double p5 = resting[resting.size() / 20], median = resting[resting.size() / 2];
  EXPECT_NEAR(median, 0.02, 0.005) << "median resting toe height";
  EXPECT_GT(p5, 0.0) << "5th percentile of resting toe heights";
  EXPECT_LT(p5, 0.02);
  EXPECT_GT(all[all.size() / 100], -0.01) << "toes below the floor";

  // Contacts: the toes rest much of the time in this clip; the pelvis never touches the floor.
  const auto labels = contact_labels(shifted);
  const double toe_share = 0.5 * (labels.col(5).mean() + labels.col(6).mean());
  EXPECT_GT(toe_share, 0.3);
  EXPECT_LT(toe_share, 0.95);
  EXPECT_EQ(labels.col(0).maxCoeff(), 0.0);
}

TEST(RetargetCmu, FileRescaledToMetresGivesTheSameClip) {
  REQUIRE_CMU();
  BvhMotion metres = data->motion;
  for (BvhJoint& j : metres.joints) {
    j.offset *= kCmuUnit;
    for (size_t k = 0; k < j.channels.size(); ++k) {
      const BvhChannel c = j.channels[k];
      if (c == BvhChannel::kXposition || c == BvhChannel::kYposition || c == BvhChannel::kZposition)
        metres.frames.col(j.first_channel + static_cast<int>(k)) *= kCmuUnit;
    }
  }
  const RetargetResult r = retarget_bvh(metres);
  EXPECT_DOUBLE_EQ(r.unit, 1.0);
  EXPECT_EQ(r.rig, Rig::kCmuMotionBuilder);
  EXPECT_EQ(r.trimmed_frames, data->result.trimmed_frames);
  ASSERT_EQ(r.clip.num_frames(), clip.num_frames());
  EXPECT_DOUBLE_EQ(r.clip.fps, clip.fps);
  EXPECT_LT((r.source_joints - data->result.source_joints).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((r.clip.offsets - clip.offsets).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((r.clip.trans - clip.trans).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((r.clip.joints - clip.joints).cwiseAbs().maxCoeff(), 1e-9);
  double worst_angle = 0;
  for (int t = 0; t < clip.num_frames(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const Mat3 a = exp_so3(clip.rotations.block<1, 3>(t, 3 * j).transpose());
      const Mat3 b = exp_so3(r.clip.rotations.block<1, 3>(t, 3 * j).transpose());
      worst_angle = std::max(worst_angle, log_so3(a.transpose() * b).norm());
    }
  EXPECT_LT(worst_angle, 1e-7);
}

// ---------------------------------------------------------------------------------------------
// Bandai Namco fixture

TEST(RetargetBandai, DetectsRigAndCentimetres) {
  REQUIRE_BANDAI();
  EXPECT_EQ(detect_rig(data->motion), Rig::kBandaiNamco);
  EXPECT_EQ(data->result.rig, Rig::kBandaiNamco);
  EXPECT_STREQ(rig_name(Rig::kBandaiNamco), "bandai_namco");
  EXPECT_DOUBLE_EQ(data->result.unit, 0.01);
  EXPECT_EQ(data->result.trimmed_frames, 0);  // Bandai takes have no calibration pose
  EXPECT_EQ(clip.num_frames(), data->motion.num_frames());
  EXPECT_NEAR(clip.fps, 1.0 / data->motion.frame_time, 1e-3 / data->motion.frame_time);
}

TEST(RetargetBandai, FitsAndIsAHumanBody) {
  REQUIRE_BANDAI();
  const auto [mean, worst] = fit_error(data->result);
  EXPECT_LT(mean, 0.01) << "mean error (m)";
  EXPECT_LT(worst, 0.05) << "max error (m)";
  expect_fk_reproduces_joints(clip);
  expect_upright(clip);
  expect_left_is_left(clip, 1.0);
  // A grown-up body: the head joint well above the lower ankle.
  const double height = joint(clip, 0, kHead).z() - std::min(joint(clip, 0, kLeftAnkle).z(), joint(clip, 0, kRightAnkle).z());
  EXPECT_GT(height, 1.1);  // the head joint is the skull base
  EXPECT_LT(height, 1.9);
}

// ---------------------------------------------------------------------------------------------
// Unknown rigs

TEST(RetargetUnknown, ThrowsFileErrorNamingTheRig) {
  const std::string text =
      "HIERARCHY\n"
      "ROOT A\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      "  JOINT B\n  {\n    OFFSET 0 10 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
      "    JOINT C\n    {\n      OFFSET 0 10 0\n      CHANNELS 3 Zrotation Xrotation Yrotation\n"
      "      End Site\n      {\n        OFFSET 0 5 0\n      }\n    }\n  }\n}\n"
      "MOTION\nFrames: 2\nFrame Time: 0.033333\n"
      "0 90 0 0 0 0 0 0 0 0 0 0\n"
      "1 90 0 5 0 0 10 0 0 0 0 0\n";
  const BvhMotion motion = parse_bvh(text, "abc.bvh");
  ASSERT_EQ(motion.num_frames(), 2);
  for (int pass = 0; pass < 2; ++pass) {
    try {
      if (pass == 0) {
        detect_rig(motion);
      } else {
        retarget_bvh(motion);
      }
      ADD_FAILURE() << "no FileError, pass " << pass;
    } catch (const FileError& e) {
      const std::string what = e.what();
      EXPECT_EQ(e.file(), "abc.bvh");
      EXPECT_NE(what.find("unknown rig"), std::string::npos) << what;
      EXPECT_NE(what.find("abc.bvh"), std::string::npos) << what;
      // It names what it looked for.
      EXPECT_NE(what.find("LeftUpLeg"), std::string::npos) << what;
      EXPECT_NE(what.find("joint_Root"), std::string::npos) << what;
    }
  }
}

TEST(RetargetUnknown, KnownSignatureMissingAJointThrowsFileError) {
  // The MotionBuilder signature without the rest of the rig: detected, then a missing joint.
  const std::string text =
      "HIERARCHY\n"
      "ROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      "  JOINT LHipJoint\n  {\n    OFFSET 1 0 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
      "    JOINT LeftUpLeg\n    {\n      OFFSET 1 -1 0\n      CHANNELS 3 Zrotation Xrotation Yrotation\n"
      "      End Site\n      {\n        OFFSET 0 -5 0\n      }\n    }\n  }\n"
      "  JOINT Spine1\n  {\n    OFFSET 0 5 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
      "    End Site\n    {\n      OFFSET 0 5 0\n    }\n  }\n}\n"
      "MOTION\nFrames: 1\nFrame Time: 0.0083333\n"
      "0 20 0 0 0 0 0 0 0 0 0 0 0 0 0\n";
  const BvhMotion motion = parse_bvh(text, "partial.bvh");
  EXPECT_EQ(detect_rig(motion), Rig::kCmuMotionBuilder);
  try {
    retarget_bvh(motion);
    ADD_FAILURE() << "no FileError";
  } catch (const FileError& e) {
    EXPECT_NE(std::string(e.what()).find("missing joint"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace grammar
