// Training the motion model: the transitions of a set of clips, and the trainer with its schedule
// (teacher forcing, then scheduled sampling, then full autoregressive rollouts), KL annealing,
// validation every epoch, the best weights kept, and checkpoints to resume from. Epoch e's
// shuffling and noise come from (seed, e), so a resumed run repeats the uninterrupted one.
//
//   TransitionSet train, val;
//   train.add_clip(clip, contacts);                  // 30 Hz, floor at z = 0
//   MotionModel model(ModelConfig{}, compute_normalization(train.all()));
//   model.init(options.seed);
//   Trainer trainer(std::move(model), train, val, options);
//   trainer.run([](const TrainProgress& p) { return true; });
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "grammar/augment.h"
#include "grammar/model.h"

namespace grammar {

// Every transition (x_t, x_{t+1}, g_t, g_{t+1}, contacts_{t+1}) of a set of clips, one per column.
class TransitionSet {
 public:
  // Adds the T - 1 transitions of a clip (30 Hz, floor at z = 0) with its T x 9 contact labels.
  void add_clip(const MotionClip& clip, const ContactLabels& contacts);
  // The same for many clips at once (states computed in parallel, storage grown once).
  void add_clips(const std::vector<const MotionClip*>& clips, const std::vector<const ContactLabels*>& contacts);
  int num_clips() const { return static_cast<int>(clip_start_.size()); }
  int size() const { return static_cast<int>(x_prev_.cols()); }
  // Transitions t such that t, ..., t + steps - 1 follow each other within one clip.
  std::vector<int> window_starts(int steps) const;
  // The transitions with the given indices, as a batch.
  Transitions gather(const std::vector<int>& indices) const;
  Transitions all() const;
  // An evenly spaced subset of at most n transitions (a fixed validation batch).
  std::vector<int> spread(int n) const;

 private:
  nn::Matrix x_prev_, x_next_, g_prev_, g_next_, contacts_, offsets_;
  std::vector<int> clip_start_, clip_size_;
};

// The clips a training run draws its epochs from, each with a weight: the number of augmented
// copies of it that one epoch sees (a fraction is a chance of one more copy). Weights above 1 let a
// small data source count for more than its share of frames.
class TrainingClips {
 public:
  void add(const MotionClip& clip, const ContactLabels& contacts, double weight = 1.0);
  int size() const { return static_cast<int>(clips_.size()); }
  // One epoch's transitions: every copy of every clip augmented anew (augment.h), from
  // (seed, clip, copy), so the set does not depend on the number of threads.
  TransitionSet sample(const AugmentOptions& options, uint64_t seed) const;

 private:
  std::vector<MotionClip> clips_;
  std::vector<ContactLabels> contacts_;
  std::vector<double> weights_;
};

struct TrainOptions {
  int epochs = 30;
  int teacher_forcing_epochs = 6;     // inputs are always the true previous state
  int scheduled_sampling_epochs = 12; // the chance of feeding back the prediction rises from 0 to 1
                                      // (then every later epoch rolls out fully)
  int rollout_steps = 10;             // consecutive transitions per sequence
  int batch_sequences = 100;          // sequences per update (HuMoR: 200 x 10 steps)
  int windows_per_epoch = 0;          // 0: one window per rollout_steps transitions
  float learning_rate = 1e-3f;        // Adam, cosine decay to learning_rate / 20
  float kl_weight = 0.01f;            // reached after kl_anneal_epochs, from 0
  int kl_anneal_epochs = 8;
  float clip_norm = 10.0f;            // gradient norm limit
  LossWeights weights;                // weights.kl is replaced by the annealed value
  AugmentOptions augment;             // drawn anew every epoch (with TrainingClips only)
  double conditioning_noise = 0.0;    // perturb_conditioning's scale, on every step's inputs
  uint64_t seed = 1;
  int validation_transitions = 20000;
  std::string checkpoint_path;        // written after every epoch when not empty
  std::string best_path;              // the weights with the lowest rollout validation loss
  std::vector<std::pair<std::string, std::string>> metadata;  // copied into the weight files
};

struct EpochReport {
  int epoch = 0;                 // 1-based
  double seconds = 0;            // this epoch's wall time
  double sampling_probability = 0, kl_weight = 0, learning_rate = 0, gradient_norm = 0;
  LossTerms train, validation;   // validation: one step, posterior mean, full KL weight
  LossTerms validation_rollout;  // the same over rollout_steps steps feeding back predictions
  bool best = false;             // lowest validation_rollout.total so far
};

struct TrainProgress {
  int epoch = 0, epochs = 0, step = 0, steps = 0;  // step within the epoch, 1-based
  double elapsed = 0, eta = 0;                     // seconds
  const EpochReport* report = nullptr;             // set at the end of each epoch
};

class Trainer {
 public:
  // The sets must outlive the trainer.
  Trainer(MotionModel model, const TransitionSet& train, const TransitionSet& validation, TrainOptions options);
  // Epochs drawn from clips: each epoch trains on clips.sample(options.augment, (seed, epoch)).
  Trainer(MotionModel model, const TrainingClips& clips, const TransitionSet& validation, TrainOptions options);
  // Restores model, optimiser and epoch from a checkpoint written with the same options.
  void resume(const std::string& checkpoint_path);

  // Trains the remaining epochs. progress is called after every update; returning false stops
  // after saving a checkpoint (Ctrl-C in Python).
  std::vector<EpochReport> run(const std::function<bool(const TrainProgress&)>& progress);

  // Validation loss of the current model (posterior mean, full KL weight): one step from true
  // states, and averaged over rollouts of rollout_steps steps that feed back the predictions
  // (what the fitter does), which picks the best epoch.
  LossTerms validate();
  LossTerms validate_rollout();
  MotionModel& model() { return model_; }
  int epoch() const { return epoch_; }
  double best_validation() const { return best_; }

  // One update on a fixed batch of sequences, for benchmarks and tests: returns the loss.
  LossTerms step(const std::vector<int>& starts, double sampling_probability, float kl_weight, uint64_t seed,
                 float* gradient_norm = nullptr);

 private:
  void setup();  // checks the options; the optimiser, the windows and the validation indices
  void save_checkpoint(const std::string& path);
  void draw_epoch(int epoch);  // with clips_: the epoch's augmented set and its windows

  MotionModel model_;
  const TrainingClips* clips_ = nullptr;
  TransitionSet drawn_;          // the current epoch's set, with clips_
  int drawn_epoch_ = -1;
  const TransitionSet* train_;   // what the epoch trains on: the given set or drawn_
  const TransitionSet& val_;
  TrainOptions options_;
  nn::ParameterList params_;
  std::unique_ptr<nn::Adam> adam_;
  std::vector<int> windows_, val_indices_;
  int epoch_ = 0;  // epochs done
  double best_ = 1e300;
  double elapsed_ = 0;  // seconds trained, over resumes
};

// The validation loss over rollouts of `steps` steps that feed back the predictions (latents at
// the posterior means), from at most max_transitions / steps windows spread over the set.
LossTerms rollout_loss(MotionModel& model, const TransitionSet& set, int steps, int max_transitions,
                       const LossWeights& weights);

}  // namespace grammar
