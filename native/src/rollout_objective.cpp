// The rollout objective of a batch of windows (RolloutObjective, fit.h): the rollout forward,
// its loss terms, and reverse mode through network, re-canonicalisation, world tracking and
// forward kinematics back to the initial state, the bone lengths, the latents and the camera.
#include <algorithm>
#include <cmath>

#include "grammar/errors.h"
#include "grammar/fit.h"
#include "grammar/state.h"
#include "fit_windows.h"

namespace grammar {
namespace {

using nn::Matrix;
using fit_internal::Clock;
using fit_internal::seconds_since;

// Contact height of each contact joint (motion.h's labels): pelvis, knees, ankles, toes, wrists.
double contact_height(int joint) {
  const ContactOptions c;
  if (joint == kPelvis) return c.pelvis_height;
  if (joint == kLeftFoot || joint == kRightFoot) return c.toe_height;
  return c.other_height;
}

// The initial-state parameters of a window (RolloutObjective::kStateParameters), unpacked.
struct InitialState {
  using Layout = RolloutObjective;
  Vec3 trans, root, trans_vel, ang_vel;
  JointRotations rotations;  // row 0 = root
  Eigen::Matrix<double, kNumJoints, 3, Eigen::RowMajor> joint_vel;
  explicit InitialState(const double* p) {
    trans = read3(p);
    rotations.row(0) = read3(p + Layout::kPRoot).transpose();
    for (int j = 1; j < kNumJoints; ++j) rotations.row(j) = read3(p + Layout::kPBody + 3 * (j - 1)).transpose();
    root = rotations.row(0).transpose();
    trans_vel = read3(p + Layout::kPTransVel);
    ang_vel = read3(p + Layout::kPRootAngVel);
    for (int j = 0; j < kNumJoints; ++j) joint_vel.row(j) = read3(p + Layout::kPJointVel + 3 * j).transpose();
  }
};

Offsets offsets_from(const Offsets& directions, const double* lengths) {
  Offsets o = directions;
  for (int j = 1; j < kNumJoints; ++j) o.row(j) *= lengths[j - 1];
  return o;
}

}  // namespace

// What one step of the rollout keeps for the backward pass (all windows; column b = window b).
struct RolloutObjective::Step {
  Matrix x_hat;      // 339 x B: the state as decoded, in the previous step's frame (t = 0: the world)
  Matrix x;          // 339 x B: the same in its own canonical frame (the next step's input)
  Matrix g;          // 44 x B: the interaction state (the next step's input)
  Matrix contact;    // 9 x B contact probabilities (t >= 1)
  std::vector<FkResult> fk;        // FK of x_hat's rotations, in the previous step's frame
  std::vector<JointPositions> world;  // FK joints in the world
  std::vector<double> theta_prev, psi;  // yaw of the previous frame in the world; of this one in it
  std::vector<Vec3> origin_prev, origin;
  MotionModel::DecodeCache cache;
  MotionModel::PriorTerm prior;
};

RolloutObjective::RolloutObjective(const MotionModel* model, const PosePrior& prior, const std::vector<RowMatrix>& windows,
                                   const FitWeights& weights, bool optimise_bones)
    : model_(model), prior_(prior), weights_(weights), optimise_bones_(optimise_bones),
      step_threads_(Eigen::nbThreads()) {
  if (!model_) throw InvalidArgument("rollout objective: no model");
  data_ = std::make_unique<Joints3DTerm>(windows);
  frames_ = data_->frames();
  if (frames_ < 2) throw InvalidArgument("rollout objective: windows need at least 2 frames");
  latent_ = model_->latent_size();
  steps_.resize(frames_);
  // Until initial_parameters gives each window its initialiser's skeleton, the prior's rest pose.
  directions_.assign(windows.size(), prior.bone_directions());
}

void RolloutObjective::set_data_term(std::unique_ptr<DataTerm> term) {
  if (!term || term->windows() != windows() || term->frames() != frames_)
    throw InvalidArgument("rollout objective: the data term must have " + std::to_string(windows()) + " windows of " +
                          std::to_string(frames_) + " frames");
  data_ = std::move(term);
}

RolloutObjective::~RolloutObjective() = default;

namespace {

// A motion state moved by a rotation about z and a horizontal shift (points, vectors, the root).
void move_state(double* x, double angle, const Vec3& shift) {
  const Mat3 R = rot_z(angle);
  auto point = [&](int at) { Eigen::Map<Vec3>(x + at) = R * read3(x + at) + shift; };
  auto vector = [&](int at) { Eigen::Map<Vec3>(x + at) = R * read3(x + at); };
  point(kXTrans);
  vector(kXTransVel);
  write_matrix(R * read_matrix(x + kXRoot), x + kXRoot);
  vector(kXRootAngVel);
  for (int j = 0; j < kNumJoints; ++j) {
    point(kXJoints + 3 * j);
    vector(kXJointVel + 3 * j);
  }
}

double yaw_angle(const Mat3& yaw) { return std::atan2(yaw(1, 0), yaw(0, 0)); }

}  // namespace

Eigen::VectorXd RolloutObjective::initial_parameters(const std::vector<MotionClip>& init) {
  if (static_cast<int>(init.size()) != windows()) throw InvalidArgument("initial_parameters: one clip per window");
  const int B = windows(), P = parameters_per_window(), T = frames_;
  Eigen::VectorXd params = Eigen::VectorXd::Zero(num_parameters());
  Matrix xp(kMotionStateSize, B * (T - 1)), xn(kMotionStateSize, B * (T - 1));
  Matrix gp(kInteractionStateSize, B * (T - 1)), gn(kInteractionStateSize, B * (T - 1));
  for (int b = 0; b < B; ++b) {
    const MotionClip& c = init[b];
    if (c.num_frames() != T) throw InvalidArgument("initial_parameters: clip length differs from the window's");
    double* p = params.data() + static_cast<Eigen::Index>(b) * P;
    const RowMatrix vel = joint_velocities(c);
    for (int k = 0; k < 3; ++k) p[kPTrans + k] = c.trans(0, k);
    for (int k = 0; k < 3 * kNumJoints; ++k) p[kPRoot + k] = c.rotations(0, k);  // root, then body
    const double fps = c.fps;
    for (int k = 0; k < 3; ++k) p[kPTransVel + k] = (c.trans(1, k) - c.trans(0, k)) * fps;
    const Vec3 w = log_so3(exp_so3(c.rotations.block<1, 3>(1, 0).transpose()) *
                           exp_so3(c.rotations.block<1, 3>(0, 0).transpose()).transpose()) * fps;
    for (int k = 0; k < 3; ++k) p[kPRootAngVel + k] = w(k);
    for (int k = 0; k < 3 * kNumJoints; ++k) p[kPJointVel + k] = vel(0, k);
    for (int j = 1; j < kNumJoints; ++j) {
      p[kStateParameters + j - 1] = c.offsets.row(j).norm();
      directions_[b].row(j) = c.offsets.row(j) / std::max(1e-9, c.offsets.row(j).norm());
    }
    // Open loop: the encoders on the initialiser's own transitions.
    RowMatrix prev, next;
    transition_states(c, &prev, &next);
    const RowMatrix g = interaction_states(c);
    for (int t = 0; t + 1 < T; ++t) {
      const Eigen::Index col = static_cast<Eigen::Index>(b) * (T - 1) + t;
      xp.col(col) = prev.row(t).transpose().cast<nn::Scalar>();
      xn.col(col) = next.row(t).transpose().cast<nn::Scalar>();
      gp.col(col) = g.row(t).transpose().cast<nn::Scalar>();
      gn.col(col) = g.row(t + 1).transpose().cast<nn::Scalar>();
    }
  }
  Matrix z = model_->encode_motion(xp, xn).mean;
  if (model_->config().interaction) {
    const Matrix zg = model_->encode_interaction(gp, gn).mean;
    Matrix both(latent_, z.cols());
    both << z, zg;
    z = both;
  }
  for (int b = 0; b < B; ++b)
    for (int t = 0; t + 1 < T; ++t)
      for (int k = 0; k < latent_; ++k)
        params[static_cast<Eigen::Index>(b) * P + kStateParameters + kBoneParameters + t * latent_ + k] =
            z(k, static_cast<Eigen::Index>(b) * (T - 1) + t);
  data_->initial_parameters(params.data() + static_cast<Eigen::Index>(B) * P);
  reencode(params.data(), init, 1, T);
  return params;
}

void RolloutObjective::reencode(double* params, const std::vector<MotionClip>& init, int begin, int end) {
  const int B = windows(), P = parameters_per_window();
  end = std::min(end, frames_);
  if (begin < 1 || begin >= end) return;
  // The initialiser's states in their own canonical frames, those frames in the world, and g.
  std::vector<RowMatrix> own(B), g(B);
  std::vector<std::vector<double>> yaw(B, std::vector<double>(end));
  std::vector<std::vector<Vec3>> origin(B, std::vector<Vec3>(end));
  for (int b = 0; b < B; ++b) {
    const MotionClip& c = init[b];
    own[b] = motion_states(c);
    g[b] = interaction_states(c);
    for (int t = 0; t < end; ++t) {
      const CanonicalFrame f = canonical_frame(exp_so3(c.rotations.block<1, 3>(t, 0).transpose()), c.trans.row(t).transpose());
      yaw[b][t] = yaw_angle(f.yaw);
      origin[b][t] = f.origin;
    }
  }
  const Eigen::Map<Eigen::VectorXd> current(params, num_parameters());
  const Eigen::VectorXd before = current;
  forward(params, end);
  const std::vector<FitTerms> before_terms = window_terms_;
  // Closed loop: each step's latents are the encoders' means for the transition from the
  // rollout's own previous state to the initialiser's next state (in the rollout's frame), so
  // that the rollout follows the initialiser instead of drifting away from it.
  std::vector<FitTerms> per(B);
  forward(params, begin);
  Matrix x_next(kMotionStateSize, B), g_next(kInteractionStateSize, B);
  for (int t = begin; t < end; ++t) {
    const Step& prev = steps_[t - 1];
    for (int b = 0; b < B; ++b) {
      const double theta = prev.theta_prev[b] + prev.psi[b];
      const Vec3 O = prev.origin_prev[b] + rot_z(prev.theta_prev[b]) * prev.origin[b];
      double x[kMotionStateSize];
      for (int k = 0; k < kMotionStateSize; ++k) x[k] = own[b](t, k);
      move_state(x, yaw[b][t] - theta, rot_z(-theta) * (origin[b][t] - O));
      for (int k = 0; k < kMotionStateSize; ++k) x_next(k, b) = static_cast<nn::Scalar>(x[k]);
      for (int k = 0; k < kInteractionStateSize; ++k) g_next(k, b) = static_cast<nn::Scalar>(g[b](t, k));
    }
    Matrix z = model_->encode_motion(prev.x, x_next).mean;
    if (model_->config().interaction) {
      const Matrix zg = model_->encode_interaction(prev.g, g_next).mean;
      Matrix both(latent_, B);
      both << z, zg;
      z = both;
    }
    for (int b = 0; b < B; ++b)
      for (int k = 0; k < latent_; ++k)
        params[static_cast<Eigen::Index>(b) * P + kStateParameters + kBoneParameters + (t - 1) * latent_ + k] = z(k, b);
    rollout_step(params, t, &per);
  }
  // Closed loop can run away where the initialiser's motion is unlike the training data; each
  // window keeps whichever latents give the lower objective over the first `end` frames.
  forward(params, end);
  for (int b = 0; b < B; ++b)
    if (!(weighted_total(window_terms_[b]) <= weighted_total(before_terms[b])))
      std::copy(before.data() + static_cast<Eigen::Index>(b) * P, before.data() + static_cast<Eigen::Index>(b + 1) * P,
                params + static_cast<Eigen::Index>(b) * P);
}

void RolloutObjective::first_step(const double* params, std::vector<FitTerms>* per) {
  const int B = windows(), P = parameters_per_window();
  // Step 0: the initial state from its parameters, in the world.
  Step& s0 = steps_[0];
  s0.x_hat.resize(kMotionStateSize, B);
  s0.x.resize(kMotionStateSize, B);
  s0.g.resize(kInteractionStateSize, B);
  s0.fk.resize(B);
  s0.world.resize(B);
  s0.theta_prev.assign(B, 0.0);
  s0.psi.resize(B);
  s0.origin_prev.assign(B, Vec3::Zero());
  s0.origin.resize(B);
#pragma omp parallel for schedule(static) if (B >= 8)
  for (int b = 0; b < B; ++b) {
    const double* p = params + static_cast<Eigen::Index>(b) * P;
    const InitialState st(p);
    const Offsets off = offsets_from(directions_[b], p + kStateParameters);
    s0.fk[b] = forward_kinematics(st.trans, st.rotations, off);
    const FkResult& fk = s0.fk[b];
    double xh[kMotionStateSize], x[kMotionStateSize];
    Eigen::Map<Vec3>(xh + kXTrans) = st.trans;
    Eigen::Map<Vec3>(xh + kXTransVel) = st.trans_vel;
    write_matrix(fk.locals[0], xh + kXRoot);
    Eigen::Map<Vec3>(xh + kXRootAngVel) = st.ang_vel;
    for (int j = 1; j < kNumJoints; ++j) write_matrix(fk.locals[j], xh + kXLocals + 9 * (j - 1));
    for (int j = 0; j < kNumJoints; ++j) {
      Eigen::Map<Vec3>(xh + kXJoints + 3 * j) = fk.positions.row(j).transpose();
      Eigen::Map<Vec3>(xh + kXJointVel + 3 * j) = st.joint_vel.row(j).transpose();
      s0.g(2 * j, b) = static_cast<nn::Scalar>(fk.positions(j, 2));
      s0.g(2 * j + 1, b) = static_cast<nn::Scalar>(st.joint_vel(j, 2));
    }
    canonicalize_state(xh, x, &s0.psi[b], &s0.origin[b]);
    for (int k = 0; k < kMotionStateSize; ++k) s0.x_hat(k, b) = static_cast<nn::Scalar>(xh[k]), s0.x(k, b) = static_cast<nn::Scalar>(x[k]);
    s0.world[b] = fk.positions;
    FitTerms& f = (*per)[b];
    f.data += data_->frame_value(b, 0, fk.positions);
    const Eigen::VectorXd body = Eigen::Map<const Eigen::VectorXd>(p + kPBody, 3 * kNumBodyJoints);
    f.initial_prior = prior_.cost(body);
  }

}

void RolloutObjective::rollout_step(const double* params, int t, std::vector<FitTerms>* per) {
  const int B = windows(), P = parameters_per_window();
  const bool gi = model_->config().interaction;
  Matrix z(latent_, B);
  Step& s = steps_[t];
  const Step& prev = steps_[t - 1];
  for (int b = 0; b < B; ++b)
    for (int k = 0; k < latent_; ++k)
      z(k, b) = static_cast<nn::Scalar>(params[static_cast<Eigen::Index>(b) * P + kStateParameters + kBoneParameters +
                                          (t - 1) * latent_ + k]);
  // The prior and the decoder read the same inputs and nothing of each other's, and cost about
  // the same: on two threads each runs on a core of its own, the same thread for the same network
  // every step (its weights stay in that core's cache while the OS keeps the thread there).
  Prediction pred;
  const fit_internal::ScopedThreads threads(step_threads_);  // on one, nothing below splits either
  fit_internal::run_both([&] { s.prior = model_->prior_nll(z, prev.x, prev.g); },
                         [&] { pred = model_->decode(z, prev.x, prev.g, &s.cache); }, step_threads_ >= 2);
  s.x_hat = pred.x;
  s.x.resize(kMotionStateSize, B);
  s.g = gi ? pred.g : Matrix::Zero(kInteractionStateSize, B);
  s.contact = (1.0f / (1.0f + (-pred.contact_logits.array()).exp())).matrix();
  s.fk.resize(B);
  s.world.resize(B);
  s.theta_prev.resize(B);
  s.psi.resize(B);
  s.origin_prev.resize(B);
  s.origin.resize(B);
#pragma omp parallel for schedule(static) if (B >= 8)
  for (int b = 0; b < B; ++b) {
    const double* p = params + static_cast<Eigen::Index>(b) * P;
    const double* L = p + kStateParameters;
    const Offsets off = offsets_from(directions_[b], L);
    double xh[kMotionStateSize], x[kMotionStateSize];
    for (int k = 0; k < kMotionStateSize; ++k) xh[k] = s.x_hat(k, b);
    std::array<Mat3, kNumJoints> locals;
    locals[0] = read_matrix(xh + kXRoot);
    for (int j = 1; j < kNumJoints; ++j) locals[j] = read_matrix(xh + kXLocals + 9 * (j - 1));
    s.fk[b] = forward_kinematics(read3(xh), locals, off);
    const FkResult& fk = s.fk[b];
    s.theta_prev[b] = prev.theta_prev[b] + prev.psi[b];
    s.origin_prev[b] = prev.origin_prev[b] + rot_z(prev.theta_prev[b]) * prev.origin[b];
    const Mat3 Y = rot_z(s.theta_prev[b]);
    const Vec3 origin = s.origin_prev[b];
    JointPositions& world = s.world[b];
    for (int j = 0; j < kNumJoints; ++j) world.row(j) = (Y * fk.positions.row(j).transpose() + origin).transpose();
    canonicalize_state(xh, x, &s.psi[b], &s.origin[b]);
    for (int k = 0; k < kMotionStateSize; ++k) s.x(k, b) = static_cast<nn::Scalar>(x[k]);

    FitTerms& f = (*per)[b];
    f.motion_prior += s.prior.nll(b);
    f.data += data_->frame_value(b, t, world);
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 dec = read3(xh + kXJoints + 3 * j);
      f.joint_consistency += (dec - fk.positions.row(j).transpose()).squaredNorm();
      if (j > 0) {
        const double len = (dec - read3(xh + kXJoints + 3 * kParents[j])).norm();
        f.bone_length += (len - L[j - 1]) * (len - L[j - 1]);
      }
      if (gi) {
        const double dd = s.g(2 * j, b) - xh[kXJoints + 3 * j + 2];
        const double dv = s.g(2 * j + 1, b) - xh[kXJointVel + 3 * j + 2];
        f.prior_consistency += dd * dd + dv * dv;
      }
    }
    for (int c = 0; c < kNumContactJoints; ++c) {
      const int j = kContactJoints[c];
      const double pc = s.contact(c, b);
      f.contact_velocity += pc * (world.row(j) - prev.world[b].row(j)).squaredNorm();
      const double h = world(j, 2);
      const double above = std::max(0.0, h - contact_height(j)), below = std::min(0.0, h);
      f.contact_height += pc * (above * above + below * below);
    }
  }
}

