// The initialiser: a per-frame fit of the skeleton to observed 3D joints (the paper's "VPoser-t"
// row, with the Gaussian-mixture pose prior of pose_prior.h in VPoser's place). The skeleton (rest
// offsets) is shared by the whole track; each frame has its root translation, root orientation and 21 local
// rotations; smoothness penalises accelerations. Ceres least squares with automatic derivatives,
// sparse over frames, so the cost is linear in the track's length. Missing joints (NaN) are
// masked out of the data term, not fitted.
//
//   InitResult init = fit_initial(observed, 30.0, prior);   // observed: T x 66, metres, z up
//   init.clip.joints                                         // T x 66 on the fitted skeleton
#pragma once

#include <functional>

#include "grammar/motion.h"
#include "grammar/pose_prior.h"

namespace grammar {

struct InitOptions {
  double joint_sigma = 0.04;             // m: the observation noise the data term assumes
  double pose_prior_weight = 1.0;        // on the pose prior's negative log-likelihood
  double translation_smoothness = 0.01;  // m per frame^2: sigma of the root's acceleration
  double rotation_smoothness = 0.05;     // rad per frame^2: sigma of each rotation's acceleration
  double rest_pose_sigma = 0.01;         // m: how far each rest offset may move from the prior's
                                         // (1 cm: 19.8 mm on validation, 5 cm: 23.6, fixed: 22.9)
  int max_iterations = 5;                // Levenberg-Marquardt iterations per solve: on 16
                                         // noisy validation pieces 5 leave 19.33 mm, 10 19.30,
                                         // in 57% of the time; the fit after them is as good
  double function_tolerance = 1e-6;      // stop when the cost changes by less than this share
  int chunk_frames = 300;  // longer tracks are solved in chunks of this many frames, with the
  int bone_frames = 240;   // the skeleton estimated first from this many frames spread over it
  int threads = 1;
};

struct InitResult {
  MotionClip clip;          // trans, rotations, joints on the fitted skeleton (offsets)
  int iterations = 0;       // summed over the solves
  double final_cost = 0.0;  // Ceres' 0.5 * sum of squared residuals, summed over the solves
  bool cancelled = false;   // the callback asked to stop; clip then holds the poses reached so far
};

// Called after every Levenberg-Marquardt iteration with the solve under way (0-based) and the
// number of solves (1, or 1 + the chunks of a long track); returning false stops the fit.
using InitCallback = std::function<bool(int solve, int solves)>;

// Fits the skeleton to observed joints (T x 66 rows of 22 x 3, NaN where missing) at frame rate
// fps. Throws InvalidArgument for a wrong shape, no frames, infinite values or a track with no
// observed joint at all. The skeleton's rest offsets are fitted too, held near the prior's rest
// pose (PosePrior::bone_directions and mean_bone_lengths), so that a rig that places its joints
// differently is followed without bending the rotations out of the training distribution.
InitResult fit_initial(const RowMatrix& observed, double fps, const PosePrior& prior,
                       const InitOptions& options = {}, const InitCallback& callback = {});

// The contact clean-up that ends a fit, with the initialiser's per-frame parametrisation and
// skeleton: where a contact joint's probability is over `threshold` it is held at its contact
// height and still from frame to frame (no sinking, floating or sliding), while every joint stays
// near the motion being cleaned and accelerations stay small. The floor is z = 0.
struct ContactCleanupOptions {
  double threshold = 0.5;              // a joint is in contact where its probability exceeds this
  double toe_height = 0.02;            // m: a resting toe joint's height (the floor's toe clearance,
                                       // the training data's median toe height in contact)
  double other_height = 0.08;          // m: other contact joints are held between 0 and their label
                                       // height (ContactOptions), the ankles at most this
  double stay_sigma = 0.02;            // m: how far a joint may move from the motion being cleaned
  double contact_sigma = 0.002;        // m: how closely contact heights are kept
  double slide_sigma = 0.002;          // m per frame: how still a joint in contact is kept
  double translation_smoothness = 0.01;  // as InitOptions
  double rotation_smoothness = 0.05;
  int max_iterations = 8;              // Levenberg-Marquardt iterations per chunk: on the example
                                       // walk's draft fit a toe landing at a contact's first frame
                                       // is 2.5 cm above its clearance after 4, 1.3 after 8, 1.2
                                       // after 30; 8 cost 0.6 s more than 4 there (of 3.3 s)
  int chunk_frames = 300;              // solved in chunks of this many frames
};

// The cleaned motion (clip's skeleton and frame rate); contacts is T x 9 (kContactJoints order).
// Throws InvalidArgument for mismatched sizes.
MotionClip clean_contacts(const MotionClip& clip, const RowMatrix& contacts,
                          const ContactCleanupOptions& options = {});

}  // namespace grammar
