// The 2D-to-3D lifter: a temporal convolution network (VideoPose3D's layout, LayerNorm and SiLU in
// place of batch norm and ReLU) from a static camera's SMPL-22 keypoint track to each frame's
// root-relative 3D joints in the camera, the root's depth, the up direction (gravity, reversed) in
// the camera and the contact joints' probabilities; its loss, one training step with Adam, and its
// weight file. The fit's initialiser and first ground estimate use it (init2d.h).
//
//   Lifter lifter = Lifter::from_weight_file(read_weight_file("models/lifter.grmw"), "models/lifter.grmw");
//   nn::Matrix input = lifter_input(points, confidence, K);  // kLifterInputSize x T
//   LiftedTrack lifted = lifter.lift(input);                 // T frames, centred receptive field
//
// Centred, not causal: the fit is offline and sees the whole clip; a frame's output depends on the
// receptive_field() / 2 frames on each side (edge-padded at the clip's ends, nn::TemporalConv).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "grammar/lifted.h"
#include "grammar/motion.h"
#include "grammar/nn.h"
#include "grammar/skeleton.h"
#include "grammar/weights.h"

namespace grammar {

constexpr const char* kLifterFileKind = "grammar-lifter";
constexpr const char* kLifterCheckpointKind = "grammar-lifter-checkpoint";

// The input, per frame (one column): for each joint j, its offset from the frame's keypoint centre
// in normalised camera coordinates ((u - cx) / fx, (v - cy) / fy) times kLifterOffsetScale, its
// confidence and a missing flag (1: no keypoint; offset and confidence 0); then the centre itself.
// The centre is the confidence-weighted mean of the frame's keypoints (0 where it has none).
constexpr int kLifterInputSize = 4 * kNumJoints + 2;  // 90
constexpr double kLifterOffsetScale = 5.0;            // a body 4 m away spans about 1 (0.4 x 5)
// The output and its target, per frame (one column):
constexpr int kLifterJointsRow = 0;                   // 21 x 3: joints 1..21 minus the root, camera frame, m
constexpr int kLifterDepthRow = 3 * kNumBodyJoints;   // 63: log of the root's depth (camera z, m)
constexpr int kLifterUpRow = kLifterDepthRow + 1;     // 64..66: the world's up direction in the camera
constexpr int kLifterContactRow = kLifterUpRow + 3;   // 67..75: logits (output) or 0/1 (target), kContactJoints
constexpr int kLifterOutputSize = kLifterContactRow + kNumContactJoints;  // 76

// points: T x 44 pixels (NaN where none); confidence: T x 22 in [0, 1] (0: none); K: 3 x 3.
// Throws InvalidArgument for mismatched shapes or a K with non-positive focal lengths.
nn::Matrix lifter_input(const RowMatrix& points, const RowMatrix& confidence, const Mat3& K);

struct LifterConfig {
  int channels = 256;  // width of every layer
  int blocks = 3;      // residual blocks; block k's convolution has dilation 3^(k+1)
  std::string describe() const;
  // Throws InvalidArgument naming the field and value out of range (channels 1..4096, blocks 0..6).
  void validate() const;
};

struct LifterLossWeights {
  double joints = 100.0;   // per m^2 of each coordinate's squared error, summed over the 21 joints
  double depth = 100.0;    // per squared error of the log depth
  double up = 100.0;       // per squared error of the up vector's three components (target of unit length)
  double contacts = 1.0;   // per unit of binary cross-entropy, summed over the 9 joints
};

struct LifterLoss {
  double total = 0, joints = 0, depth = 0, up = 0, contacts = 0;  // means over the frames
  double joint_error = 0;  // mean Euclidean distance of the root-relative joints, m
};

// The loss of outputs against targets (both kLifterOutputSize x N) and, when dy is not null, its
// gradient in the outputs.
LifterLoss lifter_loss(const nn::Matrix& output, const nn::Matrix& target, const LifterLossWeights& weights,
                       nn::Matrix* dy);

class Lifter {
 public:
  explicit Lifter(const LifterConfig& config = {});
  void init(std::uint64_t seed);  // He initialisation, the heads scaled down by 0.1

  struct Cache {
    nn::Matrix input;
    std::vector<nn::TemporalConv::Cache> convs;      // 1 + blocks
    std::vector<nn::LayerNorm::Cache> norms;         // 1 + 2 blocks
    std::vector<nn::Matrix> normalised;              // the SiLUs' inputs, 1 + 2 blocks
    std::vector<nn::Matrix> mixed_input;             // each block's 1x1 layer's input
    nn::Matrix features;                             // the heads' input
  };
  // input: kLifterInputSize x (frames * sequences), sequences of `frames` columns one after
  // another. Returns kLifterOutputSize x columns. cache may be null for inference.
  nn::Matrix forward(const nn::Matrix& input, int frames, Cache* cache) const;
  // Accumulates the parameters' gradients from dL/d(output).
  void backward(const Cache& cache, const nn::Matrix& dy, int frames);
  // One clip (lifter_input's columns) through the network, decoded.
  LiftedTrack lift(const nn::Matrix& input) const;

  int receptive_field() const;  // frames: 1 + 2 (1 + 3 + ... + 3^blocks)
  const LifterConfig& config() const { return config_; }
  nn::ParameterList parameters();

  WeightFile to_weight_file(const std::vector<std::pair<std::string, std::string>>& metadata = {}) const;
  // Throws FileError naming `source` for another kind, missing or out-of-range architecture keys,
  // and missing or misshapen tensors.
  static Lifter from_weight_file(const WeightFile& file, const std::string& source);

 private:
  LifterConfig config_;
  nn::TemporalConv input_conv_;
  std::vector<nn::TemporalConv> convs_;  // blocks
  std::vector<nn::Dense> mixes_;         // blocks: the 1x1 layers
  std::vector<nn::LayerNorm> norms_;     // 1 + 2 blocks
  nn::Dense head_;
};

struct LifterTrainOptions {
  float learning_rate = 1e-3f;
  float clip_norm = 10.0f;
  LifterLossWeights weights;
};

// Adam on a lifter, one batch at a time; the run's epochs, data and schedule are the caller's
// (python/grammar/lifter.py). Checkpoints hold the weights, Adam's moments and the caller's metadata.
class LifterTrainer {
 public:
  LifterTrainer(Lifter lifter, LifterTrainOptions options);
  LifterTrainer(const LifterTrainer&) = delete;  // params_ points into lifter_
  LifterTrainer& operator=(const LifterTrainer&) = delete;
  // One update on a batch (input and target of frames * sequences columns): the loss before it.
  LifterLoss step(const nn::Matrix& input, const nn::Matrix& target, int frames);
  // The loss without an update (whole sequences at a time, so memory stays bounded).
  LifterLoss evaluate(const nn::Matrix& input, const nn::Matrix& target, int frames) const;
  void set_learning_rate(float lr) { adam_->set_learning_rate(lr); }
  std::int64_t steps() const { return adam_->steps(); }
  const Lifter& lifter() const { return lifter_; }

  void save_checkpoint(const std::string& path, const std::vector<std::pair<std::string, std::string>>& metadata);
  // Restores weights and moments; returns the checkpoint's metadata. Throws FileError for another
  // architecture or a file that is not a lifter checkpoint.
  std::vector<std::pair<std::string, std::string>> resume(const std::string& path);

 private:
  Lifter lifter_;
  LifterTrainOptions options_;
  nn::ParameterList params_;
  std::unique_ptr<nn::Adam> adam_;
};

}  // namespace grammar
