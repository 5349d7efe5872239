// The test-time optimiser: fits the motion model's latents z^m, z^g of every step, the initial
// state and the bone lengths so that the decoder's autoregressive rollout matches observed 3D
// joints, under the dual prior and HuMoR's regularisers. Gradients are reverse mode through the
// whole rollout (network, re-canonicalisation, world tracking, forward kinematics); L-BFGS is
// Ceres' GradientProblemSolver. Long tracks are cut into overlapping windows that are optimised
// side by side (one matrix product per step for all of them) and cross-faded where they overlap.
//
// Frames: observations are in a world whose ground is z = 0 (fit_joints3d moves any other plane
// there and back); the rollout runs in the canonical frame of each step (state.h) and is tracked
// in that world by a yaw angle and an origin per step.
//
//   FitResult r = fit_joints3d(model, prior, observed, Plane(0, 0, 1, 0));   // observed: T x 66, 30 Hz
//   r.clip.joints, r.contacts                                               // T x 66, T x 9
#pragma once

#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "grammar/camera.h"
#include "grammar/data_term.h"
#include "grammar/init.h"
#include "grammar/model.h"

namespace grammar {

// Weights of the loss terms. Each term is a sum over frames (and joints) in metres, m/s and nats;
// the defaults are HuMoR's for noisy 3D joints (DESIGN.md) except the data's, and
// prior_consistency is GraMMaR's. The data weighs 3, not HuMoR's 1: at 1 the prior pulls the
// rollout off the joints (validation pieces: MPJPE-G 17.6 mm against the initialiser's 19.7; at 3
// it is 15.0, at 10 15.0 with 15% more acceleration; the test split then gave 15.7 against 20.3;
// docs/RESULTS.md, "The fit's weights").
struct FitWeights {
  double data = 3.0;               // |FK joint - observed|^2
  double motion_prior = 1e-3;      // -log N(z_t | prior(x_{t-1}, g_{t-1})), both branches
  double initial_prior = 1e-3;     // pose prior cost of the initial state's body rotations
  double joint_consistency = 1.0;  // |decoded joint - FK joint|^2
  double bone_length = 10.0;       // (|decoded bone| - bone length)^2
  double contact_velocity = 1.0;   // p(contact) |world displacement per frame|^2, 9 contact joints
  double contact_height = 1.0;     // p(contact) (height above the contact height, or below 0)^2;
                                   // p is the decoder's and gets gradients too, as in HuMoR
  double prior_consistency = 1.0;  // |g_t - g(x_t)|^2: interaction state against decoded joints
  double camera_tilt = 0.0;        // the data term's prior on its own parameters (DataTerm::
                                   // parameter_prior): for 2D keypoints the camera's tilt away
                                   // from the first ground estimate, in squared radians
};

// FitWeights' fields by name: the one list that validation, the bindings and reports go through.
inline constexpr std::pair<const char*, double FitWeights::*> kFitWeightFields[] = {
    {"data", &FitWeights::data},
    {"motion_prior", &FitWeights::motion_prior},
    {"initial_prior", &FitWeights::initial_prior},
    {"joint_consistency", &FitWeights::joint_consistency},
    {"bone_length", &FitWeights::bone_length},
    {"contact_velocity", &FitWeights::contact_velocity},
    {"contact_height", &FitWeights::contact_height},
    {"prior_consistency", &FitWeights::prior_consistency},
    {"camera_tilt", &FitWeights::camera_tilt}};

struct FitOptions {
  FitWeights weights;
  // Frames per rollout; longer tracks are cut into windows, each starting from the initialiser's
  // state (multiple shooting). A rollout strays from motion unlike the training data within a
  // second or two, so 1 s windows keep it near the track. On a sixteenth of the test clips,
  // 30 frames against 90: noisy 3D joints 18.0 mm against 19.4, 3 of 84 windows falling back
  // against 4 of 21; video, 2 of 21 clips falling back against 7, the ground 6.3 degrees off
  // against 7.8 (docs/RESULTS.md).
  int window = 30;
  int overlap = 10;            // frames shared by neighbouring windows, cross-faded in the result
  int warmup_frames = 15;      // stage 1 fits the rollout of the first frames only, then of
  int warmup_iterations = 30;  // twice as many and so on, this many L-BFGS iterations each
  // Stage 2: all frames, this many L-BFGS iterations keeping lbfgs_rank correction pairs. On 16
  // noisy validation pieces (python -m grammar.eval.sweep noisy, docs/RESULTS.md "Speed"), rank
  // 20 (Ceres' default) for 300 iterations left 14.82 mm, rank 200 for 120 iterations 14.27 in
  // 47% of the evaluations; rank 100 for 100 iterations 14.89. 150 iterations, not 120, since
  // 2026-12-25: on 54 validation pieces 13.95 mm against 14.34 (paired -0.39 +- 0.09), on CMU
  // motion of another rig held out of training and the benchmark (Debian's 01_01 and 01_03, 165
  // fits) 22.79 against 23.72, 0.865 of the initialiser's against 0.900; 180 iterations gave
  // 14.03 on validation, and under 200 windows of 3 of the 165 CMU fits ran away (docs/RESULTS.md
  // "This round: keeping the prior's rollouts").
  int iterations = 150;
  int lbfgs_rank = 200;
  // Windows optimised together, as one L-BFGS problem. The schedule above was chosen on 90-frame
  // pieces, 4 windows; a batch of 32 shares one line search and needs more iterations. On a
  // 3,000-frame test track (bench/fit_speed.py's; 150 windows): batches of 4 gave 18.85 mm and no
  // fallback in 78 s, of 8 19.97 mm and 2 in 69 s, of 32 20.76 mm and 6 in 56 s (rank 20 for 300
  // iterations, 32 a batch: 19.51 mm and 2 in 91 s). Memory is bounded by this x window, and
  // L-BFGS keeps 2 x lbfgs_rank vectors of the batch's parameters (about 2,000 doubles a window).
  int batch_windows = 4;
  InitOptions init;            // the initialiser's options
  // The rollout starts from the initialiser's motion smoothed by a Gaussian of this many frames:
  // its accelerations are otherwise about 3x those of real motion, which the model never saw.
  double start_smoothing = 2.0;
  // A window whose fitted joints end up further from the observations than this times the
  // initialiser's (on average) ran away; it keeps the initialiser's motion (FitResult::fallbacks,
  // FitResult::window_reports).
  double fallback_ratio = 1.1;
  // The motion model knows bodies of its training data's size: a body of other proportions it
  // can follow, one 15% larger or smaller it cannot (its rollouts drift off from the first
  // frame). So the rollout fit runs on the motion scaled about the ground's origin until the
  // initialiser's legs are as long as the mean skeleton's (leg_length of mean_skeleton), and the
  // result is scaled back (FitResult::body_scale). false fits at the input's size.
  bool normalise_size = true;
  // A track that is one window long also fits its bone lengths (FitWeights::bone_length keeps
  // them near the decoded joints'). With several windows the bones stay the initialiser's, so that
  // the windows' skeletons agree where they are cross-faded.
  bool single_window_bones = true;
  // The fitted motion is finally cleaned where it touches the ground (clean_contacts in init.h):
  // feet at their contact height and still while in contact.
  bool clean_contacts = true;
  ContactCleanupOptions cleanup;

