// Motion clips made by hand for the tests of motion.h and state.h: the template body driven by
// functions of time, and the elementary rotations they are built from.
#pragma once

#include <functional>

#include "grammar/motion.h"

namespace grammar::test {

constexpr double kPi = 3.14159265358979323846;


// A clip of the template body: trans(t) and, per joint, a rotation matrix as functions of the time
// in seconds; joints by FK.
inline MotionClip make_clip(int frames, double fps, const std::function<Vec3(double)>& trans,
                            const std::function<Mat3(int, double)>& rotation) {
  MotionClip clip;
  clip.fps = fps;
  clip.offsets = template_offsets();
  clip.trans.resize(frames, 3);
  clip.rotations.resize(frames, 3 * kNumJoints);
  for (int t = 0; t < frames; ++t) {
    const double time = t / fps;
    clip.trans.row(t) = trans(time).transpose();
    for (int j = 0; j < kNumJoints; ++j) clip.rotations.block<1, 3>(t, 3 * j) = log_so3(rotation(j, time)).transpose();
  }
  update_joints(clip);
  return clip;
}

}  // namespace grammar::test
