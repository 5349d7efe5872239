// What the rollout objective compares its world joints with (RolloutObjective, fit.h): the data
// term as an object, per window, frame and joint, as Ceres makes its costs objects. Joints3DTerm
// holds observed 3D joints; Keypoints2DTerm holds 2D keypoints and owns the camera's parameters,
// and with LiftedOffsets also the lifter's pose, a term on a whole frame.
//
//   auto term = std::make_unique<Keypoints2DTerm>(points, weights, camera, 100.0, true);
//   objective.set_data_term(std::move(term));   // 3 camera parameters follow the windows'
#pragma once

#include <vector>

#include "grammar/camera.h"
#include "grammar/motion.h"
#include "grammar/skeleton.h"

namespace grammar {

class DataTerm {
 public:
  virtual ~DataTerm() = default;
  virtual int windows() const = 0;
  virtual int frames() const = 0;

  // The term's own parameters, which follow the windows' in the objective's vector (0: none).
  virtual int num_parameters() const { return 0; }
  // The own parameters' starting values, and taking them before a rollout is scored.
  virtual void initial_parameters(double* /*q*/) const {}
  virtual void set_parameters(const double* /*q*/) {}

  // The term of joint j at frame t of window b, at world position p.
  virtual double value(int b, int t, int j, const Vec3& p) const = 0;
  // The same value, with its gradient in p written to dp. Where the term has parameters of its
  // own, `scale` (the term's weight in the objective) times their gradient is added to window
  // b's share; windows may be scored in parallel, each by one thread.
  virtual double gradient(int b, int t, int j, const Vec3& p, double scale, Vec3* dp) = 0;
  // The term of a whole frame, world its joints: by default the joints' terms summed. A term that
  // relates joints (the lifted pose) overrides both; frame_gradient writes every joint's
  // gradient to dworld (0 where the joint has no term).
  virtual double frame_value(int b, int t, const JointPositions& world) const;
  virtual double frame_gradient(int b, int t, const JointPositions& world, double scale, JointPositions* dworld);
  // Zeroes the windows' shares before a backward pass.
  virtual void clear_gradient() {}
  // The gradient in the own parameters q, from the windows' shares summed in window order.
  virtual void parameter_gradient(const double* /*q*/, double* /*dq*/) const {}

  // A prior on the own parameters (FitWeights::camera_tilt weighs it; 0 where there are none),
  // and `scale` times its gradient added to dq.
  virtual double parameter_prior(const double* /*q*/) const { return 0.0; }
  virtual void parameter_prior_gradient(const double* /*q*/, double /*scale*/, double* /*dq*/) const {}
};

// Observed joints: per window T x 66 (NaN where missing), the squared distance |p - o|^2.
// Throws InvalidArgument for windows of unequal or wrong size and for infinite coordinates.
class Joints3DTerm : public DataTerm {
 public:
  explicit Joints3DTerm(const std::vector<RowMatrix>& windows);
  int windows() const override { return static_cast<int>(observed_.size()); }
  int frames() const override { return frames_; }
  double value(int b, int t, int j, const Vec3& p) const override;
  double gradient(int b, int t, int j, const Vec3& p, double scale, Vec3* dp) override;

