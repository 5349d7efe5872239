// Tests of the BVH reader and BVH forward kinematics: inline files, hand-computed poses,
// real files, every kind of malformed input, and random mutations of a real header.
//
// Tolerances: 1e-12 for double rounding of rotation matrices built from degrees; 1e-9 for
// positions in centimetres through a chain of joints (values up to 100, so 1e-14 relative).
// Physical bounds: the Bandai excerpt's hips at 90.27 cm are its first frame's position channels
// (read to the file's two decimals); a human body is 120 to 160 cm from toes to head, its head
// more than 30 cm above the hips; CMU's subject, in its units of 5.64 cm, is 20 to 32 tall
// (about 26.5). The parse time bound is 30x a release build's.
#include "grammar/bvh.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <initializer_list>
#include <random>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "grammar/errors.h"

namespace grammar {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Line numbers matter: the error tests below refer to them.
const char* const kTwoJoints =
    "HIERARCHY\n"                                                                  // 1
    "ROOT A\n"                                                                     // 2
    "{\n"                                                                          // 3
    "  OFFSET 1 2 3\n"                                                             // 4
    "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"   // 5
    "  JOINT B\n"                                                                  // 6
    "  {\n"                                                                        // 7
    "    OFFSET 0 1 0\n"                                                           // 8
    "    CHANNELS 3 Zrotation Xrotation Yrotation\n"                               // 9
    "    End Site\n"                                                               // 10
    "    {\n"                                                                      // 11
    "      OFFSET 1 0 0\n"                                                         // 12
    "    }\n"                                                                      // 13
    "  }\n"                                                                        // 14
    "}\n"                                                                          // 15
    "MOTION\n"                                                                     // 16
    "Frames: 2\n"                                                                  // 17
    "Frame Time: 0.04\n"                                                           // 18
    "10 20 30 90 0 0 0 0 0\n"                                                      // 19
    "1 2 3 0 90 0 30 0 0\n";                                                       // 20

std::string replaced(std::string text, const std::string& from, const std::string& to) {
  const size_t at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

// Parses `text`, expecting a FileError on `line` whose message contains every part.
void expect_file_error(const std::string& text, int line, std::initializer_list<const char*> parts) {
  try {
    parse_bvh(text, "test.bvh");
    ADD_FAILURE() << "no FileError for:\n" << text;
  } catch (const FileError& e) {
    const std::string what = e.what();
    EXPECT_EQ(e.file(), "test.bvh");
    EXPECT_EQ(e.line(), line) << what;
    EXPECT_NE(what.find("test.bvh:" + std::to_string(line) + ": "), std::string::npos) << what;
    for (const char* part : parts) EXPECT_NE(what.find(part), std::string::npos) << "'" << part << "' not in: " << what;
  }
}

void expect_near(const Vec3& actual, const Vec3& expected) {
  EXPECT_LT((actual - expected).norm(), 1e-9) << "got " << actual.transpose() << ", expected " << expected.transpose();
}

// A two-joint rig: the root A at rest, then B (offset (0, 1, 0)) with these channels and values,
// and B's End Site at (1, 0, 0).
BvhMotion rig(const std::string& b_channels, const std::string& b_values) {
  std::istringstream names(b_channels);
  int count = 0;
  for (std::string word; names >> word;) ++count;
  const std::string text =
      "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
      " JOINT B\n {\n  OFFSET 0 1 0\n  CHANNELS " + std::to_string(count) + " " + b_channels +
      "\n  End Site\n  {\n   OFFSET 1 0 0\n  }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n0 0 0 0 0 0 " + b_values + "\n";
  return parse_bvh(text, "rig.bvh");
}

Mat3 rotation_x(double degrees) {
  const double a = degrees * kPi / 180.0;
  Mat3 r;
  r << 1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a);
  return r;
}

Mat3 rotation_z(double degrees) {
  const double a = degrees * kPi / 180.0;
  Mat3 r;
  r << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  return r;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

const std::string kBandaiFixture = std::string(GRAMMAR_TEST_DATA) + "/bandai_walk_normal_001_5frames.bvh";
const std::string kAssimpBvh = "/usr/share/assimp/models/BVH/";

TEST(BvhParse, InlineFile) {
  const BvhMotion m = parse_bvh(kTwoJoints, "two.bvh");
  EXPECT_EQ(m.source, "two.bvh");
  ASSERT_EQ(m.joints.size(), 3u);
  EXPECT_EQ(m.joints[0].name, "A");
  EXPECT_EQ(m.joints[1].name, "B");
  EXPECT_EQ(m.joints[2].name, "B_end");
  EXPECT_EQ(m.joints[0].parent, -1);
  EXPECT_EQ(m.joints[1].parent, 0);
  EXPECT_EQ(m.joints[2].parent, 1);
  EXPECT_FALSE(m.joints[1].end_site);
  EXPECT_TRUE(m.joints[2].end_site);
  EXPECT_EQ(m.joints[0].offset, Vec3(1, 2, 3));
  EXPECT_EQ(m.joints[1].offset, Vec3(0, 1, 0));
  EXPECT_EQ(m.joints[2].offset, Vec3(1, 0, 0));
  const std::vector<BvhChannel> root = {BvhChannel::kXposition, BvhChannel::kYposition, BvhChannel::kZposition,
                                        BvhChannel::kZrotation, BvhChannel::kXrotation, BvhChannel::kYrotation};
  const std::vector<BvhChannel> child = {BvhChannel::kZrotation, BvhChannel::kXrotation, BvhChannel::kYrotation};
  EXPECT_EQ(m.joints[0].channels, root);
  EXPECT_EQ(m.joints[1].channels, child);
  EXPECT_TRUE(m.joints[2].channels.empty());
  EXPECT_EQ(m.joints[0].first_channel, 0);
  EXPECT_EQ(m.joints[1].first_channel, 6);
  EXPECT_DOUBLE_EQ(m.frame_time, 0.04);
  ASSERT_EQ(m.num_frames(), 2);
  ASSERT_EQ(m.num_channels(), 9);
  EXPECT_EQ(m.frames(0, 0), 10);
  EXPECT_EQ(m.frames(0, 3), 90);
  EXPECT_EQ(m.frames(1, 4), 90);
  EXPECT_EQ(m.frames(1, 6), 30);
  EXPECT_EQ(m.find("B"), 1);
  EXPECT_EQ(m.find("B_end"), 2);
  EXPECT_EQ(m.find("C"), -1);
  EXPECT_STREQ(bvh_channel_name(BvhChannel::kZrotation), "Zrotation");
}

TEST(BvhParse, WhitespaceLineEndingsAndWrappedValuesDoNotMatter) {
  std::string text = kTwoJoints;
  std::string crlf;
  for (char c : text) {
    if (c == '\n') crlf += "\r\n";
    else if (c == ' ') crlf += " \t ";
    else crlf += c;
  }
  // Wrap the values over lines and add a byte order mark and trailing blank lines.
  const std::string wrapped = "\xEF\xBB\xBF" + replaced(replaced(crlf, "90 \t 0 \t 0 \t 0", "90\r\n0\n\n0 0"), "30 \t 0", "30\n\t0") + "\r\n\r\n";
  const BvhMotion a = parse_bvh(kTwoJoints, "a.bvh");
  const BvhMotion b = parse_bvh(wrapped, "b.bvh");
  ASSERT_EQ(b.joints.size(), a.joints.size());
  EXPECT_EQ(b.frames, a.frames);
  EXPECT_DOUBLE_EQ(b.frame_time, a.frame_time);
}

TEST(BvhParse, PermissiveForms) {
  // Braces on the joint's line, "Frames :" spaced, a leading '+', keywords in other cases,
  // a 2-channel joint, and extra values after the declared frames (ignored).
  const std::string text =
      "HIERARCHY\nROOT Root Joint {\n OFFSET 0 0 0\n CHANNELS 2 Yposition Xrotation\n"
      " End Site { OFFSET 0 0 1 }\n}\nmotion\nFrames : 1\nFrame Time:0.5\n+7 -45\n3 4\n";
  const BvhMotion m = parse_bvh(text, "p.bvh");
  ASSERT_EQ(m.joints.size(), 2u);
  EXPECT_EQ(m.joints[0].name, "Root Joint");
  EXPECT_EQ(m.joints[1].name, "Root Joint_end");
  EXPECT_EQ(m.num_frames(), 1);
  EXPECT_EQ(m.frames(0, 0), 7);
  EXPECT_EQ(m.frames(0, 1), -45);
  EXPECT_DOUBLE_EQ(m.frame_time, 0.5);
}

TEST(BvhParse, NoFramesAndNoChannels) {
  const BvhMotion m = parse_bvh(
      "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 0\nFrame Time: 0.1\n", "empty.bvh");
  EXPECT_EQ(m.num_frames(), 0);
  EXPECT_EQ(m.num_channels(), 0);
  EXPECT_EQ(bvh_forward_kinematics(m).positions.size(), 0u);
}

TEST(BvhFk, PositionChannelsReplaceTheOffsetAndRotateChildren) {
  const BvhMotion m = parse_bvh(kTwoJoints, "two.bvh");
  const BvhPoses poses = bvh_forward_kinematics(m);
  ASSERT_EQ(poses.num_frames, 2);
  ASSERT_EQ(poses.num_joints, 3);
  // Frame 0: root at (10, 20, 30), not its OFFSET (1, 2, 3); Rz(90) takes x to y and y to -x.
  expect_near(poses.position(0, 0), Vec3(10, 20, 30));
  expect_near(poses.position(0, 1), Vec3(9, 20, 30));
  expect_near(poses.position(0, 2), Vec3(9, 21, 30));
  EXPECT_LT((poses.rotation(0, 0) - rotation_z(90)).norm(), 1e-12);
  EXPECT_LT((poses.rotation(0, 2) - rotation_z(90)).norm(), 1e-12);
  // Frame 1: root Rx(90) takes y to z; B adds Rz(30) about its own z (world -y), moving its End
  // Site from (1, 0, 0) to (cos 30, 0, sin 30) relative to B.
  expect_near(poses.position(1, 0), Vec3(1, 2, 3));
  expect_near(poses.position(1, 1), Vec3(1, 2, 4));
  expect_near(poses.position(1, 2), Vec3(1 + std::sqrt(3.0) / 2, 2, 4.5));
  EXPECT_LT((bvh_local_rotation(m, 1, 1) - rotation_z(30)).norm(), 1e-12);
  EXPECT_LT((poses.rotation(1, 1) - rotation_x(90) * rotation_z(30)).norm(), 1e-12);
}

TEST(BvhFk, ChannelOrderMatters) {
  // Z = 90 and X = 90 in both files; only the order of the channels differs.
  const BvhMotion zxy = rig("Zrotation Xrotation Yrotation", "90 90 0");
  const BvhMotion xyz = rig("Xrotation Yrotation Zrotation", "90 0 90");
  // ZXY: Rz(90) * Rx(90) takes the End Site offset (1, 0, 0) to (0, 1, 0).
  expect_near(bvh_forward_kinematics(zxy).position(0, 2), Vec3(0, 2, 0));
  // XYZ: Rx(90) * Rz(90) takes (1, 0, 0) to (0, 0, 1).
  expect_near(bvh_forward_kinematics(xyz).position(0, 2), Vec3(0, 1, 1));
  EXPECT_LT((bvh_local_rotation(zxy, 0, 1) - rotation_z(90) * rotation_x(90)).norm(), 1e-12);
  EXPECT_LT((bvh_local_rotation(xyz, 0, 1) - rotation_x(90) * rotation_z(90)).norm(), 1e-12);
}

TEST(BvhFk, OnePositionChannelReplacesOnlyItsAxis) {
  const BvhMotion m = rig("Yposition Zrotation", "5 90");
  const BvhPoses poses = bvh_forward_kinematics(m);
  expect_near(poses.position(0, 1), Vec3(0, 5, 0));  // OFFSET (0, 1, 0) with y replaced
  expect_near(poses.position(0, 2), Vec3(0, 6, 0));  // Rz(90) (1, 0, 0)
}

TEST(BvhFk, BadArguments) {
  const BvhMotion m = parse_bvh(kTwoJoints, "two.bvh");
  EXPECT_THROW(bvh_local_rotation(m, 2, 0), InvalidArgument);
  EXPECT_THROW(bvh_local_rotation(m, 0, 3), InvalidArgument);
  BvhMotion broken = m;
  broken.joints[1].first_channel = 8;  // its 3 channels would run past the 9 columns
  EXPECT_THROW(bvh_forward_kinematics(broken), InvalidArgument);
  broken = m;
  broken.joints[0].parent = 2;
  EXPECT_THROW(bvh_forward_kinematics(broken), InvalidArgument);
}

TEST(BvhRealFiles, Cmu0101StandsUpright) {
  const std::string path = kAssimpBvh + "01_01.bvh";
  if (!std::ifstream(path)) GTEST_SKIP() << path << " is absent (Debian package assimp-testmodels)";
  const BvhMotion m = read_bvh(path);
  EXPECT_EQ(m.num_frames(), 2752);  // "Frames: 2752"
  EXPECT_DOUBLE_EQ(m.frame_time, 0.0083333);
  EXPECT_EQ(m.joints.size(), 38u);
  EXPECT_EQ(m.num_channels(), 96);
  const BvhPoses poses = bvh_forward_kinematics(m);
  for (int frame : {0, 1000}) {
    const double head = poses.position(frame, m.find("Head")).y();
    const double hips = poses.position(frame, m.find("Hips")).y();
    const double left_foot = poses.position(frame, m.find("LeftFoot")).y();
    const double right_foot = poses.position(frame, m.find("RightFoot")).y();
    EXPECT_GT(head, hips);
    EXPECT_GT(hips, left_foot);
    EXPECT_GT(hips, right_foot);
    // CMU units are inches / 0.45 (5.64 cm): the subject is about 1.5 m, 26.5 units.
    const double height = poses.position(frame, m.find("Head_end")).y() - std::min(left_foot, right_foot);
    EXPECT_GT(height, 20.0);
    EXPECT_LT(height, 32.0);
  }
}

TEST(BvhRealFiles, OtherAssimpFiles) {
  if (!std::ifstream(kAssimpBvh + "01_03.bvh")) GTEST_SKIP() << kAssimpBvh << " is absent";
  EXPECT_EQ(read_bvh(kAssimpBvh + "01_03.bvh").num_frames(), 4511);
  // Boxing_Toes.bvh holds one frame more than its "Frames: 3069"; the extra one is ignored.
  const BvhMotion boxing = read_bvh(kAssimpBvh + "Boxing_Toes.bvh");
  EXPECT_EQ(boxing.num_frames(), 3069);
  EXPECT_DOUBLE_EQ(boxing.frame_time, 0.01);
  EXPECT_EQ(boxing.joints[1].channels.size(), 3u);
}

TEST(BvhRealFiles, BandaiExcerpt) {
  const BvhMotion m = read_bvh(kBandaiFixture);
  ASSERT_EQ(m.joints.size(), 27u);
  EXPECT_EQ(m.joints[0].name, "joint_Root");
  EXPECT_EQ(m.num_channels(), 132);  // 22 joints with 6 channels, 5 End Sites
  EXPECT_EQ(m.num_frames(), 5);
  EXPECT_DOUBLE_EQ(m.frame_time, 0.0333333);
  for (const BvhJoint& j : m.joints) EXPECT_EQ(j.channels.size(), j.end_site ? 0u : 6u) << j.name;
  const BvhPoses poses = bvh_forward_kinematics(m);
  const double head = poses.position(0, m.find("Head")).y();
  const double hips = poses.position(0, m.find("Hips")).y();
  const double toes = std::min(poses.position(0, m.find("Toes_L")).y(), poses.position(0, m.find("Toes_R")).y());
  EXPECT_NEAR(hips, 90.27, 0.01);  // Hips' position channels, in cm, Y up
  EXPECT_GT(head, hips + 30);
  EXPECT_GT(head - toes, 120);
  EXPECT_LT(head - toes, 160);
}

TEST(BvhRealFiles, FiveMegabytesParseFast) {
  // The Bandai header with its 5 frames repeated to about 5 MB.
  const std::string excerpt = read_text(kBandaiFixture);
  const size_t motion = excerpt.find("Frame Time:");
  const size_t values = excerpt.find('\n', motion) + 1;
  const std::string frames = excerpt.substr(values);
  const int repeats = static_cast<int>(5e6 / frames.size()) + 1;
  std::string text = replaced(excerpt.substr(0, values), "Frames:\t5", "Frames: " + std::to_string(5 * repeats));
  for (int i = 0; i < repeats; ++i) text += frames;
  const auto start = std::chrono::steady_clock::now();
  const BvhMotion m = parse_bvh(text, "big.bvh");
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_EQ(m.num_frames(), 5 * repeats);
  std::printf("parsed %.1f MB in %.3f s\n", text.size() / 1e6, seconds);
  EXPECT_LT(seconds, 1.0);  // about 0.03 s in a release build; generous for sanitizers
}

TEST(BvhErrors, TruncatedMotion) {
  expect_file_error(replaced(kTwoJoints, "1 2 3 0 90 0 30 0 0\n", "1 2 3 0 90\n"), 21,
                    {"truncated", "2 frames of 9 values", "1 complete frames", "14 values"});
}

// A frame line with extra or missing values used to shift every later frame's channels silently
// (the motion was read as one stream); now the line is refused, naming frame, expected and got.
TEST(BvhErrors, FrameLineWithExtraValues) {
  expect_file_error(replaced(kTwoJoints, "10 20 30 90 0 0 0 0 0\n", "10 20 30 90 0 0 0 0 0 7 8 9\n"), 19,
                    {"frame 0 (counting from 0)", "expected 9 values on its line, got 12"});
  expect_file_error(replaced(kTwoJoints, "1 2 3 0 90 0 30 0 0\n", "1 2 3 0 90 0 30 0 0 7 8 9\n"), 20,
                    {"frame 1 (counting from 0)", "expected 9 values on its line, got 12"});
  // A wrapped frame whose last line runs into the next frame's values.
  expect_file_error(replaced(kTwoJoints, "10 20 30 90 0 0 0 0 0\n1 2 3", "10 20 30 90\n0 0 0 0 0 1 2 3"), 20,
                    {"frame 0", "its last line holds 9 more"});
}

TEST(BvhErrors, FrameLineWithMissingValues) {
  // Two values missing from frame 0: frame 1's first two values would complete it.
  expect_file_error(replaced(kTwoJoints, "10 20 30 90 0 0 0 0 0\n", "10 20 30 90 0 0 0\n"), 20,
                    {"frame 0", "its last line holds 7 more"});
}

TEST(BvhErrors, TruncatedHierarchy) {
  const std::string text = kTwoJoints;
  expect_file_error(text.substr(0, text.find("JOINT B")), 6, {"unbalanced braces", "joint 'A'", "end of file"});
  expect_file_error(text.substr(0, text.find("CHANNELS 3") + 9), 9, {"expected a channel count", "end of file"});
}

TEST(BvhErrors, ChannelCountDoesNotMatchNames) {
  expect_file_error(replaced(kTwoJoints, "CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation"), 9,
                    {"CHANNELS", "'B'", "declares 3 channels but 2 names"});
  expect_file_error(replaced(kTwoJoints, "CHANNELS 3", "CHANNELS 7"), 9, {"channel count from 0 to 6", "'7'"});
  expect_file_error(replaced(kTwoJoints, "CHANNELS 3", "CHANNELS three"), 9, {"channel count", "'three'"});
}

TEST(BvhErrors, UnknownChannel) {
  expect_file_error(replaced(kTwoJoints, "Zrotation Xrotation Yrotation\n    End", "Zrotation Wrotation Yrotation\n    End"), 9,
                    {"unknown channel name 'Wrotation'", "joint 'B'"});
  expect_file_error(replaced(kTwoJoints, "Zrotation Xrotation Yrotation\n    End", "Zrotation Zrotation Yrotation\n    End"), 9,
                    {"'Zrotation' listed twice"});
}

TEST(BvhErrors, NanOrInfiniteValue) {
  expect_file_error(replaced(kTwoJoints, "1 2 3 0 90 0 30", "1 2 3 0 nan 0 30"), 20,
                    {"NaN", "'nan'", "frame 1", "joint 'A' channel Xrotation"});
  expect_file_error(replaced(kTwoJoints, "1 2 3 0 90 0 30", "1 2 3 0 90 0 -inf"), 20,
                    {"infinite", "'-inf'", "frame 1", "joint 'B' channel Zrotation"});
  expect_file_error(replaced(kTwoJoints, "10 20", "1e999 20"), 19, {"out-of-range", "frame 0", "Xposition"});
}

TEST(BvhErrors, NotANumber) {
  expect_file_error(replaced(kTwoJoints, "10 20 30", "10 2O 30"), 19,
                    {"expected a number", "frame 0", "joint 'A' channel Yposition", "'2O'"});
  expect_file_error(replaced(kTwoJoints, "OFFSET 0 1 0", "OFFSET 0 1,5 0"), 8, {"OFFSET", "'1,5'"});
  expect_file_error(replaced(kTwoJoints, "OFFSET 1 0 0", "OFFSET 1 0 nan"), 12, {"finite numbers after OFFSET"});
}

TEST(BvhErrors, MissingMotion) {
  const std::string text = kTwoJoints;
  expect_file_error(text.substr(0, text.find("MOTION")), 16, {"expected MOTION", "end of file"});
  expect_file_error(replaced(kTwoJoints, "MOTION", "MOTON"), 16, {"expected MOTION", "'MOTON'"});
}

TEST(BvhErrors, MissingHierarchy) {
  expect_file_error(replaced(kTwoJoints, "HIERARCHY\n", "\n"), 2, {"expected HIERARCHY", "'ROOT'"});
}

TEST(BvhErrors, UnbalancedBraces) {
  expect_file_error(replaced(kTwoJoints, "    }\n  }\n", "    }\n"), 15,
                    {"unbalanced braces", "joint 'A'", "'MOTION'"});
  expect_file_error(replaced(kTwoJoints, "}\nMOTION", "}\n}\nMOTION"), 16, {"unbalanced braces", "without a matching"});
  expect_file_error(replaced(kTwoJoints, "JOINT B\n  {", "JOINT B\n"), 8, {"expected '{'", "'OFFSET'"});
}

TEST(BvhErrors, UnknownKeyword) {
  expect_file_error(replaced(kTwoJoints, "    OFFSET 0 1 0", "    OFSET 0 1 0"), 8,
                    {"unknown keyword 'OFSET'", "joint 'B'", "expected OFFSET, CHANNELS, JOINT, End Site or '}'"});
  expect_file_error(replaced(kTwoJoints, "End Site", "End Point"), 10, {"expected 'Site'", "'Point'"});
  expect_file_error(replaced(kTwoJoints, "      OFFSET 1 0 0", "      CHANNELS 1 Xrotation"), 12, {"End Site", "CHANNELS"});
}

TEST(BvhErrors, BadFrameHeader) {
  expect_file_error(replaced(kTwoJoints, "Frame Time: 0.04", "Frame Time: 0"), 18, {"positive Frame Time", "'0'"});
  expect_file_error(replaced(kTwoJoints, "Frame Time: 0.04", "Frame Time: -0.04"), 18, {"positive Frame Time"});
  expect_file_error(replaced(kTwoJoints, "Frame Time: 0.04\n", ""), 18, {"expected 'Frame Time:'", "'10'"});
  expect_file_error(replaced(kTwoJoints, "Frames: 2", "Frames: -2"), 17, {"negative", "'-2'"});
  expect_file_error(replaced(kTwoJoints, "Frames: 2", "Frames: 2.5"), 17, {"number of frames", "'2.5'"});
  expect_file_error(replaced(kTwoJoints, "Frames: 2", "Frame: 2"), 17, {"expected 'Frames:'", "'Frame:'"});
}

TEST(BvhErrors, NoJointsOrSeveralRoots) {
  expect_file_error("HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 0.1\n", 2, {"expected ROOT", "'MOTION'"});
  expect_file_error(replaced(kTwoJoints, "}\nMOTION", "}\nROOT C\n{\nOFFSET 0 0 0\n}\nMOTION"), 16, {"second ROOT"});
  expect_file_error(replaced(kTwoJoints, "ROOT A", "ROOT"), 2, {"expected a joint name after ROOT"});
}

TEST(BvhErrors, EmptyFile) {
  expect_file_error("", 1, {"expected HIERARCHY", "end of file"});
  expect_file_error(" \n\r\n\t", 3, {"expected HIERARCHY", "end of file"});
}

TEST(BvhErrors, NonexistentPath) {
  const std::string path = "/nonexistent/dir/walk.bvh";
  try {
    read_bvh(path);
    ADD_FAILURE() << "no FileError";
  } catch (const FileError& e) {
    EXPECT_EQ(e.file(), path);
    EXPECT_EQ(e.line(), 0);
    EXPECT_NE(std::string(e.what()).find(path + ": cannot open"), std::string::npos) << e.what();
  }
}

TEST(BvhErrors, ControlBytesAreEscapedInMessages) {
  expect_file_error("HIERARCHY\nROOT A\n{\nOFF\x01\x7f", 4, {"'OFF\\x01\\x7f'"});
}

// Random truncations and mutations of real headers: parsing either succeeds or throws
// FileError, and never crashes or reads out of bounds (the sanitizer build checks that).
TEST(BvhFuzz, MutationsThrowOnlyFileError) {
  const std::string bandai = read_text(kBandaiFixture);
  const std::string seeds[] = {kTwoJoints, bandai.substr(0, bandai.find("Frame Time:") + 40), bandai};
  const std::string alphabet = std::string("{}\n\r\t :.-+eE0123456789naifNAIF#XYZxyz") + '\0';
  std::mt19937 rng(12345);
  int parsed = 0;
  int rejected = 0;
  auto check = [&](const std::string& text) {
    try {
      const BvhMotion m = parse_bvh(text, "fuzz.bvh");
      if (static_cast<double>(m.num_frames()) * static_cast<double>(m.joints.size()) < 1e6) bvh_forward_kinematics(m);
      ++parsed;
    } catch (const FileError&) {
      ++rejected;
    } catch (const std::exception& e) {
      ADD_FAILURE() << "not a FileError: " << e.what() << "\nfor:\n" << text;
    }
  };
  for (const std::string& seed : seeds) {
    for (size_t n = 0; n <= seed.size(); ++n) check(seed.substr(0, n));
    for (int trial = 0; trial < 5000; ++trial) {
      std::string text = seed;
      const int edits = 1 + static_cast<int>(rng() % 4);
      for (int e = 0; e < edits && !text.empty(); ++e) {
        const size_t at = rng() % text.size();
        const char c = alphabet[rng() % alphabet.size()];
        switch (rng() % 4) {
          case 0: text[at] = c; break;
          case 1: text.insert(at, 1, c); break;
          case 2: text.erase(at, 1 + rng() % 8); break;
          default: text.insert(at, text.substr(rng() % text.size(), rng() % 16)); break;
        }
      }
      check(text);
    }
  }
  EXPECT_GT(parsed, 0);
  EXPECT_GT(rejected, 0);
}

}  // namespace
}  // namespace grammar
