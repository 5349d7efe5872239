// The 2D initialiser on the CMU walk seen by a synthetic camera: accuracy in the camera's frame,
// robustness to outliers and missing keypoints, the camera model, bad input.
//
// Tolerances: 1e-9 for double rounding of pixel coordinates (values ~1e3) and unit normals.
// Physical bounds, for a walk 3 to 4 m from a 1920 x 1080 camera with 3 px keypoint noise:
// joints within 15 cm of the truth after removing the (monocular, ambiguous) mean position, the
// depth within 8% (what 3 px on a body ~400 px tall allows), reprojections within 8 px on
// average (noise 3 px plus the prior's pull); outliers cost at most 5 cm, and the robust loss
// beats least squares by 2 cm; gaps cost at most 3 cm where the person is seen; the ground
// normal within 2 degrees and the camera height within 3 cm (the feet's resting height spread).
// With a true lifted track: the pose error at most half that without it (measured 5.8 against
// 103 mm: a wrong limb depth costs decimetres, the lifted term only the skeleton's mismatch), and
// the ground within 1 degree (the up direction given is exact; only the resting toes' ridge fit,
// weighted 5 degrees per 3 cm of scatter, can tilt it).
#include "grammar/init2d.h"
#include "grammar/fit2d.h"

#include <random>

#include <gtest/gtest.h>

#include "grammar/camera.h"
#include "grammar/errors.h"
#include "grammar/weights.h"
#include "test_walk.h"