  // Throws InvalidArgument naming the field, its value and the range it must be in: window >= 2,
  // 0 <= overlap < window, iterations, warm-up and batch sizes not negative (batch_windows >= 1),
  // start_smoothing >= 0, fallback_ratio >= 0, every weight >= 0. The fits call it first.
  void validate() const;
};

// What the optimiser reports after each L-BFGS iteration; return false to cancel.
struct FitReport {
  int batch = 0, batches = 0;  // windows are optimised in batches
  int stage = 0;               // 0: the initialiser (batch: its solve), 1: warm-up, 2: all frames
  int iteration = 0;
  int iterations = 0;          // the stage's budget of iterations (0 for the initialiser)
  double cost = 0.0;
  int stage_index = 0, stages = 0;  // which of the batch's solves this is (warm-ups first), of how many
};
using FitCallback = std::function<bool(const FitReport&)>;

// Seconds spent, summed over all batches.
struct FitTimings {
  double initialiser = 0, forward = 0, backward = 0, solver = 0, cleanup = 0, total = 0;
  int evaluations = 0;
  // Window-steps of the rollout (one window's decoder and priors on one frame after its first)
  // run forward and back, summed over evaluations: with the networks' multiply-adds per step,
  // the FLOP rate (bench/fit_speed.py).
  int64_t forward_steps = 0, backward_steps = 0;
};

// What became of one rollout window: its fitted rollout kept, or the initialiser's motion kept in
// its place, and why.
enum class WindowOutcome {
  kKept,       // the fitted rollout
  kRanAway,    // its data error ended above FitOptions::fallback_ratio times the initialiser's
  kNonFinite,  // the rollout or its data error came out NaN or infinite
  kCancelled,  // the callback stopped the fit before the window was done
  kNotFitted,  // no rollout iterations (FitOptions::iterations 0) or a track under 2 frames
};

// What the solver did with one window, from Ceres's summaries of the stages of its batch. The
// windows of a batch are solved as one problem, so they share the termination and iterations.
struct FitSummary {
  std::string termination = "not solved";  // the last stage's termination type and Ceres's message
  int stages = 0;                          // warm-up stages and the full one that ran
  int iterations = 0;                      // L-BFGS iterations over all of them
  // The window's loss (weighted terms, all frames) at the starting and the final parameters.
  double initial_cost = std::numeric_limits<double>::quiet_NaN();
  double final_cost = std::numeric_limits<double>::quiet_NaN();
};

struct WindowReport {
  WindowOutcome outcome = WindowOutcome::kKept;
  // Mean data error of the fitted rollout over the initialiser's (metres or pixels, as the data
  // term's); NaN where it was not measured.
  double error_ratio = std::numeric_limits<double>::quiet_NaN();
  FitSummary summary;
  bool kept() const { return outcome == WindowOutcome::kKept; }
};

// The outcome in words: "kept", "ran away: data error 3.2 times the initialiser's",
// "non-finite rollout", "cancelled", "not fitted".
std::string describe(const WindowReport& window);

struct FitResult {
  MotionClip clip;     // the fitted motion in the input's world frame, at the input's rate
  RowMatrix contacts;  // T x 9 contact probabilities (kContactJoints order)
  InitResult init;     // the initialiser's motion (also the result when the model is null)
  FitTimings timings;
  bool cancelled = false;  // the callback stopped it: clip holds the initialiser's motion
  int windows = 0;         // rollout windows (0 when the model is null: no prior)
  int fallbacks = 0;       // of which kept the initialiser's motion: those whose report is not kept
  double body_scale = 1.0;  // the input's size over the size the rollout was fitted at (normalise_size)
  std::vector<WindowReport> window_reports;  // one per window, in time order
};

// A cheap check, run before every fit, that a motion model's rollouts are sane: the model rolls
// out `frames` steps from a body standing still (the prior's mean skeleton in its rest pose, toes
// on the floor) with the latents the fit starts from (the encoders' means, in closed loop), and
// no joint may get further than distance_limit from where it started or move faster than
// speed_limit. The shipped models stay within a fifth of both; weights that are garbage (a
// layer scaled or negated) give non-finite numbers or joints that fly off within a few steps.
struct RolloutCheck {
  int frames = 0;
  double distance_limit = 0, speed_limit = 0;  // m, m/s
  double max_distance = 0;  // m: the furthest any joint got from its starting place
  double max_speed = 0;     // m/s: the fastest any joint moved between two steps
  std::string problem;      // empty when the rollout is sane, else what is wrong, in words
  bool ok() const { return problem.empty(); }
};
RolloutCheck check_rollout(const MotionModel* model, const PosePrior& prior);

// The loss terms of one evaluation, summed over windows, before weighting.
struct FitTerms {
  double data = 0, motion_prior = 0, initial_prior = 0, joint_consistency = 0, bone_length = 0;
  double contact_velocity = 0, contact_height = 0, prior_consistency = 0, camera_tilt = 0, total = 0;
  FitTerms& operator+=(const FitTerms& o);
};

// FitTerms' fields by name (the weighted terms are FitWeights' names, and "total").
inline constexpr std::pair<const char*, double FitTerms::*> kFitTermFields[] = {
    {"data", &FitTerms::data},
    {"motion_prior", &FitTerms::motion_prior},
    {"initial_prior", &FitTerms::initial_prior},
    {"joint_consistency", &FitTerms::joint_consistency},
    {"bone_length", &FitTerms::bone_length},
    {"contact_velocity", &FitTerms::contact_velocity},
    {"contact_height", &FitTerms::contact_height},
    {"prior_consistency", &FitTerms::prior_consistency},
    {"camera_tilt", &FitTerms::camera_tilt},
    {"total", &FitTerms::total}};

inline FitTerms& FitTerms::operator+=(const FitTerms& o) {
  for (const auto& [name, field] : kFitTermFields) this->*field += o.*field;
  return *this;
}

// The objective of a batch of windows of equal length: parameters, value and gradient.
// Parameters of window b, contiguous: initial state (trans 3, root axis-angle 3, body axis-angle
// 63, trans velocity 3, root angular velocity 3, joint velocities 66), bone lengths 21 (along the
// window's bone directions: its initialiser's skeleton), then the
// latents of steps 1 .. T-1 (latent_size() each). After all windows' come the data term's own
// parameters (data_term.h: a Keypoints2DTerm's camera, 3; none for 3D joints).
class RolloutObjective {
 public:
  // Where the initial state's parts start among a window's parameters (the layout above).
  static constexpr int kPTrans = 0, kPRoot = 3, kPBody = 6, kPTransVel = kPBody + 3 * kNumBodyJoints,
                       kPRootAngVel = kPTransVel + 3, kPJointVel = kPRootAngVel + 3;
  static constexpr int kStateParameters = kPJointVel + 3 * kNumJoints;  // 141
  static constexpr int kBoneParameters = kNumBodyJoints;

