// Training-data augmentation: the same captured motion as other people, rigs, handedness and
// speeds would give it. Each transform keeps the floor at z = 0 and re-derives the contact labels
// with motion.h's labeller, the one the data set was labelled with.
//
//   std::mt19937_64 rng(seed);
//   Offsets bones = sample_skeleton(clip.offsets, options, rng);   // a sampled body and rig
//   MotionClip other = with_skeleton(mirror(clip), bones);           // left-handed, on that body
//   AugmentedClip a = augment(clip, options, rng);                    // all of it at random
#pragma once

#include <random>

#include "grammar/motion.h"

namespace grammar {

// How much each transform varies a clip; the defaults switch every transform off.
struct AugmentOptions {
  // Mirroring across the body's sagittal plane (left and right joints swapped, x negated).
  double mirror_probability = 0.0;
  // Another skeleton (sample_skeleton), the motion's local rotations re-posed on it.
  double skeleton_probability = 0.0;
  double stature_min = 1.45, stature_max = 2.0;  // m: skeleton_height, sampled uniformly
  // Then scaled back to the base skeleton's leg length, so that only the proportions vary: the
  // model is never shown a body of another size, because the fit presents every body at the
  // training data's leg length (FitOptions::normalise_size). Sizes alone wreck the shipped
  // model's rollouts (docs/MODEL.md, "Generalisation"); the proportions can be learnt.
  bool keep_leg_length = true;
  double bone_jitter = 0.12;                     // each bone's length times U[1 - j, 1 + j]
  // Where spine3 (the chest joint the neck and collars hang from) sits between spine2 and the
  // neck, as a fraction of that segment: rigs and keypoint sets differ most here (CMU's rigs put
  // it low, 0.27 m below the neck, where Bandai Namco's is 0.10 m).
  double spine3_min = 0.1, spine3_max = 0.8;
  // Each collar moves along its collar-to-shoulder bone by up to this fraction of the bone,
  // toward the shoulder or away from it.
  double collar_shift = 0.4;
  // Playback speed: the clip resampled as if played factor times faster, factor log-uniform.
  double speed_probability = 0.0;
  double speed_min = 0.8, speed_max = 1.25;

  bool any() const { return mirror_probability > 0 || skeleton_probability > 0 || speed_probability > 0; }
  // Throws InvalidArgument naming the field and value of any option out of its range.
  void validate() const;
};

// The mirror image: x negated, left and right joints (and their bones and rotations) swapped.
// FK of the result is exactly the mirrored joints of the input.
MotionClip mirror(const MotionClip& clip);
// Contact labels of the mirrored clip: left and right columns swapped.
ContactLabels mirror_contacts(const ContactLabels& contacts);

// A skeleton drawn around `base`: spine3 and the collars moved (options above), each bone's
// length jittered (left and right alike), and the whole scaled to a sampled stature, then (by
// default) back to base's leg length. Bone directions in the rest pose stay those of base, except
// the trunk's, which follow the moved joints.
Offsets sample_skeleton(const Offsets& base, const AugmentOptions& options, std::mt19937_64& rng);

// The clip's local rotations re-posed on other bones. The root's path is scaled by the ratio of
// the new to the old rest-pose pelvis height above the feet, so that strides scale with the legs;
// then each frame's root is moved so that the feet planted in the original (its contact labels)
// stay where the scaled original has them, since unequally scaled bones would make them skate;
// last, the clip is moved vertically so its floor (estimate_floor) is z = 0 again.
MotionClip with_skeleton(const MotionClip& clip, const Offsets& offsets);

// The clip played `factor` times faster (factor > 1: fewer frames), resampled at its own rate.
MotionClip change_speed(const MotionClip& clip, double factor);

struct AugmentedClip {
  MotionClip clip;
  ContactLabels contacts;  // re-derived from clip (contact_labels)
  bool mirrored = false;
  double speed = 1.0;      // 1: not resampled
};

// Speed, then skeleton, then mirror, each with its probability; contacts re-derived at the end.
// A clip that would come out under 2 frames keeps its speed.
AugmentedClip augment(const MotionClip& clip, const AugmentOptions& options, std::mt19937_64& rng);

}  // namespace grammar
