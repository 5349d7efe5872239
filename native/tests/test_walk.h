// The real capture the model and fitter tests share: CMU 01_01 (Debian's assimp-testmodels),
// retargeted to SMPL-22 at 30 Hz with its floor at z = 0, its contacts and transitions; and the
// tiny model configuration of the gradient checks.
#pragma once

#include <fstream>
#include <memory>
#include <random>
#include <string>

#include <gtest/gtest.h>

#include "grammar/bvh.h"
#include "grammar/model.h"
#include "grammar/retarget.h"
#include "grammar/train.h"

namespace grammar::test {

// joints with Gaussian noise of sigma (m) added to every coordinate, drawn from seed.
inline RowMatrix noisy(const RowMatrix& joints, double sigma, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0.0, sigma);
  RowMatrix out = joints;
  for (Eigen::Index k = 0; k < out.size(); ++k) out.data()[k] += n(rng);
  return out;
}

inline const std::string kCmu0101 = "/usr/share/assimp/models/BVH/01_01.bvh";

struct Walk {
  MotionClip clip;  // 30 Hz, floor at z = 0
  ContactLabels contacts;
  TransitionSet set;
};

// The walk, loaded once; null when the file is missing.
inline const Walk* walk() {
  static const std::unique_ptr<Walk> data = [] {
    if (!std::ifstream(kCmu0101)) return std::unique_ptr<Walk>();
    auto w = std::make_unique<Walk>();
    w->clip = resample(retarget_bvh(read_bvh(kCmu0101)).clip, 30.0);
    shift_vertically(w->clip, -estimate_floor(w->clip));
    w->contacts = contact_labels(w->clip);
    w->set.add_clip(w->clip, w->contacts);
    return w;
  }();
  return data.get();
}

#define REQUIRE_WALK() \
  if (!::grammar::test::walk()) GTEST_SKIP() << ::grammar::test::kCmu0101 << " missing (assimp-testmodels)"

// Trains make(options) straight through, and again stopped after epoch 2, resumed from its
// checkpoint at `checkpoint` and finished: both must end with the same parameters, bit for bit.
// make(options) returns a Trainer (a prvalue: trainers do not move).
template <class MakeTrainer>
void expect_resuming_repeats_the_run(MakeTrainer make, const TrainOptions& options, const std::string& checkpoint) {
  Trainer straight = make(options);
  straight.run(nullptr);
  TrainOptions first = options;
  first.checkpoint_path = checkpoint;
  Trainer part = make(first);
  part.run([](const TrainProgress& p) { return p.report == nullptr || p.epoch < 2; });  // stop after epoch 2
  EXPECT_EQ(part.epoch(), 2);
  Trainer resumed = make(options);
  resumed.resume(checkpoint);
  EXPECT_EQ(resumed.epoch(), 2);
  resumed.run(nullptr);
  const nn::ParameterList x = straight.model().parameters(), y = resumed.model().parameters();
  for (size_t k = 0; k < x.size(); ++k) EXPECT_EQ(x[k]->value, y[k]->value) << x[k]->name;
}

// A model small enough for finite differences over every parameter.
inline ModelConfig tiny(bool interaction) {
  ModelConfig c;
  c.interaction = interaction;
  c.hidden = 16;
  c.depth = 1;
  c.decoder_hidden = 16;
  c.decoder_depth = 2;
  c.interaction_hidden = 8;
  c.latent_motion = 4;
  c.latent_interaction = 3;
  return c;
}

}  // namespace grammar::test