  // windows: observed joints, T x 66 each (NaN where missing), ground at z = 0: the data term is
  // a Joints3DTerm of them until set_data_term replaces it. The model and prior must outlive the
  // objective. optimise_bones false holds the bone lengths (zero gradient).
  RolloutObjective(const MotionModel* model, const PosePrior& prior, const std::vector<RowMatrix>& windows,
                   const FitWeights& weights, bool optimise_bones = true);
  ~RolloutObjective();
  RolloutObjective(const RolloutObjective&) = delete;
  RolloutObjective& operator=(const RolloutObjective&) = delete;

  // Another data term (e.g. Keypoints2DTerm), for as many windows of as many frames. Its own
  // parameters follow the windows' (data_parameters). Throws InvalidArgument for other sizes.
  void set_data_term(std::unique_ptr<DataTerm> term);
  const DataTerm& data_term() const { return *data_; }
  // Threads for one rollout step: forward, the prior beside the decoder; backward, the halves of
  // each large decoder layer's W^T dy (2 to 8 windows). Eigen::nbThreads() at construction unless
  // set here. 1 runs the networks on the calling thread; more than 2 gain nothing here (the
  // per-window loops of a batch of 8 or more windows use them all).
  void set_step_threads(int n) { step_threads_ = n; }

  int windows() const { return data_->windows(); }
  int frames() const { return frames_; }
  int parameters_per_window() const { return kStateParameters + kBoneParameters + (frames_ - 1) * latent_; }
  int num_parameters() const { return windows() * parameters_per_window() + data_->num_parameters(); }
  // Where the data term's own parameters start in a parameter vector (after the windows').
  const double* data_parameters(const double* parameters) const {
    return parameters + static_cast<Eigen::Index>(windows()) * parameters_per_window();
  }