namespace grammar {
namespace {

using test::walk;

const std::string kPosePrior = GRAMMAR_MODELS "/pose_prior.grmw";

const PosePrior& shipped_prior() {
  static const PosePrior prior = PosePrior::from_weight_file(read_weight_file(kPosePrior), kPosePrior);
  return prior;
}

// A camera 1.4 m up, 5 m from the walk's middle, pitched down a little, 1920 x 1080, f = 1400.
Camera test_camera(const MotionClip& clip) {
  Camera c;
  c.K << 1400, 0, 960, 0, 1400, 540, 0, 0, 1;
  Vec3 centre = clip.trans.colwise().mean().transpose();
  centre(2) = 0.9;
  const Vec3 eye = centre + Vec3(0.0, -5.0, 0.5);
  const Vec3 forward = (centre - eye).normalized(), right = forward.cross(Vec3::UnitZ()).normalized();
  const Vec3 down = forward.cross(right);
  c.R.row(0) = right.transpose();
  c.R.row(1) = down.transpose();
  c.R.row(2) = forward.transpose();
  c.t = -c.R * eye;
  return c;
}

// The walk's motion on the training data's mean skeleton (the one the 2D initialiser assumes), so
// that the tests measure the fit, not the difference between skeletons.
MotionClip on_mean_skeleton(MotionClip clip) {
  Offsets off = shipped_prior().bone_directions();
  for (int j = 1; j < kNumJoints; ++j) off.row(j) *= shipped_prior().mean_bone_lengths()(j);
  clip.offsets = off;
  update_joints(clip);
  return clip;
}

struct View {
  RowMatrix points, confidence, camera_joints;  // T x 44, T x 22, T x 66 (truth in the camera frame)
};

View view(const MotionClip& clip, const Camera& cam, double noise, uint32_t seed) {
  const int T = clip.num_frames();
  View v{RowMatrix(T, 44), RowMatrix::Ones(T, 22), RowMatrix(T, 66)};
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0.0, noise);
  for (int t = 0; t < T; ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 p = clip.joints.block<1, 3>(t, 3 * j).transpose();
      v.camera_joints.block<1, 3>(t, 3 * j) = (cam.R * p + cam.t).transpose();
      const Eigen::Vector2d uv = cam.project(p);
      v.points(t, 2 * j) = uv(0) + n(rng);
      v.points(t, 2 * j + 1) = uv(1) + n(rng);
    }
  return v;
}

Eigen::VectorXd all_weights() { return Eigen::VectorXd::Ones(22); }

// What a detector gives (grammar.io.keypoints' OpenPose BODY_25 mapping): no spine or collars; the
// hips, pelvis, neck, head and toes at half weight.
Eigen::VectorXd detector_weights() {
  Eigen::VectorXd w = Eigen::VectorXd::Ones(22);
  for (int j : {kSpine1, kSpine2, kSpine3, kLeftCollar, kRightCollar}) w(j) = 0.0;
  for (int j : {kPelvis, kLeftHip, kRightHip, kNeck, kHead, kLeftFoot, kRightFoot}) w(j) = 0.5;
  return w;
}

double mean_error(const RowMatrix& a, const RowMatrix& b) {
  double sum = 0;
  for (int t = 0; t < a.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) sum += (a.block<1, 3>(t, 3 * j) - b.block<1, 3>(t, 3 * j)).norm();
  return sum / (a.rows() * kNumJoints);
}

// Pelvis-centred error: the shape of the pose, without the depth.
double centred_error(const RowMatrix& a, const RowMatrix& b) {
  RowMatrix ca = a, cb = b;
  for (int t = 0; t < a.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      ca.block<1, 3>(t, 3 * j) -= a.block<1, 3>(t, 0);
      cb.block<1, 3>(t, 3 * j) -= b.block<1, 3>(t, 0);
    }
  return mean_error(ca, cb);
}

TEST(Camera, DefaultIntrinsicsAndProjection) {
  const Camera c = Camera::from_image_size(1920, 1080);
  EXPECT_EQ(c.K(0, 0), 1920);
  EXPECT_EQ(c.K(0, 2), 960);
  EXPECT_EQ(c.K(1, 2), 540);
  const Eigen::Vector2d uv = c.project(Vec3(0.5, -0.25, 2.0));
  EXPECT_NEAR(uv(0), 960 + 1920 * 0.25, 1e-9);
  EXPECT_NEAR(uv(1), 540 - 1920 * 0.125, 1e-9);
  EXPECT_THROW(Camera::from_image_size(0, 10), InvalidArgument);
}

// The walk clip (CMU 01_01) is forward jumps: its accelerations are well beyond the defaults'
// smoothness, which suit everyday motion (the benchmark's, eval/video.py), so these tests loosen it.
Init2DOptions jumping() {
  Init2DOptions o;
  o.translation_smoothness = 0.003;
  o.rotation_smoothness = 0.015;
  return o;
}

TEST(Initialiser2D, RecoversTheMotionInTheCameraFrameAtTheRightDepth) {
  REQUIRE_WALK();
  const MotionClip truth = on_mean_skeleton(slice(walk()->clip, 100, 190));
  const Camera cam = test_camera(truth);
  const View v = view(truth, cam, 3.0, 1);
  Init2DOptions o = jumping();
  o.height = skeleton_height(truth.offsets);  // the person's height is known
  const InitResult init = fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), o);
  ASSERT_TRUE(init.clip.joints.allFinite());
  // Monocular: limbs' depths are ambiguous, the body's distance follows from its size.
  EXPECT_LT(centred_error(init.clip.joints, v.camera_joints), 0.15);
  double depth = 0;
  for (int t = 0; t < 90; ++t) depth += std::abs(init.clip.trans(t, 2) / v.camera_joints(t, 2) - 1.0) / 90;
  EXPECT_LT(depth, 0.08);
  // Reprojected, the fit lies on the keypoints.
  double pixels = 0;
  for (int t = 0; t < 90; ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 p = init.clip.joints.block<1, 3>(t, 3 * j).transpose();
      pixels += (Eigen::Vector2d(cam.K(0, 0) * p(0) / p(2) + cam.K(0, 2), cam.K(1, 1) * p(1) / p(2) + cam.K(1, 2)) -
                 v.points.block<1, 2>(t, 2 * j).transpose()).norm();
    }
  EXPECT_LT(pixels / (90 * 22), 8.0);
}

TEST(Initialiser2D, OutliersAndGapsAreBorneRobustly) {
  REQUIRE_WALK();
  const MotionClip truth = on_mean_skeleton(slice(walk()->clip, 100, 190));
  const Camera cam = test_camera(truth);
  View v = view(truth, cam, 3.0, 2);
  Init2DOptions o = jumping();
  o.height = skeleton_height(truth.offsets);
  const double clean = centred_error(
      fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), o).clip.joints,
      v.camera_joints);
  std::mt19937 rng(3);
  std::uniform_int_distribution<int> frame(0, 89), joint(0, 21);
  std::uniform_real_distribution<double> far(-400, 400);
  for (int k = 0; k < 100; ++k) {  // 5% outliers, hundreds of pixels off, with full confidence
    const int t = frame(rng), j = joint(rng);
    v.points(t, 2 * j) += far(rng);
    v.points(t, 2 * j + 1) += far(rng);
  }
  const InitResult outliers = fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), o);
  Init2DOptions plain = o;
  plain.pixel_sigma = 1e6;  // Geman-McClure this wide is plain least squares
  const InitResult squares = fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), plain);
  const double robust = centred_error(outliers.clip.joints, v.camera_joints);
  EXPECT_LT(robust, clean + 0.05) << "clean " << clean;
  EXPECT_LT(robust, centred_error(squares.clip.joints, v.camera_joints) - 0.02);
  v.confidence.block(20, 0, 10, 22).setZero();  // a third of a second with nobody detected
  v.confidence.col(kLeftWrist).setZero();        // a joint never seen
  const InitResult gaps = fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), o);
  ASSERT_TRUE(gaps.clip.joints.allFinite());
  // Where the person was seen, the fit is about as good as with no gap (the left wrist, never
  // seen now, is left out of both); the gap is bridged by smoothness.
  auto seen_error = [&](const RowMatrix& joints) {
    RowMatrix a = joints.bottomRows(60), b = v.camera_joints.bottomRows(60);
    a.middleCols(3 * kLeftWrist, 3).setZero();
    b.middleCols(3 * kLeftWrist, 3).setZero();
    return centred_error(a, b);
  };
  EXPECT_LT(seen_error(gaps.clip.joints), seen_error(outliers.clip.joints) + 0.03) << "robust " << robust;
}

