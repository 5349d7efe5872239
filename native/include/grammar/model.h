// The transition model: a conditional VAE over one step of the motion state x (339) and the ground
// interaction state g (44). GraMMaR has a motion encoder q(z^m | x_{t-1}, x_t), an interaction
// encoder q(z^g | g_{t-1}, g_t), learned conditional priors p(z^m | x_{t-1}) and p(z^g | g_{t-1}),
// and one decoder p(x_t, g_t, c_t | z^m, z^g, x_{t-1}, g_{t-1}) with z re-fed to every layer. The
// HuMoR baseline is the same code with the interaction branch off: no z^g, no g in or out.
//
// States are in physical units in the canonical frame of the previous step (see state.h). The
// networks see them normalised by training-set statistics; the decoder predicts normalised
// residuals: axis-angle deltas that left-multiply the previous rotations, additive deltas for
// translation, velocities, joints and g, and absolute contact logits for the 9 contact joints.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "grammar/nn.h"
#include "grammar/state.h"
#include "grammar/weights.h"

namespace grammar {

constexpr int kResidualSize = 207;  // trans 3, velocity 3, root axis-angle 3, angular velocity 3,
                                    // 21 joint axis-angles 63, joints 66, joint velocities 66
constexpr const char* kModelFileKind = "grammar-motion-model";

struct ModelConfig {
  bool interaction = true;   // false: the HuMoR baseline
  int hidden = 256;          // width of the motion encoder and prior
  int depth = 2;             // their hidden layers
  int decoder_hidden = 256;
  int decoder_depth = 3;
  int interaction_hidden = 128;  // width of the interaction encoder and prior (same depth)
  int latent_motion = 48;        // HuMoR's latent size
  int latent_interaction = 16;
  std::string describe() const;  // one line, for logs and model cards
};

// Per-dimension mean and standard deviation of the inputs and of the decoder's residual targets.
struct Normalization {
  nn::Vector x_mean, x_std;    // 339
  nn::Vector g_mean, g_std;    // 44
  nn::Vector dx_mean, dx_std;  // 207
  nn::Vector dg_mean, dg_std;  // 44
};

// A batch of transitions, one per column, physical units, both states in x_prev's canonical frame.
struct Transitions {
  nn::Matrix x_prev, x_next;  // 339 x B
  nn::Matrix g_prev, g_next;  // 44 x B (ignored by the baseline)
  nn::Matrix contacts;        // 9 x B, 0/1 labels of the next step
  nn::Matrix offsets;         // 66 x B: each sample's bone offsets, 22 x 3 row-major
  int size() const { return static_cast<int>(x_prev.cols()); }
};

// The residual targets of a batch in physical units (kResidualSize x B): log(R_next R_prev^T) for
// the 22 rotations, differences for the rest.
nn::Matrix residual_targets(const nn::Matrix& x_prev, const nn::Matrix& x_next);

// The inverse: x_next from x_prev and physical residuals (exp(a) R_prev for rotations, sums for the rest).
nn::Matrix apply_residuals(const nn::Matrix& x_prev, const nn::Matrix& residuals);

// Conditioning noise for training: each column's x_prev and g_prev moved by Gaussian noise of
// u * scale times each dimension's per-frame change (the normalisation's residual standard
// deviations), u uniform in [0, 1] per column: rotations turned by a small rotation, the rest
// shifted. The targets stay, so the decoder learns to steer a state that is off back to the data.
void perturb_conditioning(Transitions* batch, const Normalization& normalization, double scale, uint64_t seed);

// Statistics of a set of transitions; standard deviations are floored (inputs at 1e-2, residuals
// at 1e-4) so that a constant dimension does not blow up.
Normalization compute_normalization(const Transitions& data);

struct LossWeights {
  nn::Scalar reconstruction_x = 1.0f;
  nn::Scalar reconstruction_g = 1.0f;
  nn::Scalar kl = 0.01f;                // the trainer anneals it from 0
  nn::Scalar consistency = 1.0f;        // predicted g against g recomputed from the predicted joints
  nn::Scalar contact = 1.0f;            // binary cross-entropy of the 9 contact logits
  nn::Scalar joint_consistency = 1.0f;  // predicted joints against FK of the predicted rotations
};

// Each term is a per-sample sum averaged over the batch; total is their weighted sum.
struct LossTerms {
  double reconstruction_x = 0, reconstruction_g = 0, kl_motion = 0, kl_interaction = 0;
  double consistency = 0, contact = 0, joint_consistency = 0, total = 0;
  LossTerms& operator+=(const LossTerms& o);
  LossTerms scaled(double s) const;
};

// LossTerms' fields by name: the one list that sums, scaling and the bindings go through.
inline constexpr std::pair<const char*, double LossTerms::*> kLossTermFields[] = {
    {"reconstruction_x", &LossTerms::reconstruction_x}, {"reconstruction_g", &LossTerms::reconstruction_g},
    {"kl_motion", &LossTerms::kl_motion},               {"kl_interaction", &LossTerms::kl_interaction},
    {"consistency", &LossTerms::consistency},           {"contact", &LossTerms::contact},
    {"joint_consistency", &LossTerms::joint_consistency}, {"total", &LossTerms::total}};

// The decoder's output in physical units.
struct Prediction {
  nn::Matrix x;               // 339 x B in the frame of the input step
  nn::Matrix g;               // 44 x B (the baseline: recomputed from x's joints)
  nn::Matrix contact_logits;  // 9 x B
};

struct Gaussian {
  nn::Matrix mean, log_var;  // latent x B
};

class MotionModel {
 public:
  MotionModel(const ModelConfig& config, const Normalization& normalization);
  // Seeded He initialisation; the output layers start small so training starts near identity.
  void init(uint64_t seed);