  // Starting parameters from initialiser motions of the windows (same frames as the
  // observations): their initial states, bone lengths (along their skeletons' bone directions,
  // which the objective keeps from here on; CMU 01_01 fits at 42 mm this way and at 125 mm on the
  // prior's directions), and latents encoded in closed loop (the
  // encoders' means for the step from the rollout's previous state to the initialiser's next).
  Eigen::VectorXd initial_parameters(const std::vector<MotionClip>& init);
  // Re-encodes the latents of steps [begin, end) in closed loop from the rollout as the
  // parameters now make it; each window keeps the new latents only where they lower its objective
  // over the first `end` frames. Used when a staged fit extends its horizon.
  void reencode(double* parameters, const std::vector<MotionClip>& init, int begin, int end);

  // The loss of the rollout over the first `frames` frames (all when <= 0), and its gradient when
  // gradient is not null (num_parameters() numbers).
  double evaluate(const double* parameters, double* gradient, int frames = 0);
  const FitTerms& last_terms() const { return terms_; }
  // Each window's loss (its weighted terms) over all frames at these parameters.
  std::vector<double> window_costs(const double* parameters);
  const FitTimings& timings() const { return timings_; }

  // The rolled-out motion of every window (trans, rotations, FK joints in the window's world) and
  // the contact probabilities (T x 9; frame 0 copies frame 1's).
  void motions(const double* parameters, std::vector<MotionClip>* clips, std::vector<RowMatrix>* contacts);