TEST(Initialiser2D, BadInputIsRefused) {
  const PosePrior& prior = PosePrior::standard_normal();
  const Mat3 K = Camera::from_image_size(640, 480).K;
  EXPECT_THROW(fit_initial_2d(RowMatrix(5, 40), RowMatrix::Ones(5, 22), all_weights(), K, 30, prior), InvalidArgument);
  EXPECT_THROW(fit_initial_2d(RowMatrix(5, 44), RowMatrix::Ones(4, 22), all_weights(), K, 30, prior), InvalidArgument);
  Mat3 bad = K;
  bad(0, 0) = -1;
  EXPECT_THROW(fit_initial_2d(RowMatrix::Zero(5, 44), RowMatrix::Ones(5, 22), all_weights(), bad, 30, prior),
               InvalidArgument);
  // Nobody seen at all.
  EXPECT_THROW(fit_initial_2d(RowMatrix::Zero(5, 44), RowMatrix::Zero(5, 22), all_weights(), K, 30, prior),
               InvalidArgument);
  Init2DOptions negative;
  negative.lifted_iterations = -1;
  EXPECT_THROW(fit_initial_2d(RowMatrix::Zero(5, 44), RowMatrix::Ones(5, 22), all_weights(), K, 30, prior, negative),
               InvalidArgument);
}

// The walk's true motion moved into a camera's frame (rigidly: trans, root and joints).
MotionClip in_camera(const MotionClip& clip, const Camera& cam) {
  MotionClip c = clip;
  for (int t = 0; t < c.num_frames(); ++t) {
    c.trans.row(t) = (cam.R * clip.trans.row(t).transpose() + cam.t).transpose();
    c.rotations.block<1, 3>(t, 0) =
        log_so3(cam.R * exp_so3(clip.rotations.block<1, 3>(t, 0).transpose())).transpose();
  }
  update_joints(c);
  return c;
}

// What a perfect lifter would give for the view: the true root-relative joints and up direction in
// the camera, the true depths and contacts.
LiftedTrack true_lifted(const MotionClip& truth, const Camera& cam) {
  const int T = truth.num_frames();
  const MotionClip c = in_camera(truth, cam);
  LiftedTrack l{RowMatrix(T, 66), Eigen::VectorXd(T), RowMatrix(T, 3), contact_labels(truth)};
  for (int t = 0; t < T; ++t) {
    for (int j = 0; j < kNumJoints; ++j) l.joints.block<1, 3>(t, 3 * j) = c.joints.block<1, 3>(t, 3 * j) - c.joints.block<1, 3>(t, 0);
    l.depth(t) = c.trans(t, 2);
    l.up.row(t) = (cam.R * Vec3::UnitZ()).transpose();
  }
  return l;
}