void RolloutObjective::forward(const double* params, int T) {
  const auto start = Clock::now();
  if (data_->num_parameters() > 0) data_->set_parameters(data_parameters(params));
  terms_ = FitTerms();
  std::vector<FitTerms> per(windows());
  first_step(params, &per);
  for (int t = 1; t < T; ++t) rollout_step(params, t, &per);
  window_terms_ = per;
  for (const FitTerms& f : per) terms_ += f;  // total is weighted_total below, not the windows' sum
  if (data_->num_parameters() > 0) terms_.camera_tilt = data_->parameter_prior(data_parameters(params));
  terms_.total = weighted_total(terms_);
  timings_.forward += seconds_since(start);
  timings_.forward_steps += static_cast<int64_t>(windows()) * (T - 1);  // step 0 decodes nothing
}

double RolloutObjective::weighted_total(const FitTerms& t) const {
  const FitWeights& w = weights_;
  return w.data * t.data + w.motion_prior * t.motion_prior + w.initial_prior * t.initial_prior +
         w.joint_consistency * t.joint_consistency + w.bone_length * t.bone_length +
         w.contact_velocity * t.contact_velocity + w.contact_height * t.contact_height +
         (model_->config().interaction ? w.prior_consistency * t.prior_consistency : 0.0) +
         w.camera_tilt * t.camera_tilt;
}

