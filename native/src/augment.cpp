#include "grammar/augment.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "grammar/errors.h"

namespace grammar {
namespace {

// Each joint's mirror partner: itself for the centre line, its other side for the rest.
constexpr std::array<int, kNumJoints> kMirror = {0,  2,  1,  3,  5,  4,  6,  8,  7,  9,  11,
                                                 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20};
// The same for the contact joints (kContactJoints order).
constexpr std::array<int, kNumContactJoints> kMirrorContact = {0, 2, 1, 4, 3, 6, 5, 8, 7};

JointPositions rest_positions(const Offsets& offsets) {
  return forward_kinematics(Vec3::Zero(), JointRotations::Zero(), offsets).positions;
}

Offsets offsets_of(const JointPositions& p) {
  Offsets o = Offsets::Zero();
  for (int j = 1; j < kNumJoints; ++j) o.row(j) = p.row(j) - p.row(kParents[j]);
  return o;
}

void check_range(const char* field, double value, double lo, double hi) {
  grammar::check_range("augment options", field, value, lo, hi);
}

}  // namespace

void AugmentOptions::validate() const {
  check_range("mirror_probability", mirror_probability, 0, 1);
  check_range("skeleton_probability", skeleton_probability, 0, 1);
  check_range("speed_probability", speed_probability, 0, 1);
  check_range("stature_min", stature_min, 0.5, 3.0);
  check_range("stature_max", stature_max, stature_min, 3.0);
  check_range("bone_jitter", bone_jitter, 0, 0.5);
  check_range("spine3_min", spine3_min, 0.0, 1.0);
  check_range("spine3_max", spine3_max, spine3_min, 1.0);
  check_range("collar_shift", collar_shift, 0, 0.9);
  check_range("speed_min", speed_min, 0.25, 4.0);
  check_range("speed_max", speed_max, speed_min, 4.0);
}

MotionClip mirror(const MotionClip& clip) {
  MotionClip m = clip;
  const int T = clip.num_frames();
  // Reflection M = diag(-1, 1, 1): points p -> M p; rotations R -> M R M, whose axis-angle is
  // -M w = (w_x, -w_y, -w_z).
  for (int j = 0; j < kNumJoints; ++j) {
    const int s = kMirror[j];
    m.offsets.row(j) << -clip.offsets(s, 0), clip.offsets(s, 1), clip.offsets(s, 2);
    for (int t = 0; t < T; ++t) {
      m.rotations(t, 3 * j) = clip.rotations(t, 3 * s);
      m.rotations(t, 3 * j + 1) = -clip.rotations(t, 3 * s + 1);
      m.rotations(t, 3 * j + 2) = -clip.rotations(t, 3 * s + 2);
    }
  }
  m.trans.col(0) = -clip.trans.col(0);
  update_joints(m);
  return m;
}

ContactLabels mirror_contacts(const ContactLabels& contacts) {
  ContactLabels m(contacts.rows(), kNumContactJoints);
  for (int c = 0; c < kNumContactJoints; ++c) m.col(c) = contacts.col(kMirrorContact[c]);
  return m;
}

Offsets sample_skeleton(const Offsets& base, const AugmentOptions& o, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  auto uniform = [&](double lo, double hi) { return lo + (hi - lo) * u(rng); };
  JointPositions p = rest_positions(base);
  // Trunk placement: spine3 slides along spine2 -> neck with the neck and collars where they are.
  const double f = uniform(o.spine3_min, o.spine3_max);
  p.row(kSpine3) = p.row(kSpine2) + f * (p.row(kNeck) - p.row(kSpine2));
  for (int side : {kLeftCollar, kRightCollar}) {
    const int shoulder = side == kLeftCollar ? kLeftShoulder : kRightShoulder;
    const double shift = uniform(-o.collar_shift, o.collar_shift);
    p.row(side) += shift * (p.row(shoulder) - p.row(side));
  }
  Offsets off = offsets_of(p);
  // Bone lengths, the same factor for a left bone and its right partner.
  std::array<double, kNumJoints> factor{};
  for (int j = 1; j < kNumJoints; ++j)
    factor[j] = kMirror[j] < j ? factor[kMirror[j]] : uniform(1.0 - o.bone_jitter, 1.0 + o.bone_jitter);
  for (int j = 1; j < kNumJoints; ++j) off.row(j) *= factor[j];
  // Stature, or (keep_leg_length) the base's leg length with the proportions drawn.
  off *= (uniform(o.stature_min, o.stature_max) - kCrownAndToeClearance) / (skeleton_height(off) - kCrownAndToeClearance);
  if (o.keep_leg_length) off *= leg_length(base) / leg_length(off);
  return off;
}

namespace {

// Gaps (frames without a value) filled by linear interpolation between their neighbours, held
// at the ends; zero everywhere when no frame has a value.
void fill_gaps(RowMatrix* v, const std::vector<bool>& known) {
  const int T = static_cast<int>(known.size());
  int last = -1;
  for (int t = 0; t <= T; ++t) {
    if (t < T && !known[t]) continue;
    for (int g = last + 1; g < t; ++g) {
      if (last < 0 && t == T) v->row(g).setZero();
      else if (last < 0) v->row(g) = v->row(t);
      else if (t == T) v->row(g) = v->row(last);
      else v->row(g) = v->row(last) + (v->row(t) - v->row(last)) * (double(g - last) / (t - last));
    }
    last = t;
  }
}

}  // namespace

MotionClip with_skeleton(const MotionClip& clip, const Offsets& offsets) {
  const int T = clip.num_frames();
  const double s = leg_length(offsets) / std::max(1e-6, leg_length(clip.offsets));
  MotionClip c = clip;
  c.offsets = offsets;
  c.trans *= s;
  update_joints(c);
  // Bones scaled unequally turn planted feet into skating ones. Each frame's root moves by the
  // mean offset of the planted ankles and toes (the original's labels) from where the scaled
  // original has them; frames with no planted foot interpolate, and the path is smoothed over a
  // few frames so that the switch between feet does not jerk.
  const ContactLabels planted = contact_labels(clip);
  RowMatrix delta = RowMatrix::Zero(T, 3);
  std::vector<bool> known(T, false);
  for (int t = 0; t < T; ++t) {
    int n = 0;
    for (int k = 3; k <= 6; ++k) {  // contact columns of the ankles and toes
      if (planted(t, k) < 0.5) continue;
      const int j = kContactJoints[k];
      delta.row(t) += s * clip.joints.block<1, 3>(t, 3 * j) - c.joints.block<1, 3>(t, 3 * j);
      ++n;
    }
    if (n) delta.row(t) /= n, known[t] = true;
  }
  fill_gaps(&delta, known);
  c.trans += gaussian_filter(delta, 1.5);
  update_joints(c);
  shift_vertically(c, -estimate_floor(c));
  return c;
}

MotionClip change_speed(const MotionClip& clip, double factor) {
  if (!(factor > 0) || !std::isfinite(factor))
    throw InvalidArgument("change_speed: factor must be positive, got " + std::to_string(factor));
  MotionClip faster = clip;
  faster.fps = clip.fps * factor;
  return resample(faster, clip.fps);
}

AugmentedClip augment(const MotionClip& clip, const AugmentOptions& o, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  AugmentedClip a;
  a.clip = clip;
  if (u(rng) < o.speed_probability) {
    const double factor = std::exp(std::log(o.speed_min) + (std::log(o.speed_max) - std::log(o.speed_min)) * u(rng));
    if (clip.num_frames() / factor >= 3.0) {
      a.clip = change_speed(clip, factor);
      a.speed = factor;
    }
  }
  if (u(rng) < o.skeleton_probability) a.clip = with_skeleton(a.clip, sample_skeleton(clip.offsets, o, rng));
  if (u(rng) < o.mirror_probability) {
    a.clip = mirror(a.clip);
    a.mirrored = true;
  }
  a.contacts = contact_labels(a.clip);
  return a;
}

}  // namespace grammar
