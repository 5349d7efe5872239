// Retargeting BVH rigs onto SMPL-22: rig tables, units, joint frames, alignment and per-frame IK.
#include "grammar/retarget.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Cholesky>

#include "grammar/errors.h"

namespace grammar {
namespace {

// An SMPL joint as a point of the source rig, a + w (b - a), and the source joint whose frame
// gives its rotation (its twist, and the first guess of its swing).
struct PointSpec {
  const char* a;
  const char* b;  // nullptr when w == 0
  double w;
  const char* frame;
};

struct RigSpec {
  Rig rig;
  const char* name;
  std::array<const char*, 3> signature;  // joints whose presence identifies the rig
  std::array<PointSpec, kNumJoints> points;
};

// Tables in SMPL joint order: pelvis, left_hip, right_hip, spine1, left_knee, right_knee, spine2,
// left_ankle, right_ankle, spine3, left_foot, right_foot, neck, left_collar, right_collar, head,
// left_shoulder, right_shoulder, left_elbow, right_elbow, left_wrist, right_wrist.
const RigSpec kRigs[] = {
    {Rig::kBandaiNamco, "bandai_namco", {"joint_Root", "UpperLeg_L", "Toes_R"},
     {{{"Hips", nullptr, 0, "Hips"}, {"UpperLeg_L", nullptr, 0, "UpperLeg_L"},
       {"UpperLeg_R", nullptr, 0, "UpperLeg_R"}, {"Spine", nullptr, 0, "Spine"},
       {"LowerLeg_L", nullptr, 0, "LowerLeg_L"}, {"LowerLeg_R", nullptr, 0, "LowerLeg_R"},
       {"Spine", "Chest", 0.5, "Spine"}, {"Foot_L", nullptr, 0, "Foot_L"}, {"Foot_R", nullptr, 0, "Foot_R"},
       {"Chest", nullptr, 0, "Chest"}, {"Toes_L", nullptr, 0, "Toes_L"}, {"Toes_R", nullptr, 0, "Toes_R"},
       {"Neck", nullptr, 0, "Neck"}, {"Shoulder_L", nullptr, 0, "Shoulder_L"},
       {"Shoulder_R", nullptr, 0, "Shoulder_R"}, {"Head", nullptr, 0, "Head"},
       {"UpperArm_L", nullptr, 0, "UpperArm_L"}, {"UpperArm_R", nullptr, 0, "UpperArm_R"},
       {"LowerArm_L", nullptr, 0, "LowerArm_L"}, {"LowerArm_R", nullptr, 0, "LowerArm_R"},
       {"Hand_L", nullptr, 0, "Hand_L"}, {"Hand_R", nullptr, 0, "Hand_R"}}}},
    {Rig::kCmuDaz, "cmu_daz", {"abdomen", "lThigh", "rShin"},
     {{{"hip", nullptr, 0, "hip"}, {"lThigh", nullptr, 0, "lThigh"}, {"rThigh", nullptr, 0, "rThigh"},
       {"hip", "abdomen", 0.5, "hip"}, {"lShin", nullptr, 0, "lShin"}, {"rShin", nullptr, 0, "rShin"},
       {"abdomen", nullptr, 0, "abdomen"}, {"lFoot", nullptr, 0, "lFoot"}, {"rFoot", nullptr, 0, "rFoot"},
       {"chest", nullptr, 0, "chest"}, {"lFoot", "lFoot_end", 0.75, "lFoot"},
       {"rFoot", "rFoot_end", 0.75, "rFoot"}, {"neck", nullptr, 0, "neck"},
       {"lCollar", nullptr, 0, "lCollar"}, {"rCollar", nullptr, 0, "rCollar"}, {"head", nullptr, 0, "head"},
       {"lShldr", nullptr, 0, "lShldr"}, {"rShldr", nullptr, 0, "rShldr"},
       {"lForeArm", nullptr, 0, "lForeArm"}, {"rForeArm", nullptr, 0, "rForeArm"},
       {"lHand", nullptr, 0, "lHand"}, {"rHand", nullptr, 0, "rHand"}}}},
    {Rig::kCmu3dsMax, "cmu_3dsmax", {"LHipJoint", "LeftHip", "Chest2"},
     {{{"Hips", nullptr, 0, "Hips"}, {"LeftHip", nullptr, 0, "LeftHip"}, {"RightHip", nullptr, 0, "RightHip"},
       {"Chest", nullptr, 0, "Chest"}, {"LeftKnee", nullptr, 0, "LeftKnee"},
       {"RightKnee", nullptr, 0, "RightKnee"}, {"Chest2", nullptr, 0, "Chest2"},
       {"LeftAnkle", nullptr, 0, "LeftAnkle"}, {"RightAnkle", nullptr, 0, "RightAnkle"},
       {"Chest2", "Neck", 0.35, "lowerneck"}, {"LeftToe", nullptr, 0, "LeftToe"},
       {"RightToe", nullptr, 0, "RightToe"}, {"Neck", nullptr, 0, "Neck"},
       {"LeftCollar", "LeftShoulder", 0.4, "LeftCollar"}, {"RightCollar", "RightShoulder", 0.4, "RightCollar"},
       {"Head", nullptr, 0, "Head"}, {"LeftShoulder", nullptr, 0, "LeftShoulder"},
       {"RightShoulder", nullptr, 0, "RightShoulder"}, {"LeftElbow", nullptr, 0, "LeftElbow"},
       {"RightElbow", nullptr, 0, "RightElbow"}, {"LeftWrist", nullptr, 0, "LeftWrist"},
       {"RightWrist", nullptr, 0, "RightWrist"}}}},
    {Rig::kCmuMotionBuilder, "cmu_motionbuilder", {"LHipJoint", "LeftUpLeg", "Spine1"},
     {{{"Hips", nullptr, 0, "Hips"}, {"LeftUpLeg", nullptr, 0, "LeftUpLeg"},
       {"RightUpLeg", nullptr, 0, "RightUpLeg"}, {"Spine", nullptr, 0, "Spine"},
       {"LeftLeg", nullptr, 0, "LeftLeg"}, {"RightLeg", nullptr, 0, "RightLeg"},
       {"Spine", "Spine1", 0.5, "Spine"}, {"LeftFoot", nullptr, 0, "LeftFoot"},
       {"RightFoot", nullptr, 0, "RightFoot"}, {"Spine1", nullptr, 0, "Spine1"},
       {"LeftToeBase", nullptr, 0, "LeftToeBase"}, {"RightToeBase", nullptr, 0, "RightToeBase"},
       {"Neck1", nullptr, 0, "Neck"}, {"LeftShoulder", "LeftArm", 0.4, "LeftShoulder"},
       {"RightShoulder", "RightArm", 0.4, "RightShoulder"}, {"Head", nullptr, 0, "Head"},
       {"LeftArm", nullptr, 0, "LeftArm"}, {"RightArm", nullptr, 0, "RightArm"},
       {"LeftForeArm", nullptr, 0, "LeftForeArm"}, {"RightForeArm", nullptr, 0, "RightForeArm"},
       {"LeftHand", nullptr, 0, "LeftHand"}, {"RightHand", nullptr, 0, "RightHand"}}}},
};

const RigSpec& spec_of(Rig rig) {
  for (const RigSpec& s : kRigs)
    if (s.rig == rig) return s;
  GRAMMAR_ASSERT(false);
  return kRigs[0];
}

int require_joint(const BvhMotion& m, const char* name) {
  int i = m.find(name);
  if (i < 0) throw FileError(m.source, 0, std::string("rig is missing joint '") + name + "'");
  return i;
}

// BVH files are y up; the library is z up: (x, y, z) -> (x, -z, y).
const Mat3 kYupToZup = (Mat3() << 1, 0, 0, 0, 0, -1, 0, 1, 0).finished();

// Columns of a right-handed frame whose `primary` axis is along p and whose `secondary` axis is
// as close to s as it can be. False when s is (nearly) parallel to p.
bool build_frame(int primary, const Vec3& p, int secondary, const Vec3& s, Mat3& frame) {
  const double np = p.norm();
  if (np < 1e-9) return false;
  const Vec3 a = p / np;
  Vec3 b = s - s.dot(a) * a;
  if (b.norm() < 1e-3 * std::max(1.0, s.norm())) return false;
  b.normalize();
  const int third = 3 - primary - secondary;
  // Right-handed: column k+1 = column k+2 x column k (indices mod 3).
  frame.col(primary) = a;
  frame.col(secondary) = b;
  frame.col(third) = ((secondary + 1) % 3 == third) ? Vec3(a.cross(b)) : Vec3(b.cross(a));
  return true;
}

using Points = std::array<Vec3, kNumJoints>;

// The frame each SMPL joint would have if its local axes were the rest pose's, from the joint
// positions alone, and how much to trust it (0: undefined in this frame). Leaves return 0.
double geometric_frame(int j, const Points& p, Mat3& frame) {
  const Vec3 lateral_hips = p[kRightHip] - p[kLeftHip];
  const Vec3 lateral_shoulders = p[kRightShoulder] - p[kLeftShoulder];
  const Vec3 torso_up = p[kNeck] - p[kSpine3];
  auto hinge = [&](int upper, int mid, int lower, bool right_arm, double& weight) {
    const Vec3 a = p[upper] - p[mid], f = p[lower] - p[mid];
    const Vec3 n = right_arm ? Vec3(f.cross(a)) : Vec3(a.cross(f));
    const double denom = a.norm() * f.norm();
    weight = denom > 0 ? std::pow(n.norm() / denom, 2) : 0.0;
    return n;
  };
  double w = 1.0;
  bool ok = false;
  switch (j) {
    case kPelvis: ok = build_frame(0, lateral_hips, 2, p[kSpine1] - p[kPelvis], frame); break;
    case kSpine1: ok = build_frame(2, p[kSpine2] - p[kSpine1], 0, lateral_hips, frame); break;
    case kSpine2:
      ok = build_frame(2, p[kSpine3] - p[kSpine2], 0, lateral_hips + lateral_shoulders, frame);
      break;
    case kSpine3: ok = build_frame(2, torso_up, 0, lateral_shoulders, frame); break;
    case kNeck: ok = build_frame(2, p[kHead] - p[kNeck], 0, lateral_shoulders, frame); break;
    case kLeftCollar: ok = build_frame(0, p[kLeftCollar] - p[kLeftShoulder], 2, torso_up, frame); break;
    case kRightCollar: ok = build_frame(0, p[kRightShoulder] - p[kRightCollar], 2, torso_up, frame); break;
    case kLeftShoulder: case kLeftElbow: {
      const Vec3 n = hinge(kLeftShoulder, kLeftElbow, kLeftWrist, false, w);
      const int child = j == kLeftShoulder ? kLeftElbow : kLeftWrist;
      ok = build_frame(0, p[j] - p[child], 2, n, frame);
      break;
    }
    case kRightShoulder: case kRightElbow: {
      const Vec3 n = hinge(kRightShoulder, kRightElbow, kRightWrist, true, w);
      const int child = j == kRightShoulder ? kRightElbow : kRightWrist;
      ok = build_frame(0, p[child] - p[j], 2, n, frame);
      break;
    }
    case kLeftHip: case kRightHip: case kLeftKnee: case kRightKnee: {
      const bool left = j == kLeftHip || j == kLeftKnee;
      const int hip = left ? kLeftHip : kRightHip, knee = left ? kLeftKnee : kRightKnee;
      const int ankle = left ? kLeftAnkle : kRightAnkle;
      const Vec3 n = hinge(hip, knee, ankle, false, w);
      const int child = (j == hip) ? knee : ankle;
      ok = build_frame(2, p[j] - p[child], 0, n, frame);
      break;
    }
    case kLeftAnkle: ok = build_frame(1, p[kLeftFoot] - p[kLeftAnkle], 2, p[kLeftKnee] - p[kLeftAnkle], frame); break;
    case kRightAnkle: ok = build_frame(1, p[kRightFoot] - p[kRightAnkle], 2, p[kRightKnee] - p[kRightAnkle], frame); break;
    default: return 0.0;  // head, toes, wrists: no child to orient them
  }
  return ok ? w : 0.0;
}

// Chooses metres per file unit so that the body has the template's proportions in metres.
double pick_unit(const std::vector<Points>& raw) {
  const Offsets tmpl = template_offsets();
  auto size_of = [](const auto& bone) {
    const int chain[] = {kLeftKnee, kLeftAnkle, kSpine1, kSpine2, kSpine3, kNeck, kHead};
    double s = 0;
    for (int j : chain) s += bone(j);
    return s;
  };
  const double target = size_of([&](int j) { return tmpl.row(j).norm(); });
  std::vector<double> sizes;
  for (const Points& p : raw) sizes.push_back(size_of([&](int j) { return (p[j] - p[kParents[j]]).norm(); }));
  std::nth_element(sizes.begin(), sizes.begin() + sizes.size() / 2, sizes.end());
  const double median = sizes[sizes.size() / 2];
  const double candidates[] = {1.0, 0.01, 0.0254, 2.54 / 45.0, 0.001};
  double best = candidates[0], best_err = std::numeric_limits<double>::infinity();
  for (double u : candidates) {
    const double err = std::abs(std::log(median * u / target));
    if (err < best_err) best = u, best_err = err;
  }
  return best;
}

// Gauss-Newton on the local rotations of one frame so that FK meets the target points; the
// damping keeps what the positions cannot see (limb twist) at the first guess.
void refine_frame(std::array<Mat3, kNumJoints>& locals, const Vec3& trans, const Offsets& offsets,
                  const Points& target) {
  constexpr int kParams = 3 * kNumJoints;
  for (int iter = 0; iter < 6; ++iter) {
    const FkResult fk = forward_kinematics(trans, locals, offsets);
    Eigen::Matrix<double, 3 * kNumJoints, 1> r;
    double worst = 0;
    for (int k = 0; k < kNumJoints; ++k) {
      r.segment<3>(3 * k) = fk.positions.row(k).transpose() - target[k];
      worst = std::max(worst, r.segment<3>(3 * k).norm());
    }
    if (worst < 1e-5) return;
    Eigen::Matrix<double, 3 * kNumJoints, kParams> J = Eigen::Matrix<double, 3 * kNumJoints, kParams>::Zero();
    for (int k = 1; k < kNumJoints; ++k) {
      const Vec3 pk = fk.positions.row(k).transpose();
      for (int j = kParents[k]; j >= 0; j = kParents[j]) {
        // R_j <- R_j exp(d): p_k moves by G_j (d x G_j^T (p_k - p_j)).
        const Vec3 rel = fk.globals[j].transpose() * (pk - fk.positions.row(j).transpose());
        J.block<3, 3>(3 * k, 3 * j) = -fk.globals[j] * hat(rel);
      }
    }
    Eigen::Matrix<double, kParams, kParams> H = J.transpose() * J;
    H.diagonal().array() += 1e-4;
    const Eigen::Matrix<double, kParams, 1> step = -H.ldlt().solve(J.transpose() * r);
    for (int j = 0; j < kNumJoints; ++j) locals[j] = locals[j] * exp_so3(step.segment<3>(3 * j));
  }
}

}  // namespace

const char* rig_name(Rig rig) { return spec_of(rig).name; }

Rig detect_rig(const BvhMotion& motion) {
  std::string looked_for;
  for (const RigSpec& s : kRigs) {
    bool all = true;
    for (const char* name : s.signature) all = all && motion.find(name) >= 0;
    if (all) return s.rig;
    looked_for += std::string(looked_for.empty() ? "" : "; ") + s.name + " (" + s.signature[0] + ", " +
                  s.signature[1] + ", " + s.signature[2] + ")";
  }
  throw FileError(motion.source, 0, "unknown rig: found none of the joint sets " + looked_for);
}

namespace {

// The rig's 22 points and the source joints' frames per frame, in Z-up (the file's units).
struct SourcePoints {
  std::vector<Points> points;
  std::vector<std::array<Mat3, kNumJoints>> frames;
};

SourcePoints source_points(const BvhMotion& motion, const RigSpec& spec) {
  struct Resolved { int a, b, frame; double w; };
  std::array<Resolved, kNumJoints> idx;
  for (int j = 0; j < kNumJoints; ++j) {
    const PointSpec& ps = spec.points[j];
    idx[j] = {require_joint(motion, ps.a), ps.b ? require_joint(motion, ps.b) : -1,
              require_joint(motion, ps.frame), ps.w};
  }
  const BvhPoses poses = bvh_forward_kinematics(motion);
  const int total = motion.num_frames();
  SourcePoints s{std::vector<Points>(total), std::vector<std::array<Mat3, kNumJoints>>(total)};
  for (int t = 0; t < total; ++t) {
    for (int j = 0; j < kNumJoints; ++j) {
      Vec3 q = poses.position(t, idx[j].a);
      if (idx[j].b >= 0) q += idx[j].w * (poses.position(t, idx[j].b) - q);
      s.points[t][j] = kYupToZup * q;
      s.frames[t][j] = kYupToZup * poses.rotation(t, idx[j].frame);
    }
  }
  return s;
}

// The first frame kept: after the added T-pose, and the snap out of it, which can take a few
// frames at 120 Hz (0 when nothing is trimmed).
int first_kept_frame(const RowMatrix& source, double fps, bool trim_tpose) {
  if (!trim_tpose) return 0;
  const int total = static_cast<int>(source.rows());
  int begin = first_motion_frame(source);
  const Eigen::VectorXi glitch = glitch_frames(source, fps);
  for (int t = 1; t < std::min<int>(total, static_cast<int>(std::ceil(fps))); ++t)
    if (glitch(t)) begin = std::max(begin, t);
  return begin >= total ? 0 : begin;
}

// Global rotations of frames [begin, begin + T): source frame times a constant alignment per
// joint, parents first.
std::vector<std::array<Mat3, kNumJoints>> aligned_globals(const SourcePoints& s, int begin, int T) {
  std::vector<std::array<Mat3, kNumJoints>> globals(T);
  for (int j = 0; j < kNumJoints; ++j) {
    Mat3 sum = Mat3::Zero();
    double weight = 0;
    for (int t = 0; t < T; ++t) {
      Mat3 frame;
      const double w = geometric_frame(j, s.points[begin + t], frame);
      if (w > 0) sum += w * s.frames[begin + t][j].transpose() * frame, weight += w;
    }
    if (weight < 1e-6) {  // a leaf, or a limb that never bends: local rotation identity on average
      GRAMMAR_ASSERT(j > 0);
      sum.setZero();
      for (int t = 0; t < T; ++t) sum += s.frames[begin + t][j].transpose() * globals[t][kParents[j]];
    }
    const Mat3 align = project_to_rotation(sum);
    for (int t = 0; t < T; ++t) globals[t][j] = s.frames[begin + t][j] * align;
  }
  return globals;
}

// Headers store the frame time rounded (0.0083333 for 120 Hz): snap to the whole rate it meant.
// The CMU salsa takes' readme claims 60 Hz, but at the header's 120 Hz they already have the
// fastest hands and feet of all the CMU dances (median 1.1 m/s, ankle rhythm 2.1 Hz); at 60 Hz
// that would be 4 steps a second per foot, so the header is the rate we trust.
double clip_rate(const BvhMotion& motion, double requested) {
  const double header_fps = 1.0 / motion.frame_time;
  const double rounded = std::round(header_fps);
  return requested > 0 ? requested : (std::abs(header_fps - rounded) < 1e-3 * header_fps ? rounded : header_fps);
}

}  // namespace

RetargetResult retarget_bvh(const BvhMotion& motion, const RetargetOptions& options) {
  if (!(options.fps >= 0) || !std::isfinite(options.fps))  // inf crashed the resampling below
    throw InvalidArgument("retarget: fps must be 0 (the header's rate) or a positive frame rate, got " +
                          std::to_string(options.fps));
  RetargetResult result;
  result.rig = detect_rig(motion);
  if (motion.num_frames() < 1) throw FileError(motion.source, 0, "the file has no frames");
  SourcePoints src = source_points(motion, spec_of(result.rig));
  std::vector<Points>& raw = src.points;
  const int total = motion.num_frames();
  result.unit = options.unit > 0 ? options.unit : pick_unit(raw);
  for (Points& p : raw)
    for (Vec3& q : p) q *= result.unit;

  RowMatrix source(total, 3 * kNumJoints);
  for (int t = 0; t < total; ++t)
    for (int j = 0; j < kNumJoints; ++j) source.block<1, 3>(t, 3 * j) = raw[t][j].transpose();
  const int begin = first_kept_frame(source, 1.0 / motion.frame_time, options.trim_tpose);
  result.trimmed_frames = begin;
  const int T = total - begin;
  result.source_joints = source.bottomRows(T);
  const std::vector<std::array<Mat3, kNumJoints>> globals = aligned_globals(src, begin, T);

  MotionClip& clip = result.clip;
  clip.fps = clip_rate(motion, options.fps);
  clip.offsets.setZero();
  for (int j = 1; j < kNumJoints; ++j) {
    Vec3 sum = Vec3::Zero();
    for (int t = 0; t < T; ++t)
      sum += globals[t][kParents[j]].transpose() * (raw[begin + t][j] - raw[begin + t][kParents[j]]);
    clip.offsets.row(j) = (sum / T).transpose();
  }

  clip.trans.resize(T, 3);
  clip.rotations.resize(T, 3 * kNumJoints);
#pragma omp parallel for schedule(dynamic, 64)
  for (int t = 0; t < T; ++t) {
    std::array<Mat3, kNumJoints> locals;
    locals[0] = globals[t][0];
    for (int j = 1; j < kNumJoints; ++j) locals[j] = globals[t][kParents[j]].transpose() * globals[t][j];
    const Vec3 trans = raw[begin + t][kPelvis];
    refine_frame(locals, trans, clip.offsets, raw[begin + t]);
    clip.trans.row(t) = trans.transpose();
    for (int j = 0; j < kNumJoints; ++j) clip.rotations.block<1, 3>(t, 3 * j) = log_so3(locals[j]).transpose();
  }
  update_joints(clip);
  return result;
}

}  // namespace grammar