// Gradients flowing back into step t from the steps after it, per window (column or entry b):
// its canonical state, its interaction state, its frame's yaw and origin in the world, and its
// world joints (through the next step's contact velocity); and those that step t sends on to the
// decoder (dx_hat, dg_hat, dlogits).
struct RolloutObjective::Adjoint {
  Matrix dx, dg, dx_hat, dg_hat, dlogits;
  std::vector<double> dtheta;
  std::vector<Vec3> dorigin;
  std::vector<JointPositions> dworld_next;
  explicit Adjoint(int B)
      : dx(Matrix::Zero(kMotionStateSize, B)), dg(Matrix::Zero(kInteractionStateSize, B)),
        dx_hat(kMotionStateSize, B), dg_hat(kInteractionStateSize, B), dlogits(kNumContactJoints, B),
        dtheta(B, 0.0), dorigin(B, Vec3::Zero()), dworld_next(B, JointPositions::Zero()) {}
};

void RolloutObjective::backward(const double* params, int T, double* gradient) {
  const auto start = Clock::now();
  const int B = windows(), P = parameters_per_window();
  const bool gi = model_->config().interaction;
  std::fill(gradient, gradient + num_parameters(), 0.0);
  data_->clear_gradient();
  // The step threads, for the decoder's products below (its per-window loops and those here run in
  // parallel only from 8 windows, when the fit has given the pass those threads already).
  const fit_internal::ScopedThreads threads(step_threads_);
  Adjoint a(B);
  for (int t = T - 1; t >= 0; --t) {
    a.dx_hat.setZero();
    a.dg_hat.setZero();
    a.dlogits.setZero();
#pragma omp parallel for schedule(static) if (B >= 8)
    for (int b = 0; b < B; ++b) backward_window(params, t, b, &a, gradient + static_cast<Eigen::Index>(b) * P);
    if (t == 0) break;

    // Through the decoder and the prior into z_t and the previous step's inputs. The prior's
    // gradients came with its forward pass; the decoder's layers split their W^T dy between the
    // step's threads (nn_small_product.h), which the rest of the backward pass leaves idle.
    const Step& s = steps_[t];
    const MotionModel::DecodeGradient dd = model_->decode_backward(s.cache, a.dx_hat, gi ? a.dg_hat : Matrix(), a.dlogits);
    const nn::Scalar wp = static_cast<nn::Scalar>(weights_.motion_prior);
    a.dx = dd.x_prev + wp * s.prior.x_prev;
    if (gi) a.dg = dd.g_prev + wp * s.prior.g_prev;
    const Matrix dz = dd.z + wp * s.prior.z;
    for (int b = 0; b < B; ++b)
      for (int k = 0; k < latent_; ++k)
        gradient[static_cast<Eigen::Index>(b) * P + kStateParameters + kBoneParameters + (t - 1) * latent_ + k] =
            dz(k, b);
  }
  if (data_->num_parameters() > 0) {
    double* dq = gradient + static_cast<Eigen::Index>(B) * P;
    data_->parameter_gradient(data_parameters(params), dq);
    data_->parameter_prior_gradient(data_parameters(params), weights_.camera_tilt, dq);
  }
  timings_.backward += seconds_since(start);
  timings_.backward_steps += static_cast<int64_t>(B) * (T - 1);
}