// The lifter's pose settles what pixels cannot: which way each limb points in depth. With a true
// lifted track the initialiser's pose comes out more than twice as near the truth, and the first
// ground follows the lifter's up direction.
TEST(Initialiser2D, ALiftedTrackSettlesTheDepthsAndTheGround) {
  REQUIRE_WALK();
  const MotionClip truth = on_mean_skeleton(slice(walk()->clip, 100, 190));
  const Camera cam = test_camera(truth);
  const View v = view(truth, cam, 3.0, 4);
  Init2DOptions o = jumping();
  o.height = skeleton_height(truth.offsets);
  const LiftedTrack lifted = true_lifted(truth, cam);
  const InitResult plain = fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), o);
  const InitResult guided =
      fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), o, {}, &lifted);
  const double before = centred_error(plain.clip.joints, v.camera_joints);
  const double after = centred_error(guided.clip.joints, v.camera_joints);
  std::printf("pelvis-centred joint error: %.1f mm without the lifted track, %.1f mm with it\n", 1e3 * before,
              1e3 * after);
  EXPECT_LT(after, 0.5 * before);
  const Plane g = estimate_ground_2d(guided.clip, &lifted);
  EXPECT_LT(std::acos(std::min(1.0, g.head<3>().dot(cam.R * Vec3::UnitZ()))) * 180 / M_PI, 1.0);
  LiftedTrack short_track = lifted;
  short_track.joints.conservativeResize(80, 66);
  EXPECT_THROW(fit_initial_2d(v.points, v.confidence, detector_weights(), cam.K, 30.0, shipped_prior(), o, {},
                              &short_track),
               InvalidArgument);
}

// The lifted pose as the initialiser's start: on a lifted track of the walk's own skeleton, taken
// 10% larger, every joint comes back where the track has it (times 1.1), to double rounding on
// metres (1e-9); the leaves (head, feet, wrists) turn nothing.
TEST(Initialiser2D, TheLiftedStartReproducesTheLiftedJoints) {
  REQUIRE_WALK();
  const MotionClip truth = on_mean_skeleton(slice(walk()->clip, 100, 130));
  const LiftedTrack lifted = true_lifted(truth, test_camera(truth));
  const Offsets larger = 1.1 * truth.offsets;
  for (int t = 0; t < lifted.frames(); t += 7) {
    const JointRotations aa = lifted_rotations(lifted, t, larger);
    const JointPositions p = forward_kinematics(Vec3::Zero(), aa, larger).positions;
    for (int j = 0; j < kNumJoints; ++j)
      EXPECT_LT((p.row(j) - 1.1 * lifted.joints.block<1, 3>(t, 3 * j)).norm(), 1e-9) << "frame " << t << ", joint " << j;
    for (int leaf : {kHead, kLeftFoot, kRightFoot, kLeftWrist, kRightWrist}) EXPECT_EQ(aa.row(leaf).norm(), 0.0);
  }
}

// The initialiser's depths wobble from frame to frame (the monocular scale): here each frame is
// moved along its ray by up to 10%, toes and all. The toes alone then tilt the plane; the lifter's
// up (here the true one) holds it, at 5 degrees against 3 cm of RMS scatter however many toes rest
// (measured 0.38 degrees, the legs' 2.79; 2.24 when the up was weighed against the toes' sum).
TEST(Ground2D, TheLiftersUpHoldsAgainstToesWhoseDepthsWobble) {
  REQUIRE_WALK();
  const MotionClip truth = slice(walk()->clip, 100, 250);
  const Camera cam = test_camera(truth);
  MotionClip seen = in_camera(truth, cam);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> wobble(0.9, 1.1);
  for (int t = 0; t < seen.num_frames(); ++t) seen.trans.row(t) *= wobble(rng);
  update_joints(seen);
  const Vec3 truth_n = cam.R * Vec3::UnitZ();
  const auto off = [&](const Plane& g) { return std::acos(std::min(1.0, g.head<3>().dot(truth_n))) * 180 / M_PI; };
  const LiftedTrack perfect = true_lifted(truth, cam);
  const double lifted = off(estimate_ground_2d(seen, &perfect));
  const double legs = off(estimate_ground_2d(seen));
  std::printf("ground normal off by %.2f degrees with the lifter's up, %.2f with the legs'\n", lifted, legs);
  EXPECT_LT(lifted, 1.0);
  EXPECT_GT(legs, 2.0 * lifted);
}

TEST(Ground2D, FindsTheFloorUnderTheTrueMotionInTheCamerasFrame) {
  REQUIRE_WALK();
  const MotionClip truth = slice(walk()->clip, 100, 250);
  const Camera cam = test_camera(truth);
  const Plane g = estimate_ground_2d(in_camera(truth, cam));
  const Vec3 n = g.head<3>(), truth_n = cam.R * Vec3::UnitZ();
  EXPECT_NEAR(n.norm(), 1.0, 1e-9);
  EXPECT_LT(std::acos(std::min(1.0, n.dot(truth_n))) * 180 / M_PI, 2.0);
  // The camera's height above the floor (the plane's offset, the lens at the origin).
  const double height = -(cam.R.transpose() * cam.t).z();
  EXPECT_NEAR(g(3), height, 0.03);
  EXPECT_THROW(estimate_ground_2d(MotionClip()), InvalidArgument);
}

}  // namespace
}  // namespace grammar
