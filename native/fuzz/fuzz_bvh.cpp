// libFuzzer target for the BVH reader: any bytes either parse into a consistent motion (which
// forward kinematics then walks) or are refused with grammar::FileError. Anything else, an
// escaping exception of another type, a sanitizer report or a broken invariant, is a crash.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "grammar/bvh.h"
#include "grammar/errors.h"

namespace {

// Aborts (a crash libFuzzer records) when a promise of parse_bvh does not hold.
void require(bool ok) {
  if (!ok) std::abort();
}

void check(const grammar::BvhMotion& m) {
  require(!m.joints.empty() && m.joints[0].parent == -1);
  require(std::isfinite(m.frame_time) && m.frame_time > 0.0);
  int channels = 0;
  for (size_t j = 0; j < m.joints.size(); ++j) {
    const grammar::BvhJoint& joint = m.joints[j];
    require(j == 0 || (joint.parent >= 0 && joint.parent < static_cast<int>(j)));
    require(joint.offset.allFinite());
    require(joint.first_channel == channels || joint.channels.empty());
    channels += static_cast<int>(joint.channels.size());
  }
  require(m.num_channels() == channels);
  require(m.frames.allFinite());
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  grammar::BvhMotion motion;
  try {
    motion = grammar::parse_bvh(text, "fuzz.bvh");
  } catch (const grammar::FileError&) {
    return 0;  // refused, as documented
  }
  check(motion);
  const grammar::BvhPoses poses = grammar::bvh_forward_kinematics(motion);
  require(poses.num_frames == motion.num_frames());
  return 0;
}