void RolloutObjective::backward_window(const double* params, int t, int b, Adjoint* a, double* gp) {
  const Step& s = steps_[t];
  const double* p = params + static_cast<Eigen::Index>(b) * parameters_per_window();
  const double* L = p + kStateParameters;
  double* dL = gp + kStateParameters;
  double xh[kMotionStateSize], dxh[kMotionStateSize] = {0}, dxin[kMotionStateSize];
  for (int k = 0; k < kMotionStateSize; ++k) xh[k] = s.x_hat(k, b), dxin[k] = a->dx(k, b);
  const FkResult& fk = s.fk[b];
  const JointPositions dworld = world_gradient(t, b, a);

  // World joints = rot_z(theta_prev) FK + origin_prev.
  const Mat3 Y = rot_z(s.theta_prev[b]), dY = rot_z_derivative(s.theta_prev[b]);
  JointPositions dfk;
  double dtheta_prev = 0.0;
  Vec3 dorigin_prev = Vec3::Zero();
  for (int j = 0; j < kNumJoints; ++j) {
    const Vec3 g = dworld.row(j).transpose();
    dfk.row(j) = (Y.transpose() * g).transpose();
    dtheta_prev += g.dot(dY * fk.positions.row(j).transpose());
    dorigin_prev += g;
  }

  // This step's frame in the world: theta = theta_prev + psi, origin = origin_prev + Y o.
  const double dpsi = a->dtheta[b];
  dtheta_prev += a->dtheta[b];
  dorigin_prev += a->dorigin[b];
  const Vec3 do_ = Y.transpose() * a->dorigin[b];
  dtheta_prev += a->dorigin[b].dot(dY * s.origin[b]);
  canonicalize_state_backward(xh, s.psi[b], dxin, dpsi, do_, dxh);

  if (t >= 1) {
    decoded_state_backward(t, b, xh, L, dxh, &dfk, dL, a);
  } else {
    // g_0 = [z, vz] of the initial joints and velocities.
    for (int j = 0; j < kNumJoints; ++j) {
      dxh[kXJoints + 3 * j + 2] += a->dg(2 * j, b);
      dxh[kXJointVel + 3 * j + 2] += a->dg(2 * j + 1, b);
    }
  }

  // FK of the state's rotations.
  for (int j = 0; j < kNumJoints; ++j) {
    if (t == 0) dfk.row(j) += Eigen::Map<const Vec3>(dxh + kXJoints + 3 * j).transpose();
  }
  Vec3 dtrans;
  std::array<Mat3, kNumJoints> dlocals;
  Offsets doff;
  forward_kinematics_backward_matrices(fk, offsets_from(directions_[b], L), dfk, nullptr, &dtrans, &dlocals, &doff);
  if (optimise_bones_)
    for (int j = 1; j < kNumJoints; ++j) dL[j - 1] += doff.row(j).dot(directions_[b].row(j));

  if (t == 0) return initial_state_backward(p, dxh, dtrans, dlocals, gp);
  Eigen::Map<Vec3>(dxh + kXTrans) += dtrans;
  Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(dxh + kXRoot) += dlocals[0];
  for (int j = 1; j < kNumJoints; ++j)
    Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(dxh + kXLocals + 9 * (j - 1)) += dlocals[j];
  for (int k = 0; k < kMotionStateSize; ++k) a->dx_hat(k, b) = static_cast<nn::Scalar>(dxh[k]);
  a->dtheta[b] = dtheta_prev;
  a->dorigin[b] = dorigin_prev;
}