  const ModelConfig& config() const { return config_; }
  const Normalization& normalization() const { return norm_; }
  int latent_size() const { return config_.latent_motion + (config_.interaction ? config_.latent_interaction : 0); }

  Gaussian encode_motion(const nn::Matrix& x_prev, const nn::Matrix& x_next) const;
  Gaussian prior_motion(const nn::Matrix& x_prev) const;
  Gaussian encode_interaction(const nn::Matrix& g_prev, const nn::Matrix& g_next) const;
  Gaussian prior_interaction(const nn::Matrix& g_prev) const;
  // z is latent_size() x B: [z^m; z^g]. g_prev is ignored by the baseline. cache, if given,
  // keeps what decode_backward needs.
  struct DecodeCache {
    nn::Matrix x_prev, g_prev, out;
    nn::Mlp::Cache mlp;
  };
  Prediction decode(const nn::Matrix& z, const nn::Matrix& x_prev, const nn::Matrix& g_prev,
                    DecodeCache* cache = nullptr) const;
  // Gradients of a loss with respect to decode's inputs, from its gradients with respect to the
  // prediction (dx 339 x B, dg 44 x B, dlogits 9 x B; an empty matrix means zero). Parameter
  // gradients are not touched: this is the fitter's backward pass through one rollout step.
  struct DecodeGradient {
    nn::Matrix z, x_prev, g_prev;
  };
  DecodeGradient decode_backward(const DecodeCache& cache, const nn::Matrix& dx, const nn::Matrix& dg,
                                 const nn::Matrix& dlogits) const;

  // The fitter's dual prior: -log N(z | prior(x_prev, g_prev)) per sample (both branches summed),
  // with its gradients with respect to z, x_prev and g_prev. Parameter gradients are not touched.
  struct PriorTerm {
    nn::Vector nll;               // B
    nn::Matrix z, x_prev, g_prev;  // gradients
  };
  PriorTerm prior_nll(const nn::Matrix& z, const nn::Matrix& x_prev, const nn::Matrix& g_prev) const;

  // Forward and backward of the training loss on a batch with z drawn from the posteriors with
  // noise from noise_seed; gradients are added to parameters(). predicted, if given, receives
  // the decoder output (for scheduled sampling).
  LossTerms train_step(const Transitions& batch, const LossWeights& weights, uint64_t noise_seed,
                       Prediction* predicted = nullptr);
  // The same loss, forward only, with z the posterior mean.
  LossTerms evaluate(const Transitions& batch, const LossWeights& weights, Prediction* predicted = nullptr) const;

  nn::ParameterList parameters();
  int64_t parameter_count() { return nn::count_parameters(parameters()); }

  // The weight file: architecture in metadata, normalisation and parameters as tensors.
  WeightFile to_weight_file(const std::vector<std::pair<std::string, std::string>>& extra_metadata) const;
  // Checks the kind, the architecture keys and every tensor's shape; throws FileError naming the
  // file (source) and what is wrong.
  static MotionModel from_weight_file(const WeightFile& file, const std::string& source);

 private:
  // The training loss in parts (model.cpp): its forward half keeps what its backward half needs.
  struct Forward;
  LossTerms run(const Transitions& batch, const LossWeights& weights, const nn::Matrix* noise, bool backward,
                Prediction* predicted);
  void check_batch(const Transitions& batch) const;
  void encode_and_decode(const Transitions& batch, const nn::Matrix* noise, Forward* f) const;
  void output_losses(const Transitions& batch, const LossWeights& weights, Forward* f, LossTerms* loss) const;
  double joint_consistency_loss(const Transitions& batch, const LossWeights& weights, Forward* f) const;
  void backpropagate(bool sampled, Forward* f);
  nn::Matrix physical_residuals(const nn::Matrix& normalised) const;  // r * dx_std + dx_mean

  ModelConfig config_;
  Normalization norm_;
  nn::Mlp motion_encoder_, motion_prior_, interaction_encoder_, interaction_prior_, decoder_;
};

// Rewrites motion states predicted in the previous step's frame into their own canonical frame
// (what the next step takes as input). yaw and origin, if given, receive each column's
// previous-from-own frame rotation about z and origin, for tracking the motion in the world.
void recanonicalize(nn::Matrix* x, std::vector<Mat3>* yaw = nullptr, std::vector<Vec3>* origin = nullptr);

}  // namespace grammar