 private:
  struct Step;
  void forward(const double* parameters, int frames);
  void first_step(const double* parameters, std::vector<FitTerms>* per_window);
  void rollout_step(const double* parameters, int t, std::vector<FitTerms>* per_window);
  double weighted_total(const FitTerms& terms) const;
  // Reverse mode over the first `frames` steps, window by window within each step.
  struct Adjoint;
  void backward(const double* parameters, int frames, double* gradient);
  void backward_window(const double* parameters, int t, int b, Adjoint* adjoint, double* window_gradient);
  JointPositions world_gradient(int t, int b, Adjoint* adjoint);
  void decoded_state_backward(int t, int b, const double* x_hat, const double* lengths, double* dx_hat,
                              JointPositions* dfk, double* dlengths, Adjoint* adjoint) const;
  void initial_state_backward(const double* window_parameters, const double* dx_hat, const Vec3& dtrans,
                              const std::array<Mat3, kNumJoints>& dlocals, double* window_gradient) const;

  const MotionModel* model_;
  const PosePrior& prior_;
  std::unique_ptr<DataTerm> data_;
  FitWeights weights_;
  bool optimise_bones_;
  int frames_ = 0, latent_ = 0, step_threads_ = 1;
  std::vector<Step> steps_;
  FitTerms terms_;
  std::vector<FitTerms> window_terms_;
  std::vector<Offsets> directions_;  // each window's bone directions (its initialiser's skeleton)
  FitTimings timings_;
};

// The whole fit of a track of observed joints (T x 66, NaN where missing) at 30 Hz on a known
// ground plane: the initialiser, then the rollout optimisation window by window. model null
// returns the initialiser's motion (`--prior none`). Throws InvalidArgument for bad input, and
// for a model that fails check_rollout.
FitResult fit_joints3d(const MotionModel* model, const PosePrior& prior, const RowMatrix& observed,
                       const Plane& ground = Plane(0, 0, 1, 0), const FitOptions& options = {},
                       const FitCallback& callback = nullptr);

// Window starts for a track of T frames: every window - overlap frames, the last one ending at T.
std::vector<int> window_starts(int frames, int window, int overlap);

}  // namespace grammar