JointPositions RolloutObjective::world_gradient(int t, int b, Adjoint* a) {
  // dL/d(world joints): data, contact velocity (this step's and the next one's), contact height.
  const Step& s = steps_[t];
  const FitWeights& w = weights_;
  const JointPositions& world = s.world[b];
  JointPositions dworld = a->dworld_next[b];
  JointPositions ddata;
  if (data_->frame_gradient(b, t, world, w.data, &ddata) != 0.0) dworld += w.data * ddata;
  a->dworld_next[b].setZero();
  if (t == 0) return dworld;
  const JointPositions& before = steps_[t - 1].world[b];
  for (int c = 0; c < kNumContactJoints; ++c) {
    const int j = kContactJoints[c];
    const double pc = s.contact(c, b);
    const auto d = world.row(j) - before.row(j);
    dworld.row(j) += 2.0 * w.contact_velocity * pc * d;
    a->dworld_next[b].row(j) -= 2.0 * w.contact_velocity * pc * d;  // flows to step t - 1
    const double h = world(j, 2);
    const double above = std::max(0.0, h - contact_height(j)), below = std::min(0.0, h);
    dworld(j, 2) += 2.0 * w.contact_height * pc * (above + below);
    // Through the contact probability p = sigmoid(logit).
    const double dp = w.contact_velocity * d.squaredNorm() + w.contact_height * (above * above + below * below);
    a->dlogits(c, b) = static_cast<nn::Scalar>(dp * pc * (1.0 - pc));
  }
  return dworld;
}

