#include "grammar/train.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numeric>

#include "grammar/errors.h"

namespace grammar {

using nn::Matrix;

namespace {
uint64_t mix(uint64_t seed, uint64_t a, uint64_t b = 0) {
  uint64_t h = seed * 0x9E3779B97F4A7C15ull ^ (a + 0x632BE59BD9B4E019ull) * 0xBF58476D1CE4E5B9ull;
  h ^= (b + 1) * 0x94D049BB133111EBull;
  h ^= h >> 31;
  return h;
}
}  // namespace

// ---- TransitionSet ----

void TransitionSet::add_clip(const MotionClip& clip, const ContactLabels& contacts) {
  add_clips({&clip}, {&contacts});
}

void TransitionSet::add_clips(const std::vector<const MotionClip*>& clips,
                              const std::vector<const ContactLabels*>& contacts) {
  if (clips.size() != contacts.size()) throw InvalidArgument("add_clips: one set of contact labels per clip");
  const int C = static_cast<int>(clips.size());
  for (int c = 0; c < C; ++c) {
    const int T = clips[c]->num_frames();
    if (T < 2) throw InvalidArgument("a training clip needs at least 2 frames, got " + std::to_string(T));
    if (contacts[c]->rows() != T)
      throw InvalidArgument("contact labels: expected " + std::to_string(T) + " x 9, got " +
                            std::to_string(contacts[c]->rows()) + " x 9");
  }
  std::vector<int> at(C + 1, size());
  for (int c = 0; c < C; ++c) at[c + 1] = at[c] + clips[c]->num_frames() - 1;
  auto grow = [&](Matrix& m, int rows) { m.conservativeResize(rows, at[C]); };
  grow(x_prev_, kMotionStateSize);
  grow(x_next_, kMotionStateSize);
  grow(g_prev_, kInteractionStateSize);
  grow(g_next_, kInteractionStateSize);
  grow(contacts_, kNumContactJoints);
  grow(offsets_, 3 * kNumJoints);
#pragma omp parallel for schedule(dynamic)
  for (int c = 0; c < C; ++c) {
    const MotionClip& clip = *clips[c];
    const int n = at[c + 1] - at[c];
    RowMatrix prev, next;
    transition_states(clip, &prev, &next);
    const RowMatrix g = interaction_states(clip);
    x_prev_.middleCols(at[c], n) = prev.transpose().cast<nn::Scalar>();
    x_next_.middleCols(at[c], n) = next.transpose().cast<nn::Scalar>();
    g_prev_.middleCols(at[c], n) = g.topRows(n).transpose().cast<nn::Scalar>();
    g_next_.middleCols(at[c], n) = g.bottomRows(n).transpose().cast<nn::Scalar>();
    contacts_.middleCols(at[c], n) = contacts[c]->bottomRows(n).transpose().cast<nn::Scalar>();
    const Eigen::Map<const Eigen::Matrix<double, 3 * kNumJoints, 1>> off(clip.offsets.data());
    offsets_.middleCols(at[c], n) = off.cast<nn::Scalar>().replicate(1, n);
  }
  for (int c = 0; c < C; ++c) {
    clip_start_.push_back(at[c]);
    clip_size_.push_back(at[c + 1] - at[c]);
  }
}

std::vector<int> TransitionSet::window_starts(int steps) const {
  std::vector<int> starts;
  for (size_t c = 0; c < clip_start_.size(); ++c)
    for (int t = 0; t + steps <= clip_size_[c]; ++t) starts.push_back(clip_start_[c] + t);
  return starts;
}

Transitions TransitionSet::gather(const std::vector<int>& indices) const {
  const int B = static_cast<int>(indices.size());
  Transitions t;
  t.x_prev.resize(kMotionStateSize, B);
  t.x_next.resize(kMotionStateSize, B);
  t.g_prev.resize(kInteractionStateSize, B);
  t.g_next.resize(kInteractionStateSize, B);
  t.contacts.resize(kNumContactJoints, B);
  t.offsets.resize(3 * kNumJoints, B);
  for (int b = 0; b < B; ++b) {
    const int i = indices[b];
    if (i < 0 || i >= size()) throw InvalidArgument("transition index " + std::to_string(i) + " out of range");
    t.x_prev.col(b) = x_prev_.col(i);
    t.x_next.col(b) = x_next_.col(i);
    t.g_prev.col(b) = g_prev_.col(i);
    t.g_next.col(b) = g_next_.col(i);
    t.contacts.col(b) = contacts_.col(i);
    t.offsets.col(b) = offsets_.col(i);
  }
  return t;
}

Transitions TransitionSet::all() const { return {x_prev_, x_next_, g_prev_, g_next_, contacts_, offsets_}; }

std::vector<int> TransitionSet::spread(int n) const {
  std::vector<int> idx;
  const int N = size();
  if (N == 0 || n <= 0) return idx;
  const int m = std::min(n, N);
  for (int k = 0; k < m; ++k) idx.push_back(static_cast<int>(static_cast<int64_t>(k) * N / m));
  return idx;
}

// ---- TrainingClips ----

void TrainingClips::add(const MotionClip& clip, const ContactLabels& contacts, double weight) {
  if (!(weight >= 0 && weight <= 1000))
    throw InvalidArgument("training clip weight must be in [0, 1000], got " + std::to_string(weight));
  if (contacts.rows() != clip.num_frames())
    throw InvalidArgument("contact labels: expected " + std::to_string(clip.num_frames()) + " x 9, got " +
                          std::to_string(contacts.rows()) + " x 9");
  clips_.push_back(clip);
  contacts_.push_back(contacts);
  weights_.push_back(weight);
}

TransitionSet TrainingClips::sample(const AugmentOptions& options, uint64_t seed) const {
  options.validate();
  struct Copy { int clip, index; };
  std::vector<Copy> copies;
  for (int c = 0; c < size(); ++c) {
    const double w = weights_[c];
    int n = static_cast<int>(std::floor(w));
    std::mt19937_64 rng(mix(seed, static_cast<uint64_t>(c), 1u << 20));
    if (std::uniform_real_distribution<double>(0.0, 1.0)(rng) < w - n) ++n;
    for (int k = 0; k < n; ++k) copies.push_back({c, k});
  }
  std::vector<AugmentedClip> drawn(copies.size());
#pragma omp parallel for schedule(dynamic)
  for (size_t i = 0; i < copies.size(); ++i) {
    const Copy& k = copies[i];
    if (!options.any() && k.index == 0) continue;  // the clip itself, unchanged
    std::mt19937_64 rng(mix(seed, static_cast<uint64_t>(k.clip), static_cast<uint64_t>(k.index)));
    drawn[i] = augment(clips_[k.clip], options, rng);
  }
  std::vector<const MotionClip*> clips;
  std::vector<const ContactLabels*> contacts;
  for (size_t i = 0; i < copies.size(); ++i) {
    const bool original = !options.any() && copies[i].index == 0;
    const MotionClip& clip = original ? clips_[copies[i].clip] : drawn[i].clip;
    if (clip.num_frames() < 2) continue;
    clips.push_back(&clip);
    contacts.push_back(original ? &contacts_[copies[i].clip] : &drawn[i].contacts);
  }
  TransitionSet set;
  set.add_clips(clips, contacts);
  return set;
}

// ---- Trainer ----


Trainer::Trainer(MotionModel model, const TransitionSet& train, const TransitionSet& validation, TrainOptions options)
    : model_(std::move(model)), train_(&train), val_(validation), options_(std::move(options)) {
  setup();
}

Trainer::Trainer(MotionModel model, const TrainingClips& clips, const TransitionSet& validation, TrainOptions options)
    : model_(std::move(model)), clips_(&clips), train_(&drawn_), val_(validation), options_(std::move(options)) {
  draw_epoch(0);
  setup();
}

void Trainer::setup() {
  const TrainOptions& o = options_;
  if (o.epochs < 1 || o.rollout_steps < 1 || o.batch_sequences < 1)
    throw InvalidArgument("train options: epochs, rollout_steps and batch_sequences must be positive");
  if (!(o.conditioning_noise >= 0 && o.conditioning_noise <= 10))
    throw InvalidArgument("train options: conditioning_noise must be in [0, 10], got " +
                          std::to_string(o.conditioning_noise));
  o.augment.validate();
  params_ = model_.parameters();
  adam_ = std::make_unique<nn::Adam>(params_, nn::AdamOptions{o.learning_rate});
  windows_ = train_->window_starts(o.rollout_steps);
  if (windows_.empty())
    throw InvalidArgument("no training clip has " + std::to_string(o.rollout_steps + 1) + " frames for a rollout");
  val_indices_ = val_.spread(o.validation_transitions);
}

void Trainer::draw_epoch(int epoch) {
  if (!clips_ || drawn_epoch_ == epoch) return;
  drawn_ = clips_->sample(options_.augment, mix(options_.seed, static_cast<uint64_t>(epoch), 11));
  drawn_epoch_ = epoch;
  windows_ = drawn_.window_starts(options_.rollout_steps);
}

LossTerms Trainer::step(const std::vector<int>& starts, double p_sample, float kl_weight, uint64_t seed,
                        float* gradient_norm) {
  const int K = options_.rollout_steps, B = static_cast<int>(starts.size());
  LossWeights w = options_.weights;
  w.kl = kl_weight;
  nn::zero_grad(params_);
  std::mt19937 rng(static_cast<std::mt19937::result_type>(seed));
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  LossTerms total;
  std::vector<int> idx(starts);
  Transitions batch = train_->gather(idx);
  for (int k = 0; k < K; ++k) {
    perturb_conditioning(&batch, model_.normalization(), options_.conditioning_noise, mix(seed, k, 3));
    Prediction pred;
    total += model_.train_step(batch, w, mix(seed, static_cast<uint64_t>(k)), k + 1 < K ? &pred : nullptr);
    if (k + 1 == K) break;
    for (int& i : idx) ++i;
    Transitions next = train_->gather(idx);
    if (p_sample > 0.0) {
      recanonicalize(&pred.x);
      for (int b = 0; b < B; ++b) {
        if (uniform(rng) >= p_sample) continue;
        next.x_prev.col(b) = pred.x.col(b);
        next.g_prev.col(b) = pred.g.col(b);
      }
    }
    batch = std::move(next);
  }
  const float inv_k = 1.0f / static_cast<float>(K);
  for (nn::Parameter* p : params_) p->grad *= inv_k;
  const float norm = nn::clip_grad_norm(params_, options_.clip_norm);
  if (gradient_norm) *gradient_norm = norm;
  adam_->step();
  return total.scaled(inv_k);
}

LossTerms Trainer::validate() {
  LossWeights w = options_.weights;
  w.kl = options_.kl_weight;
  LossTerms sum;
  const int chunk = 4000;
  int n = 0;
  for (size_t at = 0; at < val_indices_.size(); at += chunk) {
    std::vector<int> part(val_indices_.begin() + at,
                          val_indices_.begin() + std::min(val_indices_.size(), at + chunk));
    sum += model_.evaluate(val_.gather(part), w).scaled(static_cast<double>(part.size()));
    n += static_cast<int>(part.size());
  }
  return n ? sum.scaled(1.0 / n) : sum;
}

LossTerms Trainer::validate_rollout() {
  LossWeights w = options_.weights;
  w.kl = options_.kl_weight;
  return rollout_loss(model_, val_, options_.rollout_steps, options_.validation_transitions, w);
}

LossTerms rollout_loss(MotionModel& model, const TransitionSet& set, int K, int max_transitions,
                       const LossWeights& w) {
  if (K < 1) throw InvalidArgument("rollout_loss: steps must be positive, got " + std::to_string(K));
  const std::vector<int> all = set.window_starts(K);
  std::vector<int> starts;
  const int n = std::min<int>(static_cast<int>(all.size()), std::max(1, max_transitions / K));
  for (int k = 0; k < n; ++k) starts.push_back(all[static_cast<size_t>(static_cast<int64_t>(k) * all.size() / n)]);
  LossTerms sum;
  const int chunk = 1000;
  for (size_t at = 0; at < starts.size(); at += chunk) {
    std::vector<int> idx(starts.begin() + at, starts.begin() + std::min(starts.size(), at + chunk));
    Transitions batch = set.gather(idx);
    for (int k = 0; k < K; ++k) {
      Prediction pred;
      sum += model.evaluate(batch, w, &pred).scaled(static_cast<double>(idx.size()));
      if (k + 1 == K) break;
      for (int& i : idx) ++i;
      Transitions next = set.gather(idx);
      recanonicalize(&pred.x);
      next.x_prev = pred.x;
      next.g_prev = pred.g;
      batch = std::move(next);
    }
  }
  return starts.empty() ? sum : sum.scaled(1.0 / (static_cast<double>(starts.size()) * K));
}

std::vector<EpochReport> Trainer::run(const std::function<bool(const TrainProgress&)>& progress) {
  const TrainOptions& o = options_;
  // Steps per epoch from the first epoch's set, so that progress and the learning-rate schedule
  // do not depend on how large each augmented draw comes out.
  draw_epoch(epoch_);
  const int windows = o.windows_per_epoch > 0 ? o.windows_per_epoch
                                              : std::max(o.batch_sequences, train_->size() / o.rollout_steps);
  const int steps = std::max(1, windows / o.batch_sequences);
  std::vector<EpochReport> reports;
  using Clock = std::chrono::steady_clock;
  const double elapsed_before = elapsed_;
  const int first_epoch = epoch_;
  const auto t_run = Clock::now();
  while (epoch_ < o.epochs) {
    const int e = epoch_;  // 0-based epoch being trained
    const auto t0 = Clock::now();
    draw_epoch(e);
    EpochReport r;
    r.epoch = e + 1;
    const int ss = std::max(1, o.scheduled_sampling_epochs);
    r.sampling_probability =
        e < o.teacher_forcing_epochs ? 0.0 : std::min(1.0, (e - o.teacher_forcing_epochs + 1.0) / ss);
    r.kl_weight = o.kl_weight * std::min(1.0, (e + 1.0) / std::max(1, o.kl_anneal_epochs));
    const double pi = 3.14159265358979323846;
    r.learning_rate = o.learning_rate * (0.05 + 0.95 * 0.5 * (1.0 + std::cos(pi * e / o.epochs)));
    adam_->set_learning_rate(static_cast<float>(r.learning_rate));

    std::vector<int> order(windows_);
    std::mt19937 shuffle(static_cast<std::mt19937::result_type>(mix(o.seed, e, 7)));
    std::shuffle(order.begin(), order.end(), shuffle);
    double norm_sum = 0;
    for (int s = 0; s < steps; ++s) {
      std::vector<int> starts;
      for (int b = 0; b < o.batch_sequences; ++b) starts.push_back(order[(s * o.batch_sequences + b) % order.size()]);
      float norm = 0;
      r.train += step(starts, r.sampling_probability, static_cast<float>(r.kl_weight), mix(o.seed, e, s + 100), &norm);
      norm_sum += norm;
      const double run_s = std::chrono::duration<double>(Clock::now() - t_run).count();
      const double done = (e - first_epoch) + (s + 1.0) / steps;
      TrainProgress p{e + 1, o.epochs, s + 1, steps, elapsed_before + run_s,
                      run_s / done * (o.epochs - first_epoch - done), nullptr};
      if (progress && s + 1 < steps && !progress(p)) {
        if (!o.checkpoint_path.empty()) save_checkpoint(o.checkpoint_path);  // mid-epoch: resumes at epoch start
        return reports;
      }
    }
    r.train = r.train.scaled(1.0 / steps);
    r.gradient_norm = norm_sum / steps;
    r.validation = validate();
    r.validation_rollout = validate_rollout();
    r.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    elapsed_ += r.seconds;
    ++epoch_;
    if (r.validation_rollout.total < best_) {
      best_ = r.validation_rollout.total;
      r.best = true;
      if (!o.best_path.empty()) {
        auto meta = o.metadata;
        meta.push_back({"epoch", std::to_string(epoch_)});
        meta.push_back({"validation_loss", std::to_string(best_)});
        write_weight_file(o.best_path, model_.to_weight_file(meta));
      }
    }
    if (!o.checkpoint_path.empty()) save_checkpoint(o.checkpoint_path);
    reports.push_back(r);
    const double run_s = std::chrono::duration<double>(Clock::now() - t_run).count();
    const double done = epoch_ - first_epoch;
    TrainProgress p{epoch_, o.epochs, steps, steps, elapsed_, run_s / done * (o.epochs - epoch_), &reports.back()};
    if (progress && !progress(p)) break;
  }
  return reports;
}

void Trainer::save_checkpoint(const std::string& path) {
  auto meta = options_.metadata;
  meta.push_back({"checkpoint_epoch", std::to_string(epoch_)});
  meta.push_back({"checkpoint_adam_steps", std::to_string(adam_->steps())});
  meta.push_back({"checkpoint_best", std::to_string(best_)});
  meta.push_back({"checkpoint_elapsed", std::to_string(elapsed_)});
  WeightFile f = model_.to_weight_file(meta);
  for (size_t k = 0; k < params_.size(); ++k) {
    f.tensors.push_back({"adam.m." + params_[k]->name, adam_->first_moments()[k].cast<float>()});
    f.tensors.push_back({"adam.v." + params_[k]->name, adam_->second_moments()[k].cast<float>()});
  }
  write_weight_file(path, f);
}

void Trainer::resume(const std::string& path) {
  const WeightFile f = read_weight_file(path);
  MotionModel loaded = MotionModel::from_weight_file(f, path);
  if (loaded.config().describe() != model_.config().describe())
    throw FileError(path, 0, "checkpoint is of '" + loaded.config().describe() + "', this run trains '" +
                                 model_.config().describe() + "'");
  for (const char* key : {"checkpoint_epoch", "checkpoint_adam_steps", "checkpoint_best", "checkpoint_elapsed"})
    if (!f.has_meta(key)) throw FileError(path, 0, std::string("not a training checkpoint: no '") + key + "'");
  nn::ParameterList src = loaded.parameters();
  for (size_t k = 0; k < params_.size(); ++k) {
    params_[k]->value = src[k]->value;
    adam_->first_moments()[k] = f.tensor("adam.m." + params_[k]->name).cast<nn::Scalar>();
    adam_->second_moments()[k] = f.tensor("adam.v." + params_[k]->name).cast<nn::Scalar>();
  }
  epoch_ = std::stoi(f.meta("checkpoint_epoch"));
  adam_->set_steps(std::stoll(f.meta("checkpoint_adam_steps")));
  best_ = std::stod(f.meta("checkpoint_best"));
  elapsed_ = std::stod(f.meta("checkpoint_elapsed"));
}

}  // namespace grammar