 private:
  std::vector<RowMatrix> observed_;
  int frames_ = 0;
};

// The lifter's pose for Keypoints2DTerm, per window: T x 66, each joint's offset from the pelvis in
// the world, and T pixels per metre at the person's depth. Each joint's p_j - p_pelvis is pulled
// toward its offset under Geman-McClure of sigma (m), in pixels at that depth, times weight: the
// initialiser's lifted term (init2d.h), kept in the rollout. The 2D fit gives the lifted pose as
// the camera it starts from sees it (the first ground estimate's, which has the lifter's up),
// turned into the world once for every window: so the torso keeps the lean the lifter sees above
// that ground while the keypoints, the prior and the contacts tilt the camera (docs/RESULTS.md,
// "The lifted pose in the rollout").
struct LiftedOffsets {
  std::vector<RowMatrix> offsets;            // per window, T x 66 (empty: no lifted term)
  std::vector<Eigen::VectorXd> per_metre;    // per window, T
  double weight = 0.0;                       // per joint, against a keypoint of weight 1
  double sigma = 0.15;                       // m
  bool empty() const { return offsets.empty() || !(weight > 0); }
};

// 2D keypoints: per window T x 44 pixels and T x 22 weights (confidence x joint weight; 0 where
// none), seen by `camera` (world to camera, ground z = 0). Each joint's squared pixel error e^2
// goes through Geman-McClure of scale pixel_sigma (robust_loss.h): w sigma^2 e^2 / (e^2 + sigma^2).
// A point closer to the lens than 5 cm is held there, with no gradient through its depth.
//
// optimise_camera makes the camera's pose relative to the ground 3 parameters of the term's,
// shared by all windows: with R0 and centre (cx, cy, h0) the given camera's rotation and position
// in the world, the camera is R = R0 Rx(a) Ry(b) (tilted about the world's horizontal axes) at
// (cx, cy, h), parameters (a, b, h) from (0, 0, h0). Its yaw and horizontal position stay: the
// motion is free to move with them. The parameter prior is the tilt a^2 + b^2 (radians): where the
// feet hold the plane weakly (a person standing still) it keeps the camera near the first ground
// estimate, which has the lifter's up. With `lifted` (not empty) each frame adds the lifted pose's
// term, which does not depend on the camera's parameters. Throws InvalidArgument for mismatched
// sizes, pixel_sigma <= 0, or lifted offsets that are not finite or have no positive depth scale.
class Keypoints2DTerm : public DataTerm {
 public:
  Keypoints2DTerm(const std::vector<RowMatrix>& points, const std::vector<RowMatrix>& weights, const Camera& camera,
                  double pixel_sigma, bool optimise_camera = false, LiftedOffsets lifted = {});
  int windows() const override { return static_cast<int>(points_.size()); }
  int frames() const override { return frames_; }
  int num_parameters() const override { return optimise_camera_ ? 3 : 0; }
  void set_parameters(const double* q) override;
  double value(int b, int t, int j, const Vec3& p) const override;
  double gradient(int b, int t, int j, const Vec3& p, double scale, Vec3* dp) override;
  double frame_value(int b, int t, const JointPositions& world) const override;
  double frame_gradient(int b, int t, const JointPositions& world, double scale, JointPositions* dworld) override;
  void clear_gradient() override;
  void parameter_gradient(const double* q, double* dq) const override;
  double parameter_prior(const double* q) const override;
  void parameter_prior_gradient(const double* q, double scale, double* dq) const override;

  // (0, 0, h0): the given camera.
  void initial_parameters(double* q) const override;
  // The camera at these own parameters (the given one when it is not optimised).
  Camera camera(const double* q) const;

 private:
  // The term and, when gradient is not null, its gradients in p and in the point in the camera.
  double evaluate(int b, int t, int j, const Vec3& p, Vec3* gradient, Vec3* camera_gradient) const;
  // The lifted pose's term of frame t and, when dworld is not null, its gradient added to dworld.
  double lifted_term(int b, int t, const JointPositions& world, JointPositions* dworld) const;

  std::vector<RowMatrix> points_, weights_;
  int frames_ = 0;
  Camera camera_, camera0_;  // the camera at the current and at the starting parameters
  Vec3 centre_ = Vec3::Zero();  // camera_'s position in the world
  double pixel_sigma_;
  bool optimise_camera_;
  LiftedOffsets lifted_;
  std::vector<Mat3> rotation_share_;  // per window: dL/dR, R the camera's rotation
  std::vector<Vec3> centre_share_;    // per window: dL/d(centre)
};

}  // namespace grammar