void RolloutObjective::decoded_state_backward(int t, int b, const double* xh, const double* L, double* dxh,
                                              JointPositions* dfk, double* dL, Adjoint* a) const {
  // The terms on the decoded state itself: joint and prior consistency, bone lengths.
  const Step& s = steps_[t];
  const FitWeights& w = weights_;
  const bool gi = model_->config().interaction;
  for (int j = 0; j < kNumJoints; ++j) {
    const Vec3 dec = read3(xh + kXJoints + 3 * j);
    const Vec3 r = dec - s.fk[b].positions.row(j).transpose();
    Eigen::Map<Vec3>(dxh + kXJoints + 3 * j) += 2.0 * w.joint_consistency * r;
    dfk->row(j) -= 2.0 * w.joint_consistency * r.transpose();
    if (j > 0) {
      const int q = kParents[j];
      const Vec3 bone = dec - read3(xh + kXJoints + 3 * q);
      const double len = bone.norm();
      if (len > 1e-12) {
        const double c = 2.0 * w.bone_length * (len - L[j - 1]);
        Eigen::Map<Vec3>(dxh + kXJoints + 3 * j) += c * bone / len;
        Eigen::Map<Vec3>(dxh + kXJoints + 3 * q) -= c * bone / len;
        if (optimise_bones_) dL[j - 1] -= c;
      }
    }
    if (gi) {
      const double dd = s.g(2 * j, b) - xh[kXJoints + 3 * j + 2];
      const double dv = s.g(2 * j + 1, b) - xh[kXJointVel + 3 * j + 2];
      a->dg_hat(2 * j, b) += static_cast<nn::Scalar>(2.0 * w.prior_consistency * dd);
      a->dg_hat(2 * j + 1, b) += static_cast<nn::Scalar>(2.0 * w.prior_consistency * dv);
      dxh[kXJoints + 3 * j + 2] -= 2.0 * w.prior_consistency * dd;
      dxh[kXJointVel + 3 * j + 2] -= 2.0 * w.prior_consistency * dv;
    }
  }
  if (gi)
    for (int k = 0; k < kInteractionStateSize; ++k) a->dg_hat(k, b) += a->dg(k, b);  // g_t is the decoded g
}

void RolloutObjective::initial_state_backward(const double* p, const double* dxh, const Vec3& dtrans,
                                              const std::array<Mat3, kNumJoints>& dlocals, double* gp) const {
  // Into the initial-state parameters (the window's world is fixed: theta_prev, origin_prev unused).
  const InitialState st(p);
  for (int k = 0; k < 3; ++k) gp[k] += dtrans(k) + dxh[kXTrans + k];
  Mat3 droot = dlocals[0] + read_matrix(dxh + kXRoot);
  Eigen::Map<Vec3>(gp + kPRoot) += axis_angle_gradient(st.root, droot);
  for (int j = 1; j < kNumJoints; ++j) {
    const Mat3 dR = dlocals[j] + read_matrix(dxh + kXLocals + 9 * (j - 1));
    Eigen::Map<Vec3>(gp + kPBody + 3 * (j - 1)) += axis_angle_gradient(st.rotations.row(j).transpose(), dR);
  }
  for (int k = 0; k < 3; ++k) gp[kPTransVel + k] += dxh[kXTransVel + k], gp[kPRootAngVel + k] += dxh[kXRootAngVel + k];
  for (int k = 0; k < 3 * kNumJoints; ++k) gp[kPJointVel + k] += dxh[kXJointVel + k];
  Eigen::VectorXd dbody;
  prior_.cost(Eigen::Map<const Eigen::VectorXd>(p + kPBody, 3 * kNumBodyJoints), &dbody);
  for (int k = 0; k < 3 * kNumBodyJoints; ++k) gp[kPBody + k] += weights_.initial_prior * dbody(k);
}

double RolloutObjective::evaluate(const double* parameters, double* gradient, int frames) {
  const int T = frames <= 0 ? frames_ : std::min(frames, frames_);
  if (T < 1) throw InvalidArgument("evaluate: no frames");
  forward(parameters, T);
  if (gradient) backward(parameters, T, gradient);
  ++timings_.evaluations;
  return terms_.total;
}

std::vector<double> RolloutObjective::window_costs(const double* params) {
  forward(params, frames_);
  std::vector<double> costs;
  for (const FitTerms& f : window_terms_) costs.push_back(weighted_total(f));
  return costs;
}

void RolloutObjective::motions(const double* params, std::vector<MotionClip>* clips, std::vector<RowMatrix>* contacts) {
  forward(params, frames_);
  const int B = windows(), T = frames_, P = parameters_per_window();
  clips->assign(B, MotionClip());
  contacts->assign(B, RowMatrix::Zero(T, kNumContactJoints));
  for (int b = 0; b < B; ++b) {
    MotionClip& c = (*clips)[b];
    c.fps = 30.0;
    c.offsets = offsets_from(directions_[b], params + static_cast<Eigen::Index>(b) * P + kStateParameters);
    c.trans.resize(T, 3);
    c.rotations.resize(T, 3 * kNumJoints);
    c.joints.resize(T, 3 * kNumJoints);
    for (int t = 0; t < T; ++t) {
      const Step& s = steps_[t];
      const Mat3 Y = rot_z(s.theta_prev[b]);
      const FkResult& fk = s.fk[b];
      c.trans.row(t) = (Y * fk.positions.row(0).transpose() + s.origin_prev[b]).transpose();
      c.rotations.block<1, 3>(t, 0) = log_so3(project_to_rotation(Y * fk.locals[0])).transpose();
      for (int j = 1; j < kNumJoints; ++j)
        c.rotations.block<1, 3>(t, 3 * j) = log_so3(project_to_rotation(fk.locals[j])).transpose();
      for (int j = 0; j < kNumJoints; ++j) c.joints.block<1, 3>(t, 3 * j) = s.world[b].row(j);
      if (t >= 1)
        for (int k = 0; k < kNumContactJoints; ++k) (*contacts)[b](t, k) = s.contact(k, b);
    }
    if (T >= 2) (*contacts)[b].row(0) = (*contacts)[b].row(1);
  }
}

}  // namespace grammar
